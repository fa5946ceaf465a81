"""Tests of the time-major replay buffer and its episode-aware windows (uavjax.replay).

The data are built by hand: each observation encodes (env, episode id, step, final marker, time), so
a window's contents can be checked exactly against the episode history.
"""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uavjax import replay

OBS, ACT = 15, 6
add_many = jax.jit(replay.add_many)  # one compile per chunk length, shared by the tests


def simulate(lengths: list[list[int]], steps: int):
    """Lockstep history of ``len(lengths)`` envs; env e runs episodes of lengths ``lengths[e]``
    (cycled). Returns time-major numpy fields ``[steps, num_envs, ...]`` and the truth tables
    ``ep[t, e]``, ``st[t, e]``.

    obs = (env, episode id >= 1, step, 0, t + 1); next_obs is the next obs of the same episode, or
    at a time-limit end the final observation (env, id, L, 1, t + 2). action[0] = t + 1,
    action[1] = env encode the transition's identity.
    """
    n = len(lengths)
    f = {k: np.zeros((steps, n) + s, np.float32)
         for k, s in [("obs", (OBS,)), ("action", (ACT,)), ("reward", ()), ("next_obs", (OBS,)),
                      ("done", ())]}
    f["step"] = np.zeros((steps, n), np.int32)
    ep = np.zeros((steps, n), np.int64)
    st = np.zeros((steps, n), np.int64)
    for e in range(n):
        episode, s = 0, 0
        for t in range(steps):
            length = lengths[e][episode % len(lengths[e])]
            ep[t, e], st[t, e] = episode + 1, s
            f["obs"][t, e, :5] = (e, episode + 1, s, 0, t + 1)
            last = s + 1 == length
            f["next_obs"][t, e, :5] = (e, episode + 1, s + 1, 1.0 if last else 0.0, t + 2)
            f["action"][t, e, :2] = (t + 1, e)
            f["reward"][t, e] = -(t + 1) - 0.01 * e
            f["done"][t, e] = float(last)
            f["step"][t, e] = s
            episode, s = (episode + 1, 0) if last else (episode, s + 1)
    return f, ep, st


def chunk(f, lo: int, hi: int) -> replay.Transition:
    return replay.Transition(**{k: jnp.asarray(v[lo:hi]) for k, v in f.items()})


def fill(f, capacity: int, chunks: list[int]) -> replay.ReplayState:
    n = f["obs"].shape[1]
    state = replay.init(capacity, n, OBS, ACT)
    t = 0
    for size in chunks:
        state = add_many(state, chunk(f, t, t + size))
        t += size
    return state


@partial(jax.jit, static_argnums=3)
def gather_all(state, position, env, window):
    return replay._gather(state, position, env, window)


def all_cells(state):
    """Every filled (position, env) pair, position 0 = oldest stored row."""
    size, n = int(state.size), state.num_envs
    pos, env = np.meshgrid(np.arange(size), np.arange(n), indexing="ij")
    return jnp.asarray(pos.ravel(), jnp.int32), jnp.asarray(env.ravel(), jnp.int32)


def expected_window(f, ep, st, t: int, e: int, k: int, first_time: int):
    """Window rule from the full history: obs of steps max(s - (k-1-j), ...) of the same episode,
    clamped at the oldest stored time ``first_time``; the next window ends at next_obs."""
    s = st[t, e]
    win = [f["obs"][t - min(k - 1 - j, s, t - first_time), e] for j in range(k)]
    return np.stack(win), np.stack(win[1:] + [f["next_obs"][t, e]])


def test_windows_padding_and_no_episode_crossing():
    # Episodes of different lengths (incl. length 1) follow each other in one env column.
    lengths = [[3, 5, 2], [1, 4], [6], [2, 1, 1, 3]]
    f, ep, st = simulate(lengths, 14)
    state = fill(f, 16, [5, 9])  # no wrap: every episode start is stored
    k = 4
    pos, env = all_cells(state)
    b = jax.device_get(gather_all(state, pos, env, k))
    for i, (t, e) in enumerate(zip(np.asarray(pos), np.asarray(env))):
        want_obs, want_next = expected_window(f, ep, st, t, e, k, 0)
        np.testing.assert_array_equal(b.obs_window[i], want_obs)
        np.testing.assert_array_equal(b.next_obs_window[i], want_next)
        # Never another episode, never another env; oldest first; padding = first obs repeats.
        assert np.all(b.obs_window[i, :, 1] == ep[t, e]) and np.all(b.obs_window[i, :, 0] == e)
        steps = b.obs_window[i, :, 2]
        assert np.all(np.diff(steps) >= 0) and steps[-1] == st[t, e]
        if st[t, e] < k - 1:
            assert np.all(steps[: k - 1 - st[t, e]] == 0)
        np.testing.assert_array_equal(b.action[i], f["action"][t, e])
        assert b.reward[i] == f["reward"][t, e] and b.done[i] == f["done"][t, e]


def test_next_obs_window_at_time_limit_end_uses_final_obs():
    f, ep, st = simulate([[3]], 7)  # episodes end at t = 2 and t = 5
    state = fill(f, 8, [7])
    b = jax.device_get(gather_all(state, jnp.array([2, 5, 3], jnp.int32),
                                  jnp.zeros(3, jnp.int32), 3))
    for i, t in enumerate([2, 5]):
        assert b.done[i] == 1.0
        last = b.next_obs_window[i, -1]
        # The final observation of the same episode (marker 1, step 3), not the next first obs.
        np.testing.assert_array_equal(last[:5], [0, ep[t, 0], 3, 1, t + 2])
        np.testing.assert_array_equal(b.next_obs_window[i, :2, 2], [1, 2])
    # The next episode's first transition (t = 3) pads with its own first obs only.
    np.testing.assert_array_equal(b.obs_window[2, :, 1], [2, 2, 2])
    np.testing.assert_array_equal(b.obs_window[2, :, 2], [0, 0, 0])
    np.testing.assert_array_equal(b.next_obs_window[2, :, 2], [0, 0, 1])


def test_ring_wraparound():
    f, _, _ = simulate([[4], [3, 2]], 22)
    state = replay.init(7, 2, OBS, ACT)
    t = 0
    for size in [3, 5, 6, 7, 1]:  # the 5-, 6- and 7-row chunks cross the end of the ring
        state = add_many(state, chunk(f, t, t + size))
        t += size
        assert int(state.insert_index) == t % 7 and int(state.size) == min(t, 7)
        # Physical row (t' mod 7) holds time t' for the last min(t, 7) times.
        for tt in range(max(0, t - 7), t):
            np.testing.assert_array_equal(np.asarray(state.obs[tt % 7]), f["obs"][tt])
            np.testing.assert_array_equal(np.asarray(state.step[tt % 7]), f["step"][tt])
            np.testing.assert_array_equal(np.asarray(state.next_obs[tt % 7]), f["next_obs"][tt])


def test_overwritten_episode_start_clamps_to_oldest_stored_row():
    # Env 0: one long episode; env 1: short episodes. 12 steps into a 5-row ring: rows t = 7 … 11.
    f, ep, st = simulate([[50], [2]], 12)
    state = fill(f, 5, [4, 4, 4])
    k = 4
    b = jax.device_get(gather_all(state, jnp.arange(5, dtype=jnp.int32),
                                  jnp.zeros(5, jnp.int32), k))
    for u in range(5):
        t = 7 + u
        times = b.obs_window[u, :, 4] - 1
        # Look-back clamped at the oldest stored time 7, never an overwritten (older) row.
        np.testing.assert_array_equal(times, [max(7, t - (k - 1 - j)) for j in range(k)])
        assert np.all(b.obs_window[u, :, 1] == 1)  # one episode throughout
        np.testing.assert_array_equal(b.next_obs_window[u, :-1], b.obs_window[u, 1:])
        np.testing.assert_array_equal(b.next_obs_window[u, -1], f["next_obs"][t, 0])
    # Env 1: episode starts are stored (or the episode start is the oldest row): normal padding.
    b1 = jax.device_get(gather_all(state, jnp.arange(5, dtype=jnp.int32),
                                   jnp.ones(5, jnp.int32), k))
    for u in range(5):
        want, want_next = expected_window(f, ep, st, 7 + u, 1, k, 7)
        np.testing.assert_array_equal(b1.obs_window[u], want)
        np.testing.assert_array_equal(b1.next_obs_window[u], want_next)


def reference_windows(obs, next_obs, step, k):
    """Plain-numpy window rule on a ring already unrolled oldest-first (``[size, n, ...]``): walk
    back from each row, stopping at an episode start (step 0) or at the oldest stored row."""
    size, n = step.shape
    out, out_next = np.zeros((size, n, k, obs.shape[-1])), np.zeros((size, n, k, obs.shape[-1]))
    for u in range(size):
        for e in range(n):
            win, cur = [obs[u, e]], u
            for _ in range(k - 1):
                if step[cur, e] > 0 and cur > 0:
                    cur -= 1
                win.insert(0, obs[cur, e])
            out[u, e] = np.stack(win)
            out_next[u, e] = np.stack(win[1:] + [next_obs[u, e]])
    return out, out_next


def test_matches_numpy_reference_on_random_data():
    rng = np.random.default_rng(0)
    n, cap, total = 3, 9, 31
    lengths = [list(rng.integers(1, 7, size=8)) for _ in range(n)]
    f, _, _ = simulate(lengths, total)
    f["obs"] = rng.normal(size=f["obs"].shape).astype(np.float32)  # contents: random numbers
    f["next_obs"] = rng.normal(size=f["next_obs"].shape).astype(np.float32)
    state, t = replay.init(cap, n, OBS, ACT), 0
    while t < total:
        size = int(min(rng.integers(1, cap + 1), total - t))
        state = add_many(state, chunk(f, t, t + size))
        t += size
        lo = max(0, t - cap)  # stored times, oldest first
        # All filled cells; a fixed-length index list (repeating the newest row while the ring is
        # not full) keeps one compiled gather per k.
        pos, env = np.meshgrid(np.minimum(np.arange(cap), t - lo - 1), np.arange(n), indexing="ij")
        pos, env = pos.ravel(), env.ravel()
        for k in (1, 3, 5):
            b = jax.device_get(gather_all(state, jnp.asarray(pos, jnp.int32),
                                          jnp.asarray(env, jnp.int32), k))
            want, want_next = reference_windows(f["obs"][lo:t], f["next_obs"][lo:t],
                                                f["step"][lo:t], k)
            np.testing.assert_array_equal(b.obs_window, want[pos, env])
            np.testing.assert_array_equal(b.next_obs_window, want_next[pos, env])
            if k == 1:
                np.testing.assert_array_equal(b.obs_window[:, 0], f["obs"][lo:t][pos, env])


def test_sampling_uniform_over_filled_rows_and_envs():
    f, _, _ = simulate([[3], [2], [5], [4]], 10)
    sample = jax.jit(replay.sample, static_argnums=(2, 3))
    n_draws = 16000
    for filled, live in [(4, range(0, 4)), (10, range(4, 10))]:  # partial, then after a wrap
        state = fill(f, 6, [filled] if filled <= 6 else [5, 5])
        b = jax.device_get(sample(state, jax.random.key(filled), n_draws, 2))
        times = b.action[:, 0].astype(int) - 1
        envs = b.action[:, 1].astype(int)
        assert set(times) == set(live)  # every stored row reached, no unfilled/overwritten row
        counts = np.zeros((10, 4))
        np.add.at(counts, (times, envs), 1)
        expect = n_draws / (len(live) * 4)
        assert np.all(np.abs(counts[list(live)] - expect) < 0.2 * expect)
        # The sampled window really ends at the sampled transition's obs.
        np.testing.assert_array_equal(b.obs_window[:, -1, 4], times + 1)


def test_empty_buffer_and_can_sample():
    sample = jax.jit(replay.sample, static_argnums=(2, 3))
    can_sample = jax.jit(replay.can_sample, static_argnums=1)
    state = replay.init(4, 2, OBS, ACT)
    assert not bool(can_sample(state, 1))
    b = sample(state, jax.random.key(0), 3, 2)
    assert all(np.all(np.isnan(np.asarray(x))) for x in b if x is not None)
    f, _, _ = simulate([[3], [3]], 2)
    state = fill(f, 4, [1])
    assert bool(can_sample(state, 2)) and not bool(can_sample(state, 3))
    assert not np.any(np.isnan(np.asarray(sample(state, jax.random.key(0), 3, 2).obs_window)))


def test_shapes_and_errors():
    state = replay.init(4, 3, OBS, ACT)
    assert state.obs.shape == (4, 3, OBS) and state.action.shape == (4, 3, ACT)
    assert state.step.dtype == jnp.int32 and state.size.dtype == jnp.int32
    z = jnp.zeros
    good = dict(obs=z((3, OBS)), action=z((3, ACT)), reward=z(3), next_obs=z((3, OBS)),
                done=z(3), step=z(3, jnp.int32))
    with pytest.raises(ValueError, match=r"obs must have shape \(3, 15\)"):
        jax.jit(replay.add)(state, **{**good, "obs": z((2, OBS))})  # raised while tracing
    with pytest.raises(ValueError, match=r"done must have shape \(3,\)"):
        replay.add(state, **{**good, "done": z((3, 1))})
    rows = {k: jnp.broadcast_to(v, (5,) + v.shape) for k, v in good.items()}
    with pytest.raises(ValueError, match="T <= capacity_steps = 4"):
        replay.add_many(state, rows)
    with pytest.raises(ValueError, match=r"action must have shape \(2, 3, 6\)"):
        replay.add_many(state, {**{k: v[:2] for k, v in rows.items()}, "action": z((2, 3, 5))})
    with pytest.raises(ValueError, match="window"):
        replay.sample(state, jax.random.key(0), 8, 0)
    with pytest.raises(ValueError, match="capacity_steps"):
        replay.init(0, 3, OBS, ACT)
    state = jax.jit(replay.add)(state, **good)
    b = jax.jit(replay.sample, static_argnums=(2, 3))(state, jax.random.key(0), 8, 5)
    assert b.obs_window.shape == (8, 5, OBS) and b.next_obs_window.shape == (8, 5, OBS)
    assert b.action.shape == (8, ACT) and b.reward.shape == (8,) and b.done.shape == (8,)


def test_jit_scan_add_equals_add_many():
    f, _, _ = simulate([[3], [5]], 9)
    data = chunk(f, 0, 9)

    @jax.jit
    def scanned(state, data):
        def body(s, x):
            return replay.add(s, x.obs, x.action, x.reward, x.next_obs, x.done, x.step), None
        return jax.lax.scan(body, state, data)[0]

    state0 = replay.init(6, 2, OBS, ACT)
    a = scanned(state0, data)
    b = add_many(add_many(state0, chunk(f, 0, 4)), chunk(f, 4, 9))  # the second chunk wraps
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert int(a.size) == 6 and int(a.insert_index) == 3


@partial(jax.jit, static_argnums=(3, 4))
def n_step_all(state, position, env, window, n_step, gamma):
    return replay._n_step(state, position, env, window, n_step, gamma)


def test_n_step_samples_match_a_plain_numpy_walk():
    """n-step reward, horizon, next window and done against a walk over the unrolled history that
    stops at an episode end (done) and at the newest stored row; includes a wrapped ring."""
    rng = np.random.default_rng(3)
    n, cap, total, gamma = 3, 11, 27, 0.9
    lengths = [list(rng.integers(1, 6, size=8)) for _ in range(n)]
    f, _, _ = simulate(lengths, total)
    f["obs"] = rng.normal(size=f["obs"].shape).astype(np.float32)
    f["next_obs"] = rng.normal(size=f["next_obs"].shape).astype(np.float32)
    f["reward"] = rng.normal(size=f["reward"].shape).astype(np.float32)
    for stop in (7, total):  # ring not yet full, and wrapped
        state = fill(f, cap, [stop] if stop <= cap else [cap] * (stop // cap) + [stop % cap])
        lo = max(0, stop - cap)
        obs, nxt, step = f["obs"][lo:stop], f["next_obs"][lo:stop], f["step"][lo:stop]
        rew, done = f["reward"][lo:stop], f["done"][lo:stop]
        pos, env = all_cells(state)
        for k, n_step in ((1, 3), (4, 4)):
            b = jax.device_get(n_step_all(state, pos, env, k, n_step, jnp.float32(gamma)))
            _, want_next = reference_windows(obs, nxt, step, k)
            for i, (u, e) in enumerate(zip(np.asarray(pos), np.asarray(env))):
                m, ret = 0, 0.0
                while m < n_step and u + m < len(step):
                    ret += gamma**m * rew[u + m, e]
                    m += 1
                    if done[u + m - 1, e]:
                        break
                assert b.horizon[i] == m
                np.testing.assert_allclose(b.reward[i], ret, rtol=1e-5, atol=1e-6)
                np.testing.assert_array_equal(b.next_obs_window[i], want_next[u + m - 1, e])
                assert b.done[i] == done[u + m - 1, e]
            want, _ = reference_windows(obs, nxt, step, k)
            np.testing.assert_array_equal(b.obs_window, want[np.asarray(pos), np.asarray(env)])


def test_n_step_needs_gamma_and_one_step_has_no_horizon():
    f, _, _ = simulate([[3], [4]], 6)
    state = fill(f, 8, [6])
    with pytest.raises(ValueError, match="gamma"):
        replay.sample(state, jax.random.PRNGKey(0), 4, 2, n_step=3)
    assert replay.sample(state, jax.random.PRNGKey(0), 4, 2).horizon is None
