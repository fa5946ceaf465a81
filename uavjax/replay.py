"""On-device, time-major replay buffer with episode-aware observation windows.

Data come from ``num_envs`` environments stepped in lockstep. Row ``i`` of the ring holds the
``num_envs`` transitions of one lockstep step, so a ``lax.scan`` rollout's ``[T, num_envs, ...]``
output is written as it is (:func:`add_many`) and each transition is stored exactly once; the
observation windows of the LSTM actor (SPEC §2) are rebuilt at sampling time from the stored
per-transition episode step index ``step`` instead of being stored as k copies.

Window rule (SPEC §2: at reset the window holds k copies of the first observation; windows never
mix two episodes). For the transition in ring row ``r`` of env ``e`` whose ``obs`` has episode step
index ``s``, element ``j`` (0 = oldest, k-1 = newest) of ``obs_window`` is ``obs[r - m_j, e]``
(row index mod ``capacity_steps``) with the look-back

    m_j = min(k - 1 - j, s, u)

where ``u`` is the row's position counted from the oldest row still stored (``u = 0`` for the
oldest, ``u = size - 1`` for the newest). ``next_obs_window`` is ``obs_window[1:]`` followed by the
transition's ``next_obs``, which is exactly the window ending at the next observation, padded the
same way (at a time-limit end it ends at the episode's final observation, never at the next
episode's first one).

Ring overwrite rule (the third term ``u``): once the ring has wrapped, the first rows of an episode
may have been overwritten while its later rows are still stored. Rows ``r - u … r`` of env ``e`` are
all stored and, when ``s > u``, all belong to the transition's episode (its start is older still),
so the look-back is *clamped* at the oldest stored row: the window is padded with copies of that
row's observation instead of the (lost) first one. It therefore never reads a row of another
episode, an overwritten row or an unwritten (zero) row. Only transitions in the oldest ``k - 1``
rows whose episode started before the oldest stored row are affected, i.e. at most a
``(k - 1) / size`` share of the samples. The same clamp makes a buffer whose first stored row is
mid-episode safe. Clamping (rather than rejecting) keeps sampling exactly uniform and never needs a
retry loop inside the compiled program.

Requirement on the caller: every lockstep step of every env is added, in order (an env column is a
contiguous time series) and ``step`` counts 0, 1, 2, … within each episode, restarting at 0 at the
first observation of the next episode. The window rule relies on it. With :class:`VectorEnv`,
``step`` is the pre-step state's ``info["step"]`` and ``next_obs`` is ``info["final_obs"]`` of the
stepped state.

Why not flashbax (0.1.3, installed): its trajectory buffer stores batch-major experience
``[add_batch_size, max_length_time_axis, ...]`` (a scan's time-major output must be swapped first),
and ``sample(state, key, batch_size, sequence_length, period)`` draws fixed-length subsequences
uniformly over start times with no notion of episodes, so windows cross episode boundaries and
would have to be masked and re-padded from stored done flags; its flat buffer builds (s, s') from
consecutive stored steps, which at an auto-reset pairs the final step with the next episode's first
observation unless the final observation is stored separately. Here the layout matches the
lockstep rollout directly and the windows are built from the step index.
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
    """Ring buffer state (a pytree; shapes are static, indices are int32 scalars).

    Attributes:
        obs: ``[capacity_steps, num_envs, obs_size]`` float32, the observation the action was
            chosen on.
        action: ``[capacity_steps, num_envs, action_size]`` float32.
        reward: ``[capacity_steps, num_envs]`` float32.
        next_obs: ``[capacity_steps, num_envs, obs_size]`` float32, the observation after the step
            (at a time-limit end: the episode's final observation).
        done: ``[capacity_steps, num_envs]`` float32, 1.0 where the episode ended at this step.
        step: ``[capacity_steps, num_envs]`` int32, episode step index of ``obs`` (0 at the first).
        terminal: ``[capacity_steps, num_envs]`` float32, 1.0 where the episode *terminated* at this
            step (a crash: no value after it), as opposed to a time-limit end (``done`` alone), through
            which the TD target bootstraps.
        insert_index: ``()`` int32, next row to write.
        size: ``()`` int32, rows filled (``<= capacity_steps``).
    """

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
    """A time-major chunk for :func:`add_many`: every field has leading axes ``[T, num_envs]``.

    ``obs``/``next_obs`` ``[T, num_envs, obs_size]``, ``action`` ``[T, num_envs, action_size]``,
    ``reward``/``done`` ``[T, num_envs]`` and ``step`` ``[T, num_envs]`` (int); ``terminal``
    ``[T, num_envs]`` (optional: zeros).
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    done: jax.Array
    step: jax.Array
    terminal: Any = None


class Batch(NamedTuple):
    """A sampled batch of ``B`` transitions with windows of ``k`` observations, oldest first.

    ``obs_window`` ``[B, k, obs_size]`` (ends at the transition's ``obs``), ``action``
    ``[B, action_size]``, ``reward`` ``[B]``, ``next_obs_window`` ``[B, k, obs_size]`` (ends at
    ``next_obs``), ``done`` ``[B]``. ``horizon`` is ``None`` for one-step samples; for n-step
    samples (:func:`sample` with ``n_step > 1``) it is ``[B]`` float32, the number ``m`` of steps
    the sample spans: ``reward`` is then ``Σ_{i<m} γ^i r_{t+i}``, and ``next_obs_window``, ``done`` and
    ``terminal`` ``[B]`` belong to the observation ``m`` steps later (bootstrap with ``γ^m``).
    """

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
    """Append a time-major chunk of ``T`` rows (``1 <= T <= capacity_steps``), wrapping the ring.

    ``batch`` is a :class:`Transition` (or a mapping / object with the same fields) whose fields
    have leading axes ``[T, num_envs]``; values are cast to the stored dtypes. Row ``i`` of the
    chunk goes to ring row ``(insert_index + i) % capacity_steps``, overwriting the oldest rows.
    """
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
    # Modular row indices handle the wrap in one scatter. The indices are distinct because
    # T <= capacity_steps; on CPU this scatter copies contiguous rows, as fast as
    # dynamic_update_slice (measured: 24.6 MB chunk in 3.3 ms either way).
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
    """Append one row: ``obs``/``next_obs`` ``(num_envs, obs_size)``, ``action``
    ``(num_envs, action_size)``, ``reward``/``done``/``step``/``terminal`` ``(num_envs,)``
    (``terminal`` not given: zeros)."""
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
    """``()`` bool: at least ``batch_size`` transitions (and so at least one row) are stored.

    :func:`sample` draws with replacement, so any non-empty buffer gives valid samples; this is the
    check callers must make (e.g. in a ``lax.cond`` or by the warm-up schedule) before training.
    """
    b = _positive_int("batch_size", batch_size)
    return state.size * state.num_envs >= b


def _gather(state: ReplayState, position: jax.Array, env: jax.Array, window: int) -> Batch:
    """The transitions at ``position`` (0 = oldest stored row … size-1) and ``env``, both ``[B]``."""
    c = state.capacity_steps
    oldest = state.insert_index - state.size  # may be negative; rows are taken mod c
    row = (oldest + position) % c
    s = state.step[row, env]
    # Look-back of window element j (see the module docstring): never before the episode start
    # (s) nor before the oldest stored row (position).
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
    # The cumprod keeps steps up to the first one that fails, so "no earlier step ended" is just
    # "the previous step did not end".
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
    """Draw ``batch_size`` transitions uniformly (with replacement) over filled rows × envs.

    ``batch_size``, ``window`` (k >= 1) and ``n_step`` are static Python ints. Returns a
    :class:`Batch` with ``obs_window``/``next_obs_window`` ``[B, k, obs_size]``, ``action``
    ``[B, action_size]``, ``reward``/``done`` ``[B]``. Callers must check :func:`can_sample` first:
    from an empty buffer every float field is NaN (so that a loss fails loudly instead of learning
    from zeros).

    ``n_step > 1`` (needs ``gamma``, a scalar that may be traced): each sample spans the
    ``m = min(n_step, …)`` steps ``t … t+m-1`` of its env that belong to its episode and are
    stored, so it stops early at an episode end (time limit or ``done``) and at the newest stored
    row; ``reward = Σ_{i<m} γ^i r_{t+i}``, ``next_obs_window``/``done`` are those of step
    ``t+m-1`` and ``horizon = m``. The start is uniform as for one-step samples.
    """
    b = _positive_int("batch_size", batch_size)
    k = _positive_int("window", window)
    n = _positive_int("n_step", n_step)
    if n > 1 and gamma is None:
        raise ValueError("sample with n_step > 1 needs gamma (the n-step return discounts by it)")
    key_row, key_env = jax.random.split(key)
    # Independent uniform row position and env = uniform over the size × num_envs product.
    position = jax.random.randint(key_row, (b,), 0, jnp.maximum(state.size, 1), jnp.int32)
    env = jax.random.randint(key_env, (b,), 0, state.num_envs, jnp.int32)
    batch = _gather(state, position, env, k) if n == 1 else _n_step(state, position, env, k, n, gamma)
    empty = state.size == 0
    return jax.tree.map(lambda x: jnp.where(empty, jnp.nan, x), batch)
