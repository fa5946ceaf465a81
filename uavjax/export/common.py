"""What every export format shares: the actor's step as one function of arrays, and the sidecar.

The exported step is ``(observation [B, n], carry_in [B, k, n]) -> (action [B, A], carry_out [B, k, n])``
with ``n`` the actor's part of the observation and the carry the last ``k`` observations, oldest first
(``carry_out = carry_in[:, 1:] ++ observation``; at an episode's start ``k`` copies of the first
observation, as :meth:`uavjax.policy.Policy.reset`). A window-1 policy has no carry:
``observation -> action``. The observation transform (:func:`uavjax.networks.input_features`) is
inside the step.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp

from uavjax.io import json_digest

SIDECAR_VERSION = 1
OBSERVATION = "observation"
CARRY_IN = "carry_in"
CARRY_OUT = "carry_out"
ACTION = "action"
BATCH = "batch"
"""The name of the leading, dynamic dimension of every input and output."""


def actor_observation_size(policy) -> int:
    """``n``: the leading part of the observation the actor reads (no critic-only extras)."""
    return policy.actor_observation_size


def has_carry(policy) -> bool:
    """Whether the step takes and returns a carry (window ``k > 1``)."""
    return policy.window > 1


def step_function(policy) -> Callable:
    """The policy's step on batches, parameters baked in: ``(observation, carry_in) -> (action,
    carry_out)``, or ``observation -> action`` without a carry."""
    _, apply = policy.functional()

    if not has_carry(policy):
        def step(observation):
            return apply(observation[:, None, :], observation)[0]
        return step

    def step(observation, carry_in):
        return apply(carry_in, observation)

    return step


def input_specs(policy, batch: Any) -> tuple[jax.ShapeDtypeStruct, ...]:
    """The step's argument shapes with leading dimension ``batch`` (an int or a symbolic dimension)."""
    n = actor_observation_size(policy)
    obs = jax.ShapeDtypeStruct((batch, n), jnp.float32)
    if not has_carry(policy):
        return (obs,)
    return obs, jax.ShapeDtypeStruct((batch, policy.window, n), jnp.float32)


def initial_carry(policy, first_observation):
    """``carry_in`` at an episode's start: ``k`` copies of ``first_observation [B, n]``."""
    return jnp.repeat(jnp.asarray(first_observation, jnp.float32)[:, None, :], policy.window, axis=1)


def observation_layout(policy) -> dict[str, list[int]]:
    """Name → ``[start, stop)`` of each group of the actor's observation."""
    from uavjax.envs import quadrotor
    from uavjax.envs.quadrotor_config import QuadrotorConfig
    from uavjax.envs.uav_env import OBSERVATION_LAYOUT

    env = policy.env_config
    layout = quadrotor.observation_layout(env) if isinstance(env, QuadrotorConfig) else OBSERVATION_LAYOUT
    n = actor_observation_size(policy)
    return {k: [s.start, s.stop] for k, s in layout.items() if s.stop <= n}


def observation_transform(policy) -> dict:
    """How the graph turns each window frame into actor input (:func:`uavjax.networks.input_features`)."""
    scale = policy.agent.actor.input_scale
    if scale is None:
        from uavjax.networks import FRAME_FEATURE_SCALE

        return {"kind": "frame_features", "dt": policy.agent.actor.dt, "divisor": FRAME_FEATURE_SCALE.tolist(),
                "description": "per frame [p - p_ref, v, attitude, omega, p_ref, (p_ref - the previous "
                               "frame's p_ref) / dt] (the first frame's previous p_ref is its own), "
                               "divided element-wise by divisor"}
    return {"kind": "divide", "input_scale": list(scale),
            "description": "the observation divided element-wise by input_scale"}


def config_sha256(policy) -> str:
    """SHA-256 of the canonical JSON (``sort_keys``) of the policy's ``TrainConfig.to_dict()``."""
    return json_digest(policy.config.to_dict())


def params_sha256(policy) -> str:
    """The ``params_sha256`` of the policy's ``policy.json``; for a policy not loaded from disk, the
    digest :func:`uavjax.policy.save_policy` would store."""
    if policy.params_sha256 is not None:
        return policy.params_sha256
    import numpy as np
    from flax import serialization

    from uavjax.io import bytes_digest

    return bytes_digest(serialization.to_bytes(jax.tree.map(np.asarray, policy.params)))


def _tensor(name: str, shape: tuple) -> dict:
    return {"name": name, "shape": [BATCH, *shape], "dtype": "float32"}


def metadata(policy, fmt: str, files: list[str] | None = None) -> dict:
    """The sidecar: what the export holds, the inputs and outputs, and which policy it came from."""
    from uavjax import __version__
    from uavjax.envs.tasks import task_of

    n, k, a = actor_observation_size(policy), policy.window, policy.agent.action_size
    inputs = [_tensor(OBSERVATION, (n,))] + ([_tensor(CARRY_IN, (k, n))] if has_carry(policy) else [])
    outputs = [_tensor(ACTION, (a,))] + ([_tensor(CARRY_OUT, (k, n))] if has_carry(policy) else [])
    meta = {
        "sidecar_version": SIDECAR_VERSION,
        "format": fmt,
        "uavjax_version": __version__,
        "task": task_of(policy.env_config).name,
        "algorithm": policy.config.algorithm,
        "actor": "lstm" if policy.config.uses_lstm else "mlp",
        "window": k,
        "dt": policy.dt,
        "observation_size": n,
        "observation_layout": observation_layout(policy),
        "observation_transform": observation_transform(policy),
        "action_size": a,
        "action_bound": policy.agent.action_bound,
        "carry": (f"the last {k} observations, oldest first; at an episode's start {k} copies of the "
                  f"first observation; {CARRY_OUT} = {CARRY_IN}[:, 1:] ++ {OBSERVATION}"
                  if has_carry(policy) else None),
        "config_sha256": config_sha256(policy),
        "params_sha256": params_sha256(policy),
        "policy_path": str(policy.path) if policy.path is not None else None,
    }
    if fmt != "c":  # the C code has its own API (uavjax_policy.h)
        meta["inputs"], meta["outputs"] = inputs, outputs
    if files is not None:
        meta["files"] = files
    return meta


def sidecar_path(out: Path) -> Path:
    """``<out>.json`` beside the exported file."""
    out = Path(out)
    return out.with_name(out.name + ".json")


def write_file(path: Path, data: bytes | str) -> Path:
    """``path`` replaced whole by ``data`` (:func:`uavjax.io.atomic_write`); a failed write is an
    :class:`~uavjax.errors.ExportWriteError` naming it."""
    from uavjax.errors import ExportWriteError
    from uavjax.io import atomic_write

    try:
        return atomic_write(path, data)
    except OSError as e:
        raise ExportWriteError(
            f"writing {path} failed ({type(e).__name__}: {e.strerror or e}); every file is written "
            "whole or not at all, so no partial file is left and what was at that path is as it was") from e


def write_sidecar(out: Path, meta: dict) -> Path:
    """The sidecar ``<out>.json`` of an export (:func:`write_file`)."""
    import json

    from uavjax.io import to_jsonable

    path = sidecar_path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_file(path, json.dumps(to_jsonable(meta), indent=1))
