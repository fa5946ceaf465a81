"""Expert demonstrations for behaviour cloning (paper Algorithm 1, Phase 1): whole episodes, windowed at
sampling time by the replay buffer's rule (docs/task.md §2), collected DAgger-style (executed with
noise, labelled with the expert's clean action). :func:`load_or_build` reuses a matching saved set.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from uavjax.agents.td3 import Demonstrations
from uavjax.envs.tasks import task_of
from uavjax.envs.uav_env import EnvConfig
from uavjax.envs.wrappers import where_leading
from uavjax.io import array_digest, atomic_write

FORMAT_VERSION = 1


@struct.dataclass
class ExpertDataset:
    """Expert episodes; ``metadata`` (a JSON-able dict: source, env config, seed, …) is static."""

    observations: jax.Array  # [M, N, obs]
    actions: jax.Array       # [M, N, A]
    metadata: dict = struct.field(pytree_node=False, default_factory=dict)

    @property
    def num_episodes(self) -> int:
        return self.observations.shape[0]


def window_indices(step: jax.Array, window: int) -> jax.Array:
    """Look-back offsets ``[..., k]``: element j is ``min(k-1-j, step)`` (0 for the newest frame)."""
    back = jnp.arange(window - 1, -1, -1)
    return jnp.minimum(back, step[..., None])


def sample_demonstrations(dataset: ExpertDataset, key: jax.Array, batch_size: int,
                          window: int) -> Demonstrations:
    """``batch_size`` uniformly drawn (window, expert action) pairs."""
    m, n = dataset.observations.shape[:2]
    ep_key, t_key = jax.random.split(key)
    episode = jax.random.randint(ep_key, (batch_size,), 0, m)
    t = jax.random.randint(t_key, (batch_size,), 0, n)
    frames = t[:, None] - window_indices(t, window)
    return Demonstrations(
        obs_window=dataset.observations[episode[:, None], frames],
        action=dataset.actions[episode, t],
    )


def collect(env, init, apply, key: jax.Array, num_episodes: int,
            execution_noise_std: float = 0.0, metadata: dict | None = None) -> ExpertDataset:
    """Roll out ``(init, apply)`` from ``env.reset``: clean labels, executed with ``execution_noise_std``."""
    bound = task_of(env.config).action_bound

    def episode(key):
        reset_key, noise_key = jax.random.split(key)
        state = env.reset(reset_key)
        carry = init(state.obs)

        def body(c, k):
            state, carry = c
            action, carry = apply(carry, state.obs)
            executed = jnp.clip(action + execution_noise_std * jax.random.normal(k, action.shape),
                                -bound, bound)
            next_state = env.step(state, executed)
            return (next_state, carry), (state.obs, action)

        keys = jax.random.split(noise_key, env.config.episode_steps)
        _, (obs, actions) = jax.lax.scan(body, (state, carry), keys)
        return obs, actions

    obs, actions = jax.jit(jax.vmap(episode))(jax.random.split(key, num_episodes))
    meta = {"env": env.config.to_dict(), "num_episodes": num_episodes,
            "execution_noise_std": execution_noise_std, **(metadata or {})}
    return ExpertDataset(observations=obs, actions=actions, metadata=meta)


def relabel(env, expert: "Expert", student: "Expert", key: jax.Array, num_episodes: int,
            expert_share: float = 0.5, execution_noise_std: float = 0.0) -> tuple[ExpertDataset, np.ndarray]:
    """DAgger episodes (Ross et al. 2011): the expert acts with probability ``expert_share``, else the
    student; every state is labelled by the expert. Also returns ``[num_episodes]`` bool: crashed."""
    bound = task_of(env.config).action_bound
    _, e_init, e_apply = expert
    _, s_init, s_apply = student

    def episode(key):
        reset_key, noise_key = jax.random.split(key)
        state = env.reset(reset_key)

        def body(c, k):
            state, e_carry, s_carry, over = c
            label, e_carry = e_apply(e_carry, state.obs)
            action, s_carry = s_apply(s_carry, state.obs)
            pick_key, noise = jax.random.split(k)
            executed = jnp.where(jax.random.uniform(pick_key) < expert_share, label, action)
            executed = jnp.clip(executed + execution_noise_std * jax.random.normal(noise, executed.shape),
                                -bound, bound)
            stepped = env.step(state, executed)
            ended = stepped.done * (1.0 - stepped.info["truncation"]) > 0
            nxt = where_leading(over, state, stepped)
            return (nxt, e_carry, s_carry, over | ended), (state.obs, label, over | ended)

        keys = jax.random.split(noise_key, env.config.episode_steps)
        init = (state, e_init(state.obs), s_init(state.obs), jnp.bool_(False))
        _, (obs, labels, over) = jax.lax.scan(body, init, keys)
        return obs, labels, jnp.any(over)

    obs, labels, crashed = jax.jit(jax.vmap(episode))(jax.random.split(key, num_episodes))
    meta = {"env": env.config.to_dict(), "num_episodes": num_episodes, "expert_share": expert_share,
            "execution_noise_std": execution_noise_std}
    return ExpertDataset(observations=obs, actions=labels, metadata=meta), np.asarray(crashed)


def save(dataset: ExpertDataset, path: str | os.PathLike) -> None:
    """Write ``path`` atomically: an ``.npz`` of plain arrays (no pickle), metadata and a SHA-256."""
    obs = np.asarray(dataset.observations, np.float32)
    actions = np.asarray(dataset.actions, np.float32)
    meta = {"format_version": FORMAT_VERSION, "sha256": _digest(obs, actions), **dataset.metadata}
    atomic_write(path, lambda f: np.savez(f, observations=obs, actions=actions,
                                          metadata=np.frombuffer(json.dumps(meta).encode(), np.uint8)))


def load(path: str | os.PathLike) -> ExpertDataset:
    """Read a dataset of :func:`save`; a damaged or foreign file is a ``ValueError`` naming the problem."""
    path = os.fspath(path)
    try:
        with np.load(path, allow_pickle=False) as f:
            obs, actions = f["observations"], f["actions"]
            meta = json.loads(f["metadata"].tobytes().decode())
    except FileNotFoundError:
        raise
    except Exception as e:  # zipfile/KeyError/JSON errors all mean the same thing to a user
        raise ValueError(f"{path} is not a readable expert dataset ({type(e).__name__}: {e})") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{path} is not a readable expert dataset (its metadata is not a JSON object)")
    if meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: unsupported expert dataset format {meta.get('format_version')!r}")
    if obs.ndim != 3 or actions.ndim != 3 or actions.shape[:2] != obs.shape[:2]:
        raise ValueError(f"{path}: expected observations [M, N, obs] and actions [M, N, A], "
                         f"got {obs.shape} and {actions.shape}")
    if obs.dtype != np.float32 or actions.dtype != np.float32:
        raise ValueError(f"{path}: expected float32 arrays, got {obs.dtype} and {actions.dtype}")
    if meta.pop("sha256", None) != _digest(obs, actions):
        raise ValueError(f"{path}: checksum mismatch, the expert dataset is corrupted")
    if not (np.all(np.isfinite(obs)) and np.all(np.isfinite(actions))):
        raise ValueError(f"{path}: the expert dataset holds non-finite values (NaN or inf)")
    meta.pop("format_version")
    return ExpertDataset(observations=jnp.asarray(obs), actions=jnp.asarray(actions), metadata=meta)


def _digest(*arrays: np.ndarray) -> str:
    return array_digest(arrays, with_dtype=False)


def placeholder(observation_size: int = 15, action_size: int = 6) -> ExpertDataset:
    """A one-episode dataset of zeros, for agents that do not clone (keeps the train state's shape)."""
    return ExpertDataset(observations=jnp.zeros((1, 1, observation_size), jnp.float32),
                         actions=jnp.zeros((1, 1, action_size), jnp.float32), metadata={"source": "none"})




Expert = tuple[str, Callable, Callable]
"""``(name, init, apply)``: an expert in the functional policy form of :mod:`uavjax.evaluation`."""

STARTS: tuple[str, ...] = ("rest", "random_offset")
"""Where expert episodes start, in equal shares: from rest (the evaluation task's start) and from
random offsets (the states a student that is slightly off visits)."""


def pd_expert(env_config: EnvConfig, gains=None, name: str = "PD (observation-only)") -> Expert:
    """The observation-only PD of :mod:`uavjax.control` (default deadbeat ``gains``) as an expert."""
    from uavjax import control

    return (name, *control.pd_controller(env_config, "observation", gains))


CONTROLLER_EXPERTS: dict[str, str] = {
    "pd": "the observation-only PD controller with its deadbeat gains",
    "pd_linear": "the plain linear PD",
    "pd_weak": "the weak PD (velocity feedforward only, kp 6, kd 4)",
}
"""The classical controllers that may be cloned (:func:`controller_expert`), with a phrase for reports."""
QUADROTOR_EXPERTS: dict[str, str] = {
    "lee": "Lee's geometric controller with the re-tuned gains, reading only the observation",
    "lee_firmware": "Lee's geometric controller with the Crazyflie firmware's gains, reading only the observation",
}
"""The quadrotor task's controllers that may be cloned (:mod:`uavjax.quadrotor_control`)."""


def experts_for(env_config) -> dict[str, str]:
    """The controller experts of ``env_config``'s task, name → phrase."""
    return QUADROTOR_EXPERTS if task_of(env_config).name == "quadrotor" else CONTROLLER_EXPERTS


def controller_expert(name: str, env_config) -> Expert:
    """The controller ``name`` of :func:`experts_for` ``env_config``'s task, built for that task."""
    from uavjax import control

    known = experts_for(env_config)
    if name not in known:
        raise ValueError(f"expert {name!r} is unknown for the {task_of(env_config).name} task: allowed "
                         f"one of {tuple(known)}")
    if known is QUADROTOR_EXPERTS:
        from uavjax import quadrotor_control as qc

        gains = qc.TUNED_GAINS if name == "lee" else qc.FIRMWARE_GAINS
        return (name, *qc.lee_controller(env_config, "observation", gains))
    if name == "pd_weak":
        return (name, *control.weak_pd_controller(env_config))
    return pd_expert(env_config, control.linear_pd_gains(env_config.dt) if name == "pd_linear" else None,
                     name)


def from_policy(policy, name: str | None = None) -> Expert:
    """A trained :class:`~uavjax.policy.Policy` (e.g. from :func:`uavjax.load_policy`) as an expert."""
    return (name or str(policy.path or policy.config.algorithm), *policy.functional())


def episode_counts(num_episodes: int, num_sources: int) -> list[int]:
    """Episodes per (source, start) block of :func:`build`, as even as possible, the first take the rest."""
    blocks = num_sources * len(STARTS)
    return [num_episodes // blocks + (1 if i < num_episodes % blocks else 0) for i in range(blocks)]


def noise_levels(execution_noise_std: float | Sequence[float]) -> tuple[float, ...]:
    """The execution-noise stds of :func:`build` as a non-empty tuple of finite numbers >= 0."""
    try:
        levels = tuple(float(x) for x in np.atleast_1d(np.asarray(execution_noise_std, dtype=float)))
    except (TypeError, ValueError):
        levels = ()
    if not levels or np.ndim(execution_noise_std) > 1 or not all(np.isfinite(x) and x >= 0 for x in levels):
        raise ValueError(f"execution_noise_std = {execution_noise_std!r} is invalid: allowed a number "
                         ">= 0 or a non-empty sequence of them")
    return levels


def noise_record(execution_noise_std: float | Sequence[float]) -> float | list[float]:
    """``execution_noise_std`` as :func:`build` stores it: one level a number (as always), several a list."""
    levels = noise_levels(execution_noise_std)
    return levels[0] if len(levels) == 1 else list(levels)


def describe(source: str, num_episodes: int, num_sources: int,
             execution_noise_std: float | Sequence[float], task: str = "paper") -> str:
    """The description :func:`build` stores for these settings (``source`` names the experts)."""
    levels = noise_levels(execution_noise_std)
    counts = episode_counts(num_episodes, num_sources * len(levels))
    first = sum(counts[i] for i in range(0, len(counts), len(STARTS)))
    where, unit = (("on the reference", "") if task == "quadrotor" else ("from rest", " m/s²"))
    noise = (f"σ = {levels[0]:g}{unit}" if len(levels) == 1 else
             f"σ in ({', '.join(f'{x:g}' for x in levels)}){unit}, in equal shares")
    return (f"{source}: {num_episodes} episodes ({first} {where}, {num_episodes - first} "
            f"from random starts), executed with Gaussian noise {noise}, "
            "labelled with the expert's clean actions (DAgger-style)")


def build(env_config, sources: Sequence[Expert], num_episodes: int, *,
          execution_noise_std: float | Sequence[float] | None = None, seed: int = 0,
          description: str | None = None,
          metadata: Mapping[str, Any] | None = None) -> ExpertDataset:
    """``num_episodes`` DAgger-style episodes of ``sources`` on ``env_config``'s task (its own action
    noise off), split evenly over (source, noise level, start) blocks, block ``i`` from
    ``PRNGKey(1000 · seed + i)``. Several ``execution_noise_std`` levels are collected in equal shares
    (low noise stays on the expert's path, high shows its answer to errors: DART, Laskey et al. 2017).
    """
    if not sources:
        raise ValueError("build needs at least one expert")
    task = task_of(env_config)
    if execution_noise_std is None:
        execution_noise_std = task.expert_noise
    levels = noise_levels(execution_noise_std)
    execution_noise_std = noise_record(levels)
    env_base = task.without_action_noise(env_config)
    blocks = [(source, level, start) for source in sources for level in levels
              for start in task.expert_starts]
    counts = episode_counts(num_episodes, len(sources) * len(levels))
    starts = {start: sum(c for c, (_, _, s) in zip(counts, blocks) if s == start)
              for start in task.expert_starts}
    obs, actions = [], []
    for i, (((_, init, apply), level, start), count) in enumerate(zip(blocks, counts)):
        if count == 0:
            continue
        env = task.make_env(env_base.replace(initial_state=start))
        part = collect(env, init, apply, jax.random.PRNGKey(seed * 1000 + i), count,
                       execution_noise_std=level)
        obs.append(part.observations)
        actions.append(part.actions)
    text = describe(description or ", ".join(name for name, _, _ in sources), num_episodes, len(sources),
                    execution_noise_std, task.name)
    return ExpertDataset(jnp.concatenate(obs), jnp.concatenate(actions),
                         {**(metadata or {}), "description": text, "env": env_base.to_dict(),
                          "num_episodes": num_episodes, "execution_noise_std": execution_noise_std,
                          "starts": starts})


def _normal(value: Any) -> Any:
    value = json.loads(json.dumps(value, default=str))
    if isinstance(value, dict) and {"dt", "trajectory"} <= set(value):
        try:  # an EnvConfig dict: written before a field existed, it still describes the same task
            return EnvConfig.from_dict(value).to_dict()
        except (TypeError, ValueError):
            pass
    return value


def metadata_matches(metadata: Mapping[str, Any], wanted: Mapping[str, Any]) -> bool:
    """Whether ``metadata`` holds every ``wanted`` item (as JSON; EnvConfig dicts as configs)."""
    return all(k in metadata and _normal(metadata[k]) == _normal(v) for k, v in wanted.items())


def find(path: str | os.PathLike, wanted: Mapping[str, Any]) -> ExpertDataset | None:
    """The dataset at ``path`` if it loads and :func:`metadata_matches` ``wanted``, else ``None``."""
    if not Path(path).exists():
        return None
    try:
        dataset = load(path)
    except ValueError:
        return None
    return dataset if metadata_matches(dataset.metadata, wanted) else None


def load_or_build(path: str | os.PathLike, wanted: Mapping[str, Any], make: Callable[[], ExpertDataset],
                  *, reuse: bool = True) -> tuple[ExpertDataset, bool]:
    """``(dataset, reused)``: the matching dataset at ``path``, else ``make()`` saved there and reloaded."""
    if reuse:
        dataset = find(path, wanted)
        if dataset is not None:
            return dataset, True
    dataset = make()
    dataset = ExpertDataset(dataset.observations, dataset.actions, {**dataset.metadata, **wanted})
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    save(dataset, path)
    return load(path), False
