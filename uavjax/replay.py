"""On-device, time-major replay buffer with episode-aware observation windows (docs/task.md §2).

Ring row ``r`` holds the ``num_envs`` transitions of one lockstep step, so a scan's ``[T, num_envs, ...]``
output is stored as is and each transition once. Windows are rebuilt at sampling time from the stored
episode step index ``s`` of ``obs``: element ``j`` (0 = oldest) of ``obs_window`` is ``obs[r - m_j, e]``,

    m_j = min(k - 1 - j, s, u),

``u`` the row's position from the oldest stored row: padded with the episode's first observation (or
the oldest stored row once the ring overwrote it), never mixing episodes; ``next_obs_window`` is
``obs_window[1:]`` plus ``next_obs``. Callers add every step in order, ``step`` restarting at 0.
"""
from __future__ import annotations

from typing import Any, Mapping, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

_FIELDS = ("obs", "action", "reward", "next_obs", "done", "step", "terminal")
_OPTIONAL = ("terminal",)  # zeros when a batch leaves it out (a task whose episodes never terminate)


@struct.dataclass
class ReplayState:
    """Ring buffer state: ``[capacity_steps, num_envs, ...]`` arrays (``done`` any episode end,
    ``terminal`` a crash only, ``step`` the episode step of ``obs``) and int32 ``insert_index``, ``size``."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    done: jax.Array
    step: jax.Array
    terminal: jax.Array
    insert_index: jax.Array
    size: jax.Array

    @property
    def capacity_steps(self) -> int:
        return self.obs.shape[0]

    @property
    def num_envs(self) -> int:
        return self.obs.shape[1]


class Transition(NamedTuple):
    """A time-major chunk for :func:`add_many`: fields ``[T, num_envs, ...]`` (``terminal`` optional)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    done: jax.Array
    step: jax.Array
    terminal: Any = None


class Batch(NamedTuple):
    """``B`` sampled transitions with windows ``[B, k, obs_size]``, oldest first; n-step samples span
    ``horizon`` m steps: ``reward = Σ_{i<m} γ^i r_{t+i}``, the rest from step ``t+m-1`` (bootstrap ``γ^m``)."""

    obs_window: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs_window: jax.Array
    done: jax.Array
    horizon: Any = None
    terminal: Any = None


def _positive_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} = {value!r} is invalid: allowed a Python integer >= 1 "
                         "(it fixes a shape, so it must be static)")
    return value


def init(capacity_steps: int, num_envs: int, obs_size: int, action_size: int) -> ReplayState:
    """An empty buffer of ``capacity_steps`` rows of ``num_envs`` transitions (all zeros)."""
    c = _positive_int("capacity_steps", capacity_steps)
    n = _positive_int("num_envs", num_envs)
    o = _positive_int("obs_size", obs_size)
    a = _positive_int("action_size", action_size)
    return ReplayState(
        obs=jnp.zeros((c, n, o), jnp.float32),
        action=jnp.zeros((c, n, a), jnp.float32),
        reward=jnp.zeros((c, n), jnp.float32),
        next_obs=jnp.zeros((c, n, o), jnp.float32),
        done=jnp.zeros((c, n), jnp.float32),
        step=jnp.zeros((c, n), jnp.int32),
        terminal=jnp.zeros((c, n), jnp.float32),
        insert_index=jnp.zeros((), jnp.int32),
        size=jnp.zeros((), jnp.int32),
    )


def _as_fields(batch: Transition | Mapping[str, Any]) -> dict[str, Any]:
    if isinstance(batch, Mapping):
        missing = [f for f in _FIELDS if f not in batch and f not in _OPTIONAL]
        if missing:
            raise ValueError(f"batch lacks fields {missing}; needs {list(_FIELDS)}")
        fields = {f: batch.get(f) for f in _FIELDS}
    else:
        fields = {f: getattr(batch, f, None) for f in _FIELDS}
    for f in _OPTIONAL:
        if fields[f] is None:
            fields[f] = jnp.zeros(jnp.shape(fields["done"]), jnp.float32)
    return fields


def add_many(state: ReplayState, batch: Transition | Mapping[str, Any]) -> ReplayState:
    """Append ``T`` rows (``1 <= T <= capacity_steps``), overwriting the oldest; values cast to dtype."""
    fields = _as_fields(batch)
    c, n = state.capacity_steps, state.num_envs
    t = jnp.shape(fields["obs"])[0] if jnp.ndim(fields["obs"]) >= 1 else None
    if t is None or not 1 <= t <= c:
        raise ValueError(f"add_many needs 1 <= T <= capacity_steps = {c} rows, got obs of shape "
                         f"{jnp.shape(fields['obs'])}")
    for name, value in fields.items():
        stored = getattr(state, name)
        expected = (t, n) + stored.shape[2:]
        if jnp.shape(value) != expected:
            raise ValueError(f"{name} must have shape {expected} ([T, num_envs, ...] with "
                             f"T = {t}, num_envs = {n}), got shape {jnp.shape(value)}")
    # Modular row indices handle the wrap in one scatter (distinct, since T <= capacity_steps).
    rows = (state.insert_index + jnp.arange(t, dtype=jnp.int32)) % c
    updated = {
        name: getattr(state, name).at[rows].set(
            jnp.asarray(value).astype(getattr(state, name).dtype),
            unique_indices=True, mode="promise_in_bounds")
        for name, value in fields.items()
    }
    return state.replace(
        **updated,
        insert_index=((state.insert_index + t) % c).astype(jnp.int32),
        size=jnp.minimum(state.size + t, c).astype(jnp.int32),
    )


def add(state: ReplayState, obs: jax.Array, action: jax.Array, reward: jax.Array,
        next_obs: jax.Array, done: jax.Array, step: jax.Array, terminal: jax.Array | None = None
        ) -> ReplayState:
    """Append one row: fields with leading axis ``num_envs`` (``terminal`` not given: zeros)."""
    if terminal is None:
        terminal = jnp.zeros(jnp.shape(done), jnp.float32)
    row = dict(obs=obs, action=action, reward=reward, next_obs=next_obs, done=done, step=step,
               terminal=terminal)
    for name, value in row.items():
        expected = getattr(state, name).shape[1:]
        if jnp.shape(value) != expected:
            raise ValueError(f"{name} must have shape {expected} (num_envs = {state.num_envs}), "
                             f"got shape {jnp.shape(value)}")
    return add_many(state, {name: jnp.asarray(value)[None] for name, value in row.items()})


def can_sample(state: ReplayState, batch_size: int) -> jax.Array:
    """``()`` bool: at least ``batch_size`` transitions are stored; check it before :func:`sample`."""
    b = _positive_int("batch_size", batch_size)
    return state.size * state.num_envs >= b


def _gather(state: ReplayState, position: jax.Array, env: jax.Array, window: int) -> Batch:
    """The transitions at ``position`` (0 = oldest stored row … size-1) and ``env``, both ``[B]``."""
    c = state.capacity_steps
    oldest = state.insert_index - state.size  # may be negative; rows are taken mod c
    row = (oldest + position) % c
    s = state.step[row, env]
    # Look-back m_j (module docstring): never before the episode start nor the oldest stored row.
    back = jnp.arange(window - 1, -1, -1, dtype=jnp.int32)  # k-1-j for j = 0 … k-1
    back = jnp.minimum(back[None, :], jnp.minimum(s, position)[:, None])
    obs_window = state.obs[(row[:, None] - back) % c, env[:, None]]
    next_obs = state.next_obs[row, env]
    next_obs_window = jnp.concatenate([obs_window[:, 1:], next_obs[:, None]], axis=1)
    return Batch(obs_window=obs_window, action=state.action[row, env],
                 reward=state.reward[row, env], next_obs_window=next_obs_window,
                 done=state.done[row, env], terminal=state.terminal[row, env])


def _n_step(state: ReplayState, position: jax.Array, env: jax.Array, window: int, n_step: int,
            gamma) -> Batch:
    """n-step samples starting at ``position``/``env`` (see :func:`sample`)."""
    c = state.capacity_steps
    oldest = state.insert_index - state.size
    row = (oldest + position) % c
    offsets = jnp.arange(n_step, dtype=jnp.int32)
    rows = (row[:, None] + offsets[None, :]) % c                      # [B, n]
    s0 = state.step[row, env]
    # Step i continues the transition's episode when it is stored (not past the newest row), its
    # step index is s0 + i (every auto-reset restarts it at 0) and no earlier step ended the episode.
    stored = position[:, None] + offsets[None, :] <= state.size - 1
    same_episode = state.step[rows, env[:, None]] == s0[:, None] + offsets[None, :]
    done = state.done[rows, env[:, None]]
    previous_not_done = jnp.pad(done[:, :-1], ((0, 0), (1, 0))) == 0
    valid = jnp.cumprod((stored & same_episode & previous_not_done).astype(jnp.int32), axis=1)
    horizon = jnp.sum(valid, axis=1)                                  # m >= 1 (step 0 is valid)
    discounts = jnp.power(jnp.asarray(gamma, jnp.float32), offsets.astype(jnp.float32))
    reward = jnp.sum(valid * discounts[None, :] * state.reward[rows, env[:, None]], axis=1)
    first = _gather(state, position, env, window)
    last = _gather(state, position + horizon - 1, env, window)
    return Batch(obs_window=first.obs_window, action=first.action, reward=reward,
                 next_obs_window=last.next_obs_window, done=last.done,
                 horizon=horizon.astype(jnp.float32), terminal=last.terminal)


def sample(state: ReplayState, key: jax.Array, batch_size: int, window: int, n_step: int = 1,
           gamma=None) -> Batch:
    """Draw ``batch_size`` transitions uniformly with replacement over filled rows × envs (static ints;
    NaN from an empty buffer: check :func:`can_sample`). ``n_step > 1`` (needs ``gamma``) stops early at
    an episode end or the newest stored row."""
    b = _positive_int("batch_size", batch_size)
    k = _positive_int("window", window)
    n = _positive_int("n_step", n_step)
    if n > 1 and gamma is None:
        raise ValueError("sample with n_step > 1 needs gamma (the n-step return discounts by it)")
    key_row, key_env = jax.random.split(key)
    position = jax.random.randint(key_row, (b,), 0, jnp.maximum(state.size, 1), jnp.int32)
    env = jax.random.randint(key_env, (b,), 0, state.num_envs, jnp.int32)
    batch = _gather(state, position, env, k) if n == 1 else _n_step(state, position, env, k, n, gamma)
    empty = state.size == 0
    return jax.tree.map(lambda x: jnp.where(empty, jnp.nan, x), batch)
