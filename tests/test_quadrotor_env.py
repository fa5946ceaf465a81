"""The quadrotor brax environment: agreement with the independent NumPy implementation over
200 random-action steps, the observation layout, the reward and the ends computed by hand, the start
on the reference, randomisation and the noise force, the batched auto-reset, config errors, the brax
registry and ``uavjax.evaluation.rollout``; the references against finite differences."""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import numpy_quadrotor as npq
from uavjax import evaluation
from uavjax.envs import VectorEnv, make_env
from uavjax.envs import quadrotor_dynamics as qd
from uavjax.envs import quadrotor_references as qref
from uavjax.envs.quadrotor import PRIVILEGED_SIZE, QuadrotorEnv, hover_command, observation_layout
from uavjax.envs.quadrotor_config import QuadrotorConfig
from uavjax.errors import ConfigError

G, M = qd.GRAVITY, qd.MASS


def run(env, state, actions):
    """Jitted scan of ``env.step`` over ``actions`` (T, 4); the stacked states."""
    @jax.jit
    def go(s, acts):
        def body(s, a):
            s = env.step(s, a)
            return s, s
        return jax.lax.scan(body, s, acts)[1]
    return go(state, jnp.asarray(actions, jnp.float32))


def numpy_state(physical) -> np.ndarray:
    return np.concatenate([np.asarray(x, np.float64) for x in (
        physical.position, physical.velocity, physical.quaternion, physical.body_rate,
        physical.thrust)], -1)


# -- the independent implementation ----------------------------------------------------------------------

@pytest.mark.parametrize("substeps, ramp", [(1, 1.0), (2, 0.0)])
def test_agrees_with_numpy_implementation_over_200_random_action_steps(substeps, ramp):
    env = make_env("quadrotor", trajectory="figure8", trajectory_params={"period": 3.0, "ramp": ramp},
                   episode_steps=400, substeps=substeps, max_position_error=100.0)
    s0 = env.reset(jax.random.key(0))
    rng = np.random.default_rng(substeps)
    # Random commands around hover (±0.3 of the range): the vehicle tumbles gently but stays in the
    # regime where float32 and float64 agree closely over 2 s.
    actions = hover_command(env.config) + rng.uniform(-0.3, 0.3, (200, 4))
    traj = run(env, s0, actions)
    twin = npq.NumpyQuadrotor(1, npq.figure8(period=3.0, ramp_time=ramp), dt=0.01, substeps=substeps,
                              max_position_error=100.0, episode_steps=400)
    x, t, last_u, obs = twin.start(numpy_state(s0.pipeline_state)[None])
    np.testing.assert_allclose(np.asarray(s0.obs), obs[0], atol=1e-6)
    states, observations, rewards = [], [], []
    for a in actions:
        x, t, last_u, obs, reward, done, crashed = twin.step(x, t, last_u, a[None])
        states.append(x[0]), observations.append(obs[0]), rewards.append(reward[0])
    states, observations, rewards = map(np.asarray, (states, observations, rewards))
    jax_states = numpy_state(traj.pipeline_state)
    assert np.max(np.abs(states[:, 10:13])) > 1.0   # it did rotate
    # float32 against float64 over 200 steps: position within 1e-4 m, rates within 1e-3 rad/s.
    np.testing.assert_allclose(jax_states[:, 0:3], states[:, 0:3], atol=1e-4)
    np.testing.assert_allclose(jax_states[:, 3:6], states[:, 3:6], atol=2e-4)
    np.testing.assert_allclose(jax_states[:, 6:10], states[:, 6:10], atol=1e-4)
    np.testing.assert_allclose(jax_states[:, 10:13], states[:, 10:13], atol=2e-3)
    np.testing.assert_allclose(jax_states[:, 13:17], states[:, 13:17], atol=1e-6)
    np.testing.assert_allclose(np.asarray(traj.obs), observations, atol=3e-4)
    np.testing.assert_allclose(np.asarray(traj.reward), rewards, rtol=1e-3, atol=1e-6)


# -- observation, reward, ends -----------------------------------------------------------------------------

def test_observation_layout_and_start_on_the_reference():
    env = make_env("quadrotor", trajectory="figure8", trajectory_params={"period": 3.0})
    s = env.reset(jax.random.key(0))
    layout = observation_layout(env.config)
    assert env.observation_size == env.actor_observation_size == 34 == layout["preview"].stop
    assert env.action_size == 4
    obs = np.asarray(s.obs)
    # On the reference at t = 0: zero position and velocity error.
    np.testing.assert_array_equal(obs[layout["position_error"]], 0.0)
    np.testing.assert_array_equal(obs[layout["velocity_error"]], 0.0)
    # The figure-8 crossing: a(0) = 0, jerk (-a w³, -4 a w³, 0): level, body rates (-h·b₂, h·b₁)
    # with h = j/g, i.e. (4 a w³/g, -a w³/g, 0).
    w = 2 * math.pi / 3.0
    np.testing.assert_allclose(obs[layout["rotation"]], np.eye(3).ravel(), atol=1e-6)
    np.testing.assert_allclose(obs[layout["body_rate"]], [4 * w**3 / G, -(w**3) / G, 0.0], rtol=1e-5)
    np.testing.assert_allclose(obs[layout["last_action"]], 2 * (M * G / 4) / qd.MAX_THRUST - 1)
    np.testing.assert_allclose(np.asarray(s.pipeline_state.thrust), M * G / 4, rtol=1e-6)
    # Preview offsets p(τ) - p(0) for τ = 0.05, 0.1, 0.2, 0.3 s, from the closed form.
    tau = np.array([0.05, 0.1, 0.2, 0.3])
    expected = np.stack([np.sin(w * tau), 0.5 * np.sin(2 * w * tau), 0 * tau], -1)
    np.testing.assert_allclose(obs[layout["preview"]].reshape(4, 3), expected, atol=1e-6)


def test_observation_after_steps_matches_state_and_reference():
    env = make_env("quadrotor", trajectory="helix")
    s0 = env.reset(jax.random.key(1))
    actions = hover_command(env.config) + np.random.default_rng(0).uniform(-0.1, 0.1, (30, 4))
    traj = run(env, s0, actions)
    layout = observation_layout(env.config)
    obs, ps = np.asarray(traj.obs), traj.pipeline_state
    t = 0.01 * np.arange(1, 31)
    w = 2 * math.pi / 5.0
    p_ref = np.stack([np.cos(w * t), np.sin(w * t), 1.0 + 0.2 * t], -1)
    v_ref = np.stack([-w * np.sin(w * t), w * np.cos(w * t), 0.2 + 0 * t], -1)
    np.testing.assert_allclose(obs[:, layout["position_error"]], np.asarray(ps.position) - p_ref, atol=2e-6)
    np.testing.assert_allclose(obs[:, layout["velocity_error"]], np.asarray(ps.velocity) - v_ref, atol=2e-6)
    np.testing.assert_allclose(np.asarray(traj.info["target_position"]), p_ref, atol=2e-6)
    np.testing.assert_allclose(obs[:, layout["rotation"]].reshape(-1, 3, 3),
                               np.asarray(qd.rotation_matrix(ps.quaternion)), atol=1e-6)
    np.testing.assert_array_equal(obs[:, layout["body_rate"]], np.asarray(ps.body_rate))
    np.testing.assert_allclose(obs[:, layout["last_action"]], np.clip(actions, -1, 1), atol=1e-7)
    np.testing.assert_array_equal(np.asarray(traj.info["step"]), np.arange(1, 31))


def test_reward_of_one_step_by_hand():
    cfg = QuadrotorConfig(trajectory="circle", velocity_weight=0.1, attitude_weight=0.3,
                          yaw_weight=0.2, action_rate_weight=0.05)
    env = QuadrotorEnv(cfg)
    s0 = env.reset(jax.random.key(0))
    # Tilt and yaw the start so that every term is non-zero.
    q = np.array([math.cos(0.2), 0.1, -0.05, math.sin(0.2)])
    q /= np.linalg.norm(q)
    s0 = s0.replace(pipeline_state=s0.pipeline_state.replace(quaternion=jnp.asarray(q, jnp.float32)))
    action = np.array([0.2, -0.5, 0.1, 0.9])
    s1 = env.step(s0, jnp.asarray(action, jnp.float32))
    ps = s1.pipeline_state
    w, t = 2 * math.pi / 4.0, 0.01
    p_ref = np.array([math.cos(w * t), math.sin(w * t), 1.0])
    v_ref = np.array([-w * math.sin(w * t), w * math.cos(w * t), 0.0])
    a_ref = np.array([-w**2 * math.cos(w * t), -w**2 * math.sin(w * t), 0.0])
    r = np.asarray(qd.rotation_matrix(ps.quaternion), np.float64)
    need = a_ref + [0, 0, G]
    tilt = 1 - r[:, 2] @ need / np.linalg.norm(need)
    yaw = math.atan2(r[1, 0], r[0, 0])
    du = action - (2 * (M * G / 4) / qd.MAX_THRUST - 1)
    cost = (np.sum((np.asarray(ps.position) - p_ref) ** 2) + 0.1 * np.sum((np.asarray(ps.velocity) - v_ref) ** 2)
            + 0.3 * tilt + 0.2 * (1 - math.cos(yaw)) + 0.05 * np.sum(du**2))
    assert tilt > 1e-3 and abs(yaw) > 0.1
    # float32: p ≈ 1 m carries 6e-8 m rounding, e_p ≈ 1e-3 m, so e_p² is good to ~1e-4 relative.
    np.testing.assert_allclose(float(s1.reward), -cost, rtol=3e-4)
    assert float(s1.done) == 0.0 and float(s1.metrics["crashed"]) == 0.0
    np.testing.assert_allclose(float(s1.metrics["position_error"]),
                               np.linalg.norm(np.asarray(ps.position) - p_ref), rtol=3e-4)


def test_time_limit_is_a_truncation():
    env = make_env("quadrotor", trajectory="hover", episode_steps=3)
    traj = run(env, env.reset(jax.random.key(0)), np.full((3, 4), hover_command(env.config)))
    np.testing.assert_array_equal(np.asarray(traj.done), [0, 0, 1])
    np.testing.assert_array_equal(np.asarray(traj.info["truncation"]), [0, 0, 1])
    np.testing.assert_array_equal(np.asarray(traj.metrics["crashed"]), 0)
    # Hover command on the nominal vehicle: it holds still, the cost is zero.
    np.testing.assert_allclose(np.asarray(traj.reward), 0.0, atol=1e-10)


def test_position_error_bound_terminates_with_penalty():
    env = make_env("quadrotor", trajectory="hover", max_position_error=0.05, termination_penalty=7.0)
    s0 = env.reset(jax.random.key(0))
    # Full thrust: z(t) ≈ z0 + ½ (4 f(t)/m - g) t², the error passes 5 cm after a few tenths of a second.
    traj = run(env, s0, np.ones((40, 4)))
    err = np.asarray(traj.metrics["position_error"])
    first = int(np.argmax(err > 0.05))
    assert first > 0 and np.all(err[:first] <= 0.05)
    crashed = np.asarray(traj.metrics["crashed"])
    np.testing.assert_array_equal(crashed[:first], 0)
    assert crashed[first] == 1 and float(traj.done[first]) == 1 and float(traj.info["truncation"][first]) == 0
    assert float(traj.reward[first]) < -7.0 < float(traj.reward[first - 1])


def test_ground_terminates():
    env = make_env("quadrotor", trajectory="hover", trajectory_params={"z": 0.05},
                   max_position_error=10.0)
    traj = run(env, env.reset(jax.random.key(0)), -np.ones((20, 4)))   # motors off: it falls
    z = np.asarray(traj.pipeline_state.position[:, 2])
    crashed = np.asarray(traj.metrics["crashed"])
    np.testing.assert_array_equal(crashed, (z < 0.0).astype(np.float32))
    assert crashed.any()


def test_nonfinite_action_is_zeroed_and_flagged():
    env = make_env("quadrotor")
    s0 = env.reset(jax.random.key(0))
    bad = env.step(s0, jnp.asarray([np.nan, 0.0, np.inf, -np.inf], jnp.float32))
    good = env.step(s0, jnp.zeros(4, jnp.float32))
    assert float(bad.info["nonfinite_action"]) == 1.0 and float(good.info["nonfinite_action"]) == 0.0
    np.testing.assert_array_equal(np.asarray(bad.obs), np.asarray(good.obs))
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        env.step(s0, jnp.zeros(6))
    with pytest.raises(TypeError, match="floating-point"):
        env.step(s0, jnp.zeros(4, jnp.int32))


# -- randomisation, disturbances, batching -------------------------------------------------------------------

def test_randomised_parameters_per_episode_within_spreads():
    env = make_env("quadrotor_randomized")
    cfg = env.config
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), 512))
    p = states.info["params"]
    for name, nominal, spread in [("mass", M, cfg.mass_spread),
                                  ("motor_time_constant", qd.MOTOR_TIME_CONSTANT,
                                   cfg.motor_time_constant_spread)]:
        ratio = np.asarray(getattr(p, name)) / nominal - 1
        assert np.all(np.abs(ratio) <= spread * (1 + 1e-6))
        assert np.abs(ratio).max() > 0.9 * spread and np.std(ratio) > 0.5 * spread / math.sqrt(3)
    inertia = np.asarray(p.inertia) / np.asarray(qd.INERTIA) - 1
    thrust = np.asarray(p.max_thrust) / qd.MAX_THRUST - 1
    assert np.all(np.abs(inertia) <= cfg.inertia_spread * (1 + 1e-6))
    assert np.all(np.abs(thrust) <= cfg.max_thrust_spread * (1 + 1e-6))
    # Each axis and each motor drawn apart.
    assert abs(np.corrcoef(inertia[:, 0], inertia[:, 1])[0, 1]) < 0.2
    assert abs(np.corrcoef(thrust[:, 0], thrust[:, 3])[0, 1]) < 0.2
    # The start hovers on the vehicle's own mass.
    np.testing.assert_allclose(np.sum(np.asarray(states.pipeline_state.thrust), -1)[:8],
                               np.asarray(p.mass)[:8] * G, rtol=1e-5)


def test_weaker_motor_gives_less_thrust_for_the_same_command():
    env = make_env("quadrotor", trajectory="hover")
    s0 = env.reset(jax.random.key(0))
    params = s0.info["params"].replace(max_thrust=jnp.asarray([0.15, 0.12, 0.15, 0.15], jnp.float32))
    env_r = make_env("quadrotor", trajectory="hover", max_thrust_spread=0.2)
    s0 = env_r.reset_to(s0.pipeline_state, s0.info["reference"], params, jax.random.key(1))
    traj = run(env_r, s0, np.full((200, 4), 0.5))   # 75 % of each motor's own f_max
    np.testing.assert_allclose(np.asarray(traj.pipeline_state.thrust[-1]),
                               0.75 * np.array([0.15, 0.12, 0.15, 0.15]), rtol=1e-5)


def test_noise_force_is_ornstein_uhlenbeck_with_the_stated_std_and_correlation():
    std, tc, n = 0.01, 0.05, 8000
    env = make_env("quadrotor", trajectory="hover", force_noise_std=std,
                   force_noise_correlation_time=tc, max_position_error=1e3, episode_steps=10**6)
    # One vehicle over 80 s: 1600 correlation times, so the sample std is within about 3 %.
    traj = run(env, env.reset(jax.random.key(3)), np.full((n, 4), hover_command(env.config)))
    f = np.asarray(traj.info["force"], np.float64)                 # (n, 3)
    np.testing.assert_allclose(np.std(f, axis=0), std, rtol=0.12)
    lag = 5
    rho = np.mean(f[lag:] * f[:-lag]) / np.mean(f * f)
    np.testing.assert_allclose(rho, math.exp(-lag * 0.01 / tc), atol=0.05)
    # The force acts on the vehicle: a constant force d moves it by d t² / (2 m) (no noise).
    env_c = make_env("quadrotor", trajectory="hover", external_force=(0.003, 0.0, 0.0))
    traj = run(env_c, env_c.reset(jax.random.key(0)), np.full((10, 4), hover_command(env_c.config)))
    np.testing.assert_allclose(float(traj.pipeline_state.position[-1, 0]), 0.5 * 0.003 / M * 0.1**2,
                               rtol=1e-4)


def test_vector_env_restarts_with_fresh_references_and_vehicles():
    env = make_env("quadrotor_randomized", reference_distribution="train", initial_state="random",
                   episode_steps=2)
    batch = VectorEnv(env, 64)
    s = jax.jit(batch.reset)(jax.random.key(0))
    step = jax.jit(batch.step)
    hover = jnp.full((64, 4), hover_command(env.config))
    first_mass = np.asarray(s.info["params"].mass)
    first_center = np.asarray(s.info["reference"].center)
    s = step(step(s, hover), hover)              # both steps of the episode: every env restarts
    assert np.all(np.asarray(s.done) == 1.0)
    assert np.all(np.asarray(s.info["step"]) == 0)
    assert np.all(np.asarray(s.info["params"].mass) != first_mass)
    assert np.all(np.any(np.asarray(s.info["reference"].center) != first_center, axis=-1))
    assert len(np.unique(np.asarray(s.info["params"].mass))) == 64
    np.testing.assert_array_equal(np.asarray(s.metrics["crashed"]) + np.asarray(s.info["truncation"]),
                                  np.asarray(s.done))
    # The training distribution uses all four families.
    amp = np.asarray(s.info["reference"].amplitude)
    drift = np.asarray(s.info["reference"].drift)
    hover_like = np.all(amp == 0, -1)
    helix_like = drift[:, 2] > 0
    figure8_like = np.isclose(amp[:, 1], amp[:, 0] / 2)
    assert hover_like.any() and helix_like.any() and figure8_like.any()


def test_privileged_observation_appends_the_critic_extras():
    env = make_env("quadrotor_randomized", privileged_observation=True)
    s = env.reset(jax.random.key(5))
    layout = observation_layout(env.config)
    assert env.observation_size == env.actor_observation_size + PRIVILEGED_SIZE == 50
    obs, p = np.asarray(s.obs), s.info["params"]
    np.testing.assert_allclose(obs[layout["privileged_mass"]], float(p.mass) / M - 1, atol=1e-6)
    np.testing.assert_allclose(obs[layout["privileged_max_thrust"]],
                               np.asarray(p.max_thrust) / qd.MAX_THRUST - 1, atol=1e-6)
    np.testing.assert_allclose(obs[layout["privileged_thrust"]],
                               2 * np.asarray(s.pipeline_state.thrust) / qd.MAX_THRUST - 1, rtol=1e-5)
    np.testing.assert_allclose(obs[layout["privileged_force"]], np.asarray(s.info["force"]) / (M * G),
                               rtol=1e-5)
    # The actor's part is the plain observation (to float32 rounding: another compiled program).
    np.testing.assert_allclose(obs[:env.actor_observation_size],
                               np.asarray(make_env("quadrotor_randomized").reset(jax.random.key(5)).obs),
                               atol=1e-6)


# -- API -----------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("field, value", [("dt", 0.0), ("substeps", 0), ("episode_steps", 1.5),
                                          ("mass", -1.0), ("inertia", (1e-5, 0.0, 1e-5)),
                                          ("mass_spread", 1.0), ("max_thrust", 0.05),
                                          ("preview_steps", (0,)), ("trajectory", "spiral"),
                                          ("initial_state", "hover"), ("external_force", (1.0, 2.0)),
                                          ("force_noise_std", -0.1), ("max_position_error", 0.0),
                                          ("reference_distribution", "mixture"),
                                          ("privileged_observation", 1)])
def test_invalid_config_field_is_an_error_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=rf"QuadrotorConfig\.{field} = .* is invalid: allowed"):
        QuadrotorConfig(**{field: value})


def test_unknown_names_list_the_known_ones():
    with pytest.raises(ConfigError, match="unknown QuadrotorConfig field"):
        make_env("quadrotor", radius=1.0)
    with pytest.raises(ConfigError, match="trajectory_params"):
        make_env("quadrotor", trajectory="circle", trajectory_params={"scale": 1.0})
    with pytest.raises(ConfigError, match="period"):
        make_env("quadrotor", trajectory="figure8", trajectory_params={"period": -1.0})
    with pytest.raises(ValueError, match="known environments: .*quadrotor"):
        make_env("quadcopter")


def test_registered_with_brax_and_evaluation_rollout_runs():
    from brax.envs import get_environment
    env = get_environment("quadrotor", trajectory="circle", episode_steps=20)
    assert isinstance(env, QuadrotorEnv) and env.config.episode_steps == 20
    hover = jnp.full(4, hover_command(env.config), jnp.float32)
    episode = jax.jit(lambda k: evaluation.rollout(env, lambda o: (), lambda c, o: (hover, c), k))(
        jax.random.key(0))
    assert episode.position.shape == (20, 3) and episode.action.shape == (20, 4)
    m = evaluation.episode_metrics(episode)
    assert float(m["position"]["rmse"]["overall"]) > 0


# -- references -----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(qref.EVALUATION_REFERENCES))
def test_reference_derivatives_against_numpy_and_finite_differences(name):
    family, params = qref.EVALUATION_REFERENCES[name]
    h = qref.get_family(family)(**params)
    # The NumPy twin's float64 form (ramp from NumPy's polynomial algebra), independent of jnp.
    c, a, w, phi, d = (np.asarray(x, np.float64) for x in h[:5])
    twin = npq.Harmonic(c, a, w, phi, d, float(h.ramp))
    t = np.concatenate([np.linspace(0.0, 1.2, 25), np.linspace(1.3, 7.9, 25)])   # in and after the ramp
    ref = qref.evaluate(h, jnp.asarray(t, jnp.float32))
    pos, vel, acc = twin.at(t)
    np.testing.assert_allclose(np.asarray(ref.position), pos, atol=3e-6)
    np.testing.assert_allclose(np.asarray(ref.velocity), vel, atol=2e-5)
    np.testing.assert_allclose(np.asarray(ref.acceleration), acc, atol=1e-4)
    # Derivatives by central differences of the twin (step 1e-4 s; away from t = 0 and the ramp's
    # end, where the blend's fourth derivative jumps).
    eps = 1e-4
    tt = t[(np.abs(t - float(h.ramp)) > 0.01) & (t > 0.01)]
    fd = lambda f: (f(tt + eps) - f(tt - eps)) / (2 * eps)  # noqa: E731
    ref = qref.evaluate(h, jnp.asarray(tt, jnp.float32))
    np.testing.assert_allclose(np.asarray(ref.velocity), fd(lambda x: twin.at(x)[0]), atol=1e-5)
    np.testing.assert_allclose(np.asarray(ref.acceleration), fd(lambda x: twin.at(x)[1]), atol=1e-4)
    np.testing.assert_allclose(np.asarray(ref.jerk), fd(lambda x: twin.at(x)[2]), atol=2e-3)
    offsets = qref.preview_offsets(h, jnp.float32(0.7), (0.05, 0.3, 0.6))
    np.testing.assert_allclose(np.asarray(offsets),
                               twin.at(np.array([0.75, 1.0, 1.3]))[0] - twin.at(np.array([0.7]))[0],
                               atol=3e-6)


def test_ramped_references_start_at_rest():
    for name in ("figure8", "figure8_agile", "figure8_slow"):
        family, params = qref.EVALUATION_REFERENCES[name]
        ref = qref.evaluate(qref.get_family(family)(**params), jnp.float32(0.0))
        np.testing.assert_allclose(np.asarray(ref.position), [0.0, 0.0, 1.0], atol=1e-7)
        for x in (ref.velocity, ref.acceleration, ref.jerk):
            np.testing.assert_allclose(np.asarray(x), 0.0, atol=1e-7)
    steady = qref.evaluation_references(steady=True)["figure8"]
    np.testing.assert_allclose(np.asarray(qref.evaluate(steady, 0.0).velocity),
                               [2 * math.pi / 4, 2 * math.pi / 4, 0.0], rtol=1e-6)


def test_figure8_speed_and_acceleration_match_the_stated_bounds():
    for period, speed, accel in [(3.0, 2.96, 8.77), (4.0, 2.22, 4.93), (8.0, 1.11, 1.23)]:
        h = qref.figure8(scale=1.0, period=period, height=1.0, phase=0.0, center_x=0.0, center_y=0.0,
                         ramp=0.0)
        ref = qref.evaluate(h, jnp.linspace(0.0, period, 2001))
        np.testing.assert_allclose(np.max(np.linalg.norm(np.asarray(ref.velocity), axis=-1)), speed,
                                   atol=0.01)
        np.testing.assert_allclose(np.max(np.abs(np.asarray(ref.acceleration[:, 1]))), accel, atol=0.01)


def test_training_distribution_stays_in_its_ranges():
    keys = jax.random.split(jax.random.key(0), 2000)
    h = jax.vmap(qref.sample_training)(keys)
    amp, rate = np.asarray(h.amplitude), np.asarray(h.rate)
    moving = amp[:, 0] > 0
    periods = 2 * np.pi / rate[moving, 0]
    assert periods.min() >= 3.0 - 1e-4 and periods.max() <= 8.0 + 1e-4
    assert 0.2 < moving.mean() < 0.3 * 4   # hover is one family in four
    assert np.all(np.asarray(h.center)[:, 2] >= 0.5 - 1e-6)
