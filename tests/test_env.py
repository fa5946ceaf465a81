"""The brax environment (docs/task.md §1–2) checked against hand calculations and against the independent NumPy
implementation in ``experiments/numpy_env.py``: observation layout, reward, episode end, dt, action
noise, non-finite and malformed actions, configuration errors, the brax registry, batched auto-reset
with fresh draws, vmap and jit consistency."""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import norm

from experiments.numpy_env import NumpyTrackingEnv
from uavjax.envs import OBSERVATION_LAYOUT, OBSERVATION_SIZE, EnvConfig, UAVState, UAVTrackingEnv
from uavjax.envs import VectorEnv, make_env
from uavjax.envs.references import get_reference, sincos
from uavjax.envs.uav_env import compute_once


def spiral_np(t, radius=3.0, rate=0.3, climb=0.3):
    """Position and velocity of the paper's spiral at time(s) t, float64."""
    t = np.asarray(t, np.float64)
    pos = np.stack([radius * np.cos(rate * t), radius * np.sin(rate * t), climb * t], -1)
    vel = np.stack([-radius * rate * np.sin(rate * t), radius * rate * np.cos(rate * t),
                    np.full_like(t, climb)], -1)
    return pos, vel


class VmappedEnv:
    """``env.step`` over a batch, no auto-reset."""

    def __init__(self, env):
        self.step = jax.vmap(env.step)


def run_steps(env, state, actions):
    """Jitted scan of ``env.step`` over ``actions`` (T, ...) returning the stacked states."""
    @jax.jit
    def run(s, acts):
        def body(s, a):
            s = env.step(s, a)
            return s, s
        return jax.lax.scan(body, s, acts)[1]
    return run(state, jnp.asarray(actions))


# -- observation, reward, episode ------------------------------------------------------------------

def test_reset_observation_layout_at_rest():
    env = make_env("paper")
    s = env.reset(jax.random.key(0))
    assert env.observation_size == OBSERVATION_SIZE == 15 and env.action_size == 6
    obs = np.asarray(s.obs)
    assert obs.shape == (15,) and obs.dtype == np.float32
    np.testing.assert_array_equal(obs[:12], 0.0)                      # at rest at the origin
    np.testing.assert_allclose(obs[12:15], [3.0, 0.0, 0.0], atol=1e-7)  # p_ref(0)
    assert int(s.info["step"]) == 0 and float(s.done) == 0.0 and float(s.reward) == 0.0
    assert set(OBSERVATION_LAYOUT) == {"position", "velocity", "attitude", "angular_velocity",
                                       "target_position"}


def test_observation_layout_after_steps():
    env = make_env("paper")
    actions = np.random.default_rng(0).uniform(-6, 6, (23, 6)).astype(np.float32)
    traj = run_steps(env, env.reset(jax.random.key(0)), actions)
    obs = np.asarray(traj.obs)
    ps = traj.pipeline_state
    for name, field in [("position", ps.position), ("velocity", ps.velocity),
                        ("attitude", ps.attitude), ("angular_velocity", ps.angular_velocity)]:
        np.testing.assert_array_equal(obs[:, OBSERVATION_LAYOUT[name]], np.asarray(field))
    step = np.asarray(traj.info["step"])
    np.testing.assert_array_equal(step, np.arange(1, 24))
    p_ref, v_ref = spiral_np(step * 0.1)
    np.testing.assert_allclose(obs[:, OBSERVATION_LAYOUT["target_position"]], p_ref, atol=3e-6)
    np.testing.assert_array_equal(obs[:, 12:15], np.asarray(traj.info["target_position"]))
    np.testing.assert_allclose(np.asarray(traj.info["target_velocity"]), v_ref, atol=3e-6)


@pytest.mark.parametrize("integrator", ["explicit", "semi_implicit"])
def test_reward_by_hand(integrator):
    lam, dt = 0.25, 0.1
    env = make_env("paper", reward_scale=lam, integrator=integrator)
    p = np.array([2.5, 0.4, -0.3], np.float32)
    v = np.array([0.2, 0.9, 0.1], np.float32)
    start = UAVState(jnp.asarray(p), jnp.asarray(v), jnp.zeros(3), jnp.zeros(3))
    s0 = env.reset_to(start, {"radius": 3.0, "rate": 0.3, "climb": 0.3}, jax.random.key(0))
    a = np.array([1.0, -2.0, 0.5, 0.0, 0.0, 0.0], np.float32)
    s1 = env.step(s0, jnp.asarray(a))
    v1 = v + a[:3] * dt
    p1 = p + (v if integrator == "explicit" else v1) * dt
    target, _ = spiral_np(dt)
    expected = -lam * np.mean(np.abs(p1 - target))
    np.testing.assert_allclose(float(s1.reward), expected, rtol=1e-5)
    np.testing.assert_allclose(float(s1.metrics["position_error"]), -expected / lam, rtol=1e-5)
    assert s1.reward.dtype == jnp.float32


def test_reward_does_not_depend_on_the_current_action_under_explicit_euler():
    env = make_env("paper")
    s0 = env.reset(jax.random.key(0))
    r = [float(env.step(s0, jnp.full(6, a)).reward) for a in (-5.0, 0.0, 5.0)]
    assert r[0] == r[1] == r[2]


def test_episode_ends_by_time_limit_as_truncation():
    env = make_env("paper", episode_steps=5)
    traj = run_steps(env, env.reset(jax.random.key(0)), np.zeros((6, 6), np.float32))
    done = np.asarray(traj.done)
    np.testing.assert_array_equal(done[:5], [0, 0, 0, 0, 1])
    np.testing.assert_array_equal(np.asarray(traj.info["truncation"])[:5], done[:5])
    assert traj.done.dtype == jnp.float32


def test_dt_005_episode_is_400_steps_of_the_same_20_seconds():
    env = make_env("paper", dt=0.05, episode_steps=400)
    assert env.config.duration == pytest.approx(20.0)
    a = np.array([1.0, 2.0, -3.0, 0.5, -0.5, 1.0], np.float32)
    traj = run_steps(env, env.reset(jax.random.key(0)), np.tile(a, (400, 1)))
    n = np.arange(1, 401)[:, None]
    # Closed forms for a constant action from rest (explicit Euler) at dt = 0.05.
    np.testing.assert_allclose(np.asarray(traj.pipeline_state.velocity), a[:3] * 0.05 * n, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(traj.pipeline_state.position),
                               a[:3] * 0.05**2 * n * (n - 1) / 2, rtol=1e-4, atol=1e-5)
    p_ref, _ = spiral_np(n[:, 0] * 0.05)
    np.testing.assert_allclose(np.asarray(traj.obs)[:, 12:15], p_ref, atol=1e-5)
    done = np.asarray(traj.done)
    assert done[-1] == 1.0 and done[:-1].sum() == 0.0


# -- action noise -----------------------------------------------------------------------------------

_ROLLOUTS = {}


def executed_actions(config: EnvConfig, action, num_envs, steps):
    """The actions the model executed, inferred from the velocity changes of ``num_envs`` vehicles
    starting at rest. One compiled program per (config, shape), shared between tests."""
    key = (config, num_envs, steps)
    if key not in _ROLLOUTS:
        env = UAVTrackingEnv(config)

        @jax.jit
        def run(keys, acts):
            def body(s, a):
                s = jax.vmap(env.step)(s, a)
                return s, jnp.concatenate([s.pipeline_state.velocity,
                                           s.pipeline_state.angular_velocity], -1)
            return jax.lax.scan(body, jax.vmap(env.reset)(keys), acts)[1]
        _ROLLOUTS[key] = run
    acts = jnp.broadcast_to(jnp.asarray(action, jnp.float32), (steps, num_envs, 6))
    rates = np.asarray(_ROLLOUTS[key](jax.random.split(jax.random.key(42), num_envs), acts))
    rates = np.concatenate([np.zeros((1, num_envs, 6), np.float32), rates], 0)   # from rest
    return np.diff(rates.astype(np.float64), axis=0) / config.dt


NOISY = EnvConfig(action_noise_std=0.5)


def test_action_noise_mean_and_std():
    sigma, n_envs, steps = 0.5, 2048, 3
    assert NOISY.action_noise_std == sigma
    eps = executed_actions(NOISY, np.zeros(6), n_envs, steps)
    n = eps.size
    assert abs(eps.mean()) < 5 * sigma / math.sqrt(n)                     # 5 standard errors
    assert abs(eps.std() - sigma) < 5 * sigma / math.sqrt(2 * n)          # se of a sample std
    # Every element and every step gets its own draw: per-element stds and correlations.
    flat = eps.reshape(-1, 6)
    m = flat.shape[0]
    np.testing.assert_allclose(flat.std(0), sigma, atol=5 * sigma / math.sqrt(2 * m))
    corr = np.corrcoef(flat.T)
    assert np.abs(corr - np.eye(6)).max() < 5 / math.sqrt(m)
    step_corr = np.corrcoef(eps[0].ravel(), eps[1].ravel())[0, 1]
    assert abs(step_corr) < 5 / math.sqrt(eps[0].size)
    assert abs(np.corrcoef(eps[0, :-1].ravel(), eps[0, 1:].ravel())[0, 1]) < 5 / math.sqrt(m)


def test_noisy_action_is_clipped_after_adding_the_noise():
    sigma, mu, bound = NOISY.action_noise_std, 4.8, 5.0
    executed = executed_actions(NOISY, np.full(6, mu), 2048, 3)   # independent draws every step
    assert executed.max() <= bound + 1e-5
    z = (bound - mu) / sigma
    at_bound = np.mean(executed > bound - 1e-4)
    n = executed.size
    p = 1 - norm.cdf(z)                                                   # P(mu + eps > 5)
    assert abs(at_bound - p) < 5 * math.sqrt(p * (1 - p) / n)
    # E[min(X, c)] for X ~ N(mu, sigma^2): mu Φ(z) - sigma φ(z) + c (1 - Φ(z)).
    mean = mu * norm.cdf(z) - sigma * norm.pdf(z) + bound * (1 - norm.cdf(z))
    assert abs(executed.mean() - mean) < 5 * sigma / math.sqrt(n)


def test_no_noise_by_default_is_deterministic():
    executed = executed_actions(EnvConfig(), np.full(6, 1.25), 8, 2)
    np.testing.assert_allclose(executed, 1.25, rtol=1e-5)


# -- bad input ---------------------------------------------------------------------------------------

def test_nonfinite_action_never_corrupts_the_state():
    env = make_env("paper")
    s0 = env.reset(jax.random.key(0))
    bad = jnp.array([jnp.nan, 1.0, jnp.inf, -jnp.inf, 0.5, jnp.nan])
    s1 = jax.jit(env.step)(s0, bad)
    for leaf in jax.tree.leaves(s1.pipeline_state) + [s1.obs, s1.reward]:
        assert np.all(np.isfinite(np.asarray(leaf)))
    assert float(s1.info["nonfinite_action"]) == 1.0
    # Non-finite elements count as 0: the same as stepping with them zeroed.
    ref = env.step(s0, jnp.array([0.0, 1.0, 0.0, 0.0, 0.5, 0.0]))
    np.testing.assert_array_equal(np.asarray(s1.pipeline_state.velocity),
                                  np.asarray(ref.pipeline_state.velocity))
    np.testing.assert_array_equal(np.asarray(s1.pipeline_state.angular_velocity),
                                  np.asarray(ref.pipeline_state.angular_velocity))
    s2 = env.step(s1, jnp.zeros(6))
    assert float(s2.info["nonfinite_action"]) == 0.0


@pytest.mark.parametrize("shape", [(5,), (7,), (1, 6), (2, 6), ()])
def test_wrong_action_shape_is_a_clear_error_at_trace_time(shape):
    env = make_env("paper")
    s0 = env.reset(jax.random.key(0))
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        jax.jit(env.step)(s0, jnp.zeros(shape))
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        env.step(s0, np.zeros(shape, np.float32))


@pytest.mark.parametrize("dtype", [jnp.int32, jnp.bool_, jnp.uint8])
def test_wrong_action_dtype_is_a_clear_error(dtype):
    env = make_env("paper")
    s0 = env.reset(jax.random.key(0))
    with pytest.raises(TypeError, match=r"floating.*shape \(6,\)"):
        jax.jit(env.step)(s0, jnp.zeros(6, dtype))


def test_vector_env_wrong_action_shape_names_the_batch_shape():
    venv = VectorEnv(make_env("paper"), 3)
    s = jax.jit(venv.reset)(jax.random.key(0))
    with pytest.raises(ValueError, match=r"\(3, 6\)"):
        jax.jit(venv.step)(s, jnp.zeros((6,)))
    with pytest.raises(ValueError, match="num_envs"):
        VectorEnv(make_env("paper"), 0)


def test_unknown_names_list_the_known_ones():
    with pytest.raises(ValueError, match=r"unknown environment 'nope'.*'paper'"):
        make_env("nope")
    with pytest.raises(ValueError, match=r"unknown trajectory 'nope'.*'spiral'"):
        make_env("paper", trajectory="nope")
    with pytest.raises(ValueError, match=r"no parameter.*'radius2'.*'climb', 'radius', 'rate'"):
        make_env("paper", trajectory_params={"radius2": 2.0})
    with pytest.raises(ValueError, match=r"unknown EnvConfig field.*'dtt'.*known fields.*'dt'"):
        make_env("paper", dtt=0.05)


@pytest.mark.parametrize("field, value", [
    ("dt", 0.0), ("dt", -0.1), ("dt", float("nan")), ("dt", "0.1"), ("episode_steps", 0),
    ("episode_steps", 2.5), ("episode_steps", True), ("reward_scale", 0.0), ("action_noise_std", -0.1),
    ("integrator", "rk4"), ("initial_state", "anywhere"), ("initial_position_range", -1.0),
    ("initial_velocity_range", float("inf")),
])
def test_invalid_config_field_is_an_error_naming_the_field(field, value):
    with pytest.raises(ValueError, match=f"EnvConfig.{field}"):
        EnvConfig(**{field: value})
    with pytest.raises(ValueError, match=f"EnvConfig.{field}"):
        make_env("paper", **{field: value})


def test_env_is_registered_in_brax():
    import brax.envs
    env = brax.envs.get_environment("paper")
    assert isinstance(env, UAVTrackingEnv) and env.config == EnvConfig()
    env = brax.envs.get_environment("paper", dt=0.05, episode_steps=400)
    assert env.config.dt == 0.05 and env.config.episode_steps == 400
    s = env.step(env.reset(jax.random.key(0)), jnp.zeros(6))
    assert isinstance(s, brax.envs.State) and isinstance(s.pipeline_state, UAVState)


# -- batched auto-reset with fresh draws --------------------------------------------------------------

def test_vector_env_auto_reset_draws_fresh_random_starts():
    env = make_env("paper", initial_state="random_offset", episode_steps=3, action_noise_std=0.5)
    n = 6
    venv = VectorEnv(env, n)
    s = jax.jit(venv.reset)(jax.random.key(7))
    first = np.asarray(s.pipeline_state.position)
    cfg = env.config
    assert np.all(np.abs(first) <= cfg.initial_position_range)
    assert np.all(np.abs(np.asarray(s.pipeline_state.velocity)) <= cfg.initial_velocity_range)
    np.testing.assert_array_equal(np.asarray(s.pipeline_state.attitude), 0.0)
    assert len({tuple(row) for row in first}) == n                      # different envs differ
    keys0 = np.asarray(jax.random.key_data(s.info["rng"]))

    step = jax.jit(venv.step)
    action = jnp.zeros((n, 6))
    # Before any episode ends, VectorEnv is the vmapped env plus final_obs.
    plain = jax.jit(jax.vmap(env.step))(s.replace(info={k: v for k, v in s.info.items()
                                                         if k != "final_obs"}), action)
    first_step = step(s, action)
    np.testing.assert_array_equal(np.asarray(first_step.obs), np.asarray(plain.obs))
    np.testing.assert_array_equal(np.asarray(first_step.reward), np.asarray(plain.reward))
    np.testing.assert_array_equal(np.asarray(first_step.info["final_obs"]), np.asarray(plain.obs))
    starts, noise_keys, executed = [first], [keys0], []
    for episode in range(2):
        for t in range(3):
            v_before = np.asarray(s.pipeline_state.velocity)
            s = step(s, action)
            if t == 0:
                executed.append((np.asarray(s.pipeline_state.velocity) - v_before) / 0.1)
            if t < 2:
                assert np.all(np.asarray(s.done) == 0.0)
        # The step that ends the episode: done and truncation 1, the new episode's first obs.
        assert np.all(np.asarray(s.done) == 1.0) and np.all(np.asarray(s.info["truncation"]) == 1.0)
        np.testing.assert_array_equal(np.asarray(s.info["step"]), 0)
        np.testing.assert_allclose(np.asarray(s.obs)[:, 12:15], np.tile([3.0, 0, 0], (n, 1)),
                                   atol=1e-6)
        np.testing.assert_array_equal(np.asarray(s.obs)[:, 0:3], np.asarray(s.pipeline_state.position))
        # The old episode's last observation is kept for bootstrapping: target p_ref(3 dt).
        final = np.asarray(s.info["final_obs"])
        np.testing.assert_allclose(final[:, 12:15], np.tile(spiral_np(0.3)[0], (n, 1)), atol=1e-6)
        assert not np.allclose(final[:, 0:3], np.asarray(s.obs)[:, 0:3])
        starts.append(np.asarray(s.pipeline_state.position))
        noise_keys.append(np.asarray(jax.random.key_data(s.info["rng"])))
    for a, b in [(0, 1), (1, 2), (0, 2)]:
        assert np.all(np.any(starts[a] != starts[b], axis=1)), "a restart repeated an earlier start"
        assert np.all(np.any(noise_keys[a] != noise_keys[b], axis=1)), "a noise key was reused"
    assert len({tuple(row) for row in starts[1]}) == n
    # Fresh noise: the same commanded action executes differently in episode 1 and episode 2.
    assert np.all(np.any(np.abs(executed[0] - executed[1]) > 1e-4, axis=1))


# -- transformations ---------------------------------------------------------------------------------

def batch_of_states(env, n, seed=0):
    s = jax.vmap(env.reset)(jax.random.split(jax.random.key(seed), n))
    rng = np.random.default_rng(seed)
    ps = s.pipeline_state.replace(
        attitude=jnp.asarray(rng.uniform(-1.5, 1.5, (n, 3)) * [1, 1, 2], jnp.float32),
        angular_velocity=jnp.asarray(rng.normal(0, 3, (n, 3)), jnp.float32))
    return s.replace(pipeline_state=ps), jnp.asarray(rng.uniform(-7, 7, (n, 6)), jnp.float32)


def assert_states_close(a, b, rtol=1e-6, atol=1e-6):
    la, ta = jax.tree.flatten(a)
    lb, tb = jax.tree.flatten(b)
    assert ta == tb
    for x, y in zip(la, lb):
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


def test_vmapped_equals_unbatched():
    env = make_env("paper", initial_state="random_offset", action_noise_std=0.5)
    states, actions = batch_of_states(env, 6)
    batched = jax.jit(jax.vmap(env.step))(states, actions)
    single = jax.jit(env.step)
    for i in range(6):
        pick = lambda x: x[i]
        assert_states_close(jax.tree.map(pick, batched),
                            single(jax.tree.map(pick, states), actions[i]))


def test_jitted_equals_eager():
    env = make_env("paper", initial_state="random_offset", action_noise_std=0.5)
    s_jit = s_eager = env.reset(jax.random.key(5))
    step = jax.jit(env.step)
    rng = np.random.default_rng(5)
    for _ in range(5):
        a = jnp.asarray(rng.uniform(-7, 7, 6), jnp.float32)
        s_jit, s_eager = step(s_jit, a), env.step(s_eager, a)
        assert_states_close(s_jit, s_eager, rtol=1e-5, atol=1e-6)


def test_spiral_reference_and_sincos_against_numpy():
    t = np.linspace(0, 400, 4001, dtype=np.float32)
    ref = jax.jit(lambda t: get_reference("spiral")(t))(t)
    p, v = spiral_np(t)
    np.testing.assert_allclose(np.asarray(ref.position), p, atol=2e-5 * 3)
    np.testing.assert_allclose(np.asarray(ref.velocity), v, atol=2e-5)
    np.testing.assert_allclose(np.asarray(ref.acceleration[..., :2]),
                               -0.09 * p[..., :2], atol=1e-5)
    x = np.linspace(-1e3, 1e3, 40001, dtype=np.float32)
    s, c = jax.jit(sincos)(x)
    np.testing.assert_allclose(np.asarray(s), np.sin(x.astype(np.float64)), atol=2e-7)
    np.testing.assert_allclose(np.asarray(c), np.cos(x.astype(np.float64)), atol=2e-7)
    np.testing.assert_array_equal(np.asarray(compute_once(jnp.asarray(x))), x)
    assert float(jax.grad(lambda y: compute_once(y))(2.0)) == 1.0


# -- the independent NumPy implementation -------------------------------------------------------------

@pytest.mark.parametrize("dt, integrator", [(0.1, "explicit"), (0.05, "explicit"),
                                            (0.1, "semi_implicit")])
def test_agrees_with_independent_numpy_implementation(dt, integrator):
    n, steps = 8, 200
    env = make_env("paper", dt=dt, integrator=integrator, initial_state="random_offset",
                   episode_steps=steps, reward_scale=0.2)
    start = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(11), n))
    rng = np.random.default_rng(12)
    # Beyond ±5 on purpose (the clip); the angular actions drive roll/pitch into their clip and
    # wrap the yaw several times.
    actions = rng.uniform(-7, 7, (steps, n, 6)).astype(np.float32)
    batched = VmappedEnv(env)
    traj = run_steps(batched, start, actions)
    obs, reward = np.asarray(traj.obs), np.asarray(traj.reward)

    for dtype, tol in [(np.float32, 1e-5), (np.float64, 1e-4)]:
        ref = NumpyTrackingEnv(n, dt=dt, episode_steps=steps, reward_scale=0.2,
                               integrator=integrator, dtype=dtype)
        s, o = ref.reset(p0=np.asarray(start.pipeline_state.position),
                         v0=np.asarray(start.pipeline_state.velocity))
        np.testing.assert_allclose(np.asarray(start.obs), o, rtol=tol, atol=tol)
        ref_obs, ref_reward = [], []
        for a in actions:
            s, o, r, _ = ref.step(s, a.astype(dtype))
            ref_obs.append(o)
            ref_reward.append(r)
        ref_obs, ref_reward = np.array(ref_obs), np.array(ref_reward)
        np.testing.assert_allclose(obs, ref_obs, rtol=tol, atol=tol)
        np.testing.assert_allclose(reward, ref_reward, rtol=tol, atol=tol)
    assert np.abs(obs[..., 6:8]).max() == np.float32(math.pi / 2)      # the clips were exercised
    yaw = obs[..., 8]
    assert np.sum(np.abs(np.diff(yaw, axis=0)) > math.pi) > 10           # and the yaw wrapped
