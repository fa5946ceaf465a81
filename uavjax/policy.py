"""Trained actors on disk (``actor.msgpack``, no pickle, and ``policy.json``: network, full
:class:`~uavjax.config.TrainConfig`, metadata, SHA-256), loaded back as numpy-in, numpy-out controllers.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from uavjax.config import TrainConfig
from uavjax.io import atomic_write, bytes_digest, to_jsonable

FORMAT_VERSION = 1
PARAMS_FILE = "actor.msgpack"
META_FILE = "policy.json"
POLICY_DIR = "policy"
"""The folder of a seed directory (``DIR/<algorithm>/seed_<i>/``) that holds its policy."""


class PolicyError(ValueError):
    """A saved policy is incomplete, damaged or does not match its own description."""


def network_config(config: TrainConfig) -> dict:
    """What fixes the actor's parameter shapes (stored in ``policy.json`` and cross-checked on load)."""
    d = {"algorithm": config.algorithm, "actor": "lstm" if config.uses_lstm else "mlp",
         "window": config.window, "actor_hidden": list(config.actor_hidden)}
    if config.uses_lstm:
        d["lstm_size"] = config.lstm_size
    if config.actor_init_damping:
        d["velocity_feedback"] = True
    return d


def _agent(config: TrainConfig):
    from uavjax.agents.td3 import make_agent  # late: keeps `import uavjax` light

    return make_agent(config)


def _expected_params(agent) -> Any:
    window = jax.ShapeDtypeStruct((1, agent.window, agent.observation_size), jnp.float32)
    return jax.eval_shape(agent.actor.init, jax.ShapeDtypeStruct((2,), jnp.uint32), window)


def _leaf_signatures(tree) -> dict[str, tuple]:
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {jax.tree_util.keystr(p): (tuple(np.shape(x)), np.dtype(x.dtype).str) for p, x in flat}


def _compare(got: dict, want: dict) -> str | None:
    """A description of the first difference between two leaf-signature tables, or None."""
    missing, extra = sorted(set(want) - set(got)), sorted(set(got) - set(want))
    if missing or extra:
        return f"missing leaves {missing[:4]}, unexpected leaves {extra[:4]}"
    for k in sorted(want):
        if got[k] != want[k]:
            return (f"leaf {k} has shape {got[k][0]} and dtype {got[k][1]}, the network needs "
                    f"{want[k][0]} {want[k][1]}")
    return None


def save_policy(path: str | os.PathLike, trainer_config: TrainConfig, actor_params: Any,
                metadata: dict | None = None) -> Path:
    """Write one seed's ``actor_params`` to ``path`` (``policy.json`` last: a cut save looks incomplete)."""
    if not isinstance(trainer_config, TrainConfig):
        raise TypeError(f"trainer_config must be a TrainConfig, got {type(trainer_config).__name__}")
    agent = _agent(trainer_config)
    problem = _compare(_leaf_signatures(actor_params), _leaf_signatures(_expected_params(agent)))
    if problem:
        raise PolicyError(f"actor_params do not fit the {trainer_config.algorithm} actor of this config: "
                          f"{problem} (pass one seed's parameters, e.g. "
                          "jax.tree.map(lambda x: x[i], state.agent.actor))")
    from uavjax.checkpoint import host_copy

    params = jax.tree.map(host_copy, actor_params)
    data = serialization.to_bytes(params)
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    atomic_write(path / PARAMS_FILE, data)
    meta = {
        "format_version": FORMAT_VERSION,
        "network": network_config(trainer_config),
        "train_config": trainer_config.to_dict(),
        "params_file": PARAMS_FILE,
        "params_sha256": bytes_digest(data),
        "metadata": to_jsonable(metadata or {}),
    }
    atomic_write(path / META_FILE, json.dumps(to_jsonable(meta), indent=1))
    return path


def load_policy(path: str | os.PathLike) -> "Policy":
    """Load a policy from its directory, ``policy.json`` or seed directory; :class:`PolicyError` if bad."""
    path = Path(path)
    if path.is_file() and path.name == META_FILE:
        path = path.parent
    if not path.exists():
        raise FileNotFoundError(f"no policy at {path}")
    if not (path / META_FILE).exists() and (path / POLICY_DIR / META_FILE).exists():
        path = path / POLICY_DIR  # a seed directory of uavjax.runner
    meta_path = path / META_FILE
    try:
        meta = json.loads(meta_path.read_text())
    except FileNotFoundError:
        raise PolicyError(f"{path} is not a complete policy: {META_FILE} is missing") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise PolicyError(f"{meta_path} is damaged: not readable JSON ({e})") from None
    if not isinstance(meta, dict) or meta.get("format_version") != FORMAT_VERSION:
        version = meta.get("format_version") if isinstance(meta, dict) else None
        raise PolicyError(f"{meta_path}: unsupported policy format {version!r} (expected {FORMAT_VERSION})")
    for key in ("network", "train_config", "params_file", "params_sha256"):
        if key not in meta:
            raise PolicyError(f"{meta_path} is damaged: the field {key!r} is missing")

    if meta["params_file"] != PARAMS_FILE:  # a name from the file must not lead elsewhere ("../…")
        raise PolicyError(f"{meta_path}: params_file {meta['params_file']!r} is invalid: allowed "
                          f"{PARAMS_FILE!r}")
    params_path = path / PARAMS_FILE
    try:
        data = params_path.read_bytes()
    except FileNotFoundError:
        raise PolicyError(f"{path} is not a complete policy: {meta['params_file']} is missing") from None
    if bytes_digest(data) != meta["params_sha256"]:
        raise PolicyError(f"{params_path} is damaged: its SHA-256 does not match {META_FILE} "
                          "(truncated, altered or from another save)")

    try:
        config = TrainConfig.from_dict(meta["train_config"])
    except Exception as e:  # noqa: BLE001 - ConfigError, TypeError for unknown fields, …
        raise PolicyError(f"{meta_path}: the stored training config cannot be rebuilt "
                          f"({type(e).__name__}: {e})") from None
    if network_config(config) != meta["network"]:
        want = network_config(config)
        fields = sorted(k for k in set(want) | set(meta["network"])
                        if want.get(k) != meta["network"].get(k))
        raise PolicyError(f"{meta_path} is inconsistent: the network description disagrees with the "
                          f"stored config in {fields}")

    agent = _agent(config)
    expected = _expected_params(agent)
    try:
        raw = serialization.msgpack_restore(data)
    except Exception as e:  # noqa: BLE001
        raise PolicyError(f"{params_path} is damaged: not readable msgpack ({type(e).__name__}: {e})") from None
    target = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), expected)
    problem = _compare(_leaf_signatures(raw), _leaf_signatures(serialization.to_state_dict(target)))
    if problem:
        raise PolicyError(f"{params_path} does not match the network in {META_FILE}: {problem}")
    params = serialization.from_state_dict(target, raw)
    bad = [k for k, leaf in jax.tree_util.tree_flatten_with_path(params)[0]
           if not np.all(np.isfinite(np.asarray(leaf)))]
    if bad:
        raise PolicyError(f"{params_path} holds non-finite parameters (NaN or inf) in "
                          f"{[jax.tree_util.keystr(k) for k in bad][:4]}: refusing to load it")
    return Policy(config, params, metadata=meta.get("metadata", {}), path=path)


class Policy:
    """A trained actor as a controller: ``reset(first_obs) -> carry``, ``act(carry, obs) -> (action,
    carry)`` on numpy, one observation or a batch; the carry is the window (k copies at reset).
    :meth:`functional` gives the jittable form, :meth:`at_dt` the policy at another sample time."""

    def __init__(self, config: TrainConfig, actor_params: Any, metadata: dict | None = None,
                 path: Path | None = None, dt: float | None = None):
        self.config = config
        self.agent = _agent(config)
        self.dt = config.env.dt if dt is None else float(dt)
        if self.dt != config.env.dt:
            self.agent = self.agent.at_dt(self.dt)
        self.params = jax.tree.map(jnp.asarray, actor_params)
        self.metadata = dict(metadata or {})
        self.path = path
        from uavjax.trainer import window_policy

        self._window_policy = window_policy

        def step(params, window, obs):
            return window_policy(self.agent, params)[1](window, obs)

        self._step = jax.jit(step)

    def at_dt(self, dt: float) -> "Policy":
        """This policy, run at sample time ``dt`` (same parameters)."""
        return Policy(self.config, self.params, self.metadata, self.path, dt=dt)

    @property
    def window(self) -> int:
        return self.agent.window

    @property
    def env_config(self):
        """The task the policy was trained on."""
        return self.config.env

    @property
    def params_sha256(self) -> str | None:
        """The SHA-256 of the saved parameters (``None`` if not loaded from disk)."""
        if self.path is None:
            return None
        return json.loads((self.path / META_FILE).read_text())["params_sha256"]

    def _obs(self, obs, name: str) -> np.ndarray:
        obs = np.asarray(obs, np.float32)
        n = self.agent.observation_size
        actor_n = self.actor_observation_size
        if obs.ndim in (1, 2) and obs.shape[-1] == actor_n < n:
            # The actor reads only its part: a deployed policy need not know the critic's extras.
            obs = np.concatenate([obs, np.zeros(obs.shape[:-1] + (n - actor_n,), np.float32)], -1)
        if obs.ndim not in (1, 2) or obs.shape[-1] != n:
            sizes = f"({n},) or (B, {n})" + (f" (or the actor's part, {actor_n})" if actor_n < n else "")
            raise ValueError(f"{name} must have shape {sizes}, got {obs.shape}")
        return obs

    @property
    def actor_observation_size(self) -> int:
        """The leading part of the observation the actor reads (without critic-only extras)."""
        from uavjax.envs.tasks import task_of

        return task_of(self.config.env).actor_observation_size(self.config.env)

    def reset(self, first_obs) -> np.ndarray:
        """The carry at an episode's start: ``k`` copies of the first observation."""
        obs = self._obs(first_obs, "first_obs")
        return np.repeat(obs[..., None, :], self.window, axis=-2)

    def act(self, carry, obs) -> tuple[np.ndarray, np.ndarray]:
        """The deterministic action for ``obs`` and the next carry."""
        obs = self._obs(obs, "obs")
        carry = np.asarray(carry, np.float32)
        want = obs.shape[:-1] + (self.window, self.agent.observation_size)
        if carry.shape != want:
            raise ValueError(f"carry has shape {carry.shape}; for obs of shape {obs.shape} it must be "
                             f"{want} (from reset)")
        action, window = self._step(self.params, carry, obs)
        action = np.asarray(action)
        assert action.shape == obs.shape[:-1] + (self.agent.action_size,)
        return action, np.asarray(window)

    def functional(self, params: Any = None) -> tuple[Callable, Callable]:
        """``(init, apply)`` on single observations (jittable); ``params`` (e.g. traced) replace the own."""
        return self._window_policy(self.agent, self.params if params is None else params)

    def __repr__(self) -> str:
        where = f", path={str(self.path)!r}" if self.path else ""
        return f"Policy({self.config.algorithm}, window={self.window}{where})"
