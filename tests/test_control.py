"""The classical controllers of uavjax.control: hand-computed actions, closed-loop properties, and
the measured tracking figures on the spiral (docs/task.md §6)."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uavjax.control import (LINEAR_POLE_RATE, PDGains, evaluate_policy, linear_pd_gains, pd_controller,
                            pd_gains)
from uavjax.envs import EnvConfig, UAVState, UAVTrackingEnv
from uavjax.envs import dynamics
from uavjax.limit import optimal_control_limit

L1_LIMIT_SPIRAL = 0.0387   # docs/task.md §6 (tests/test_limit.py reproduces it)


def _mae(metrics, axis="overall"):
    return metrics["position"]["mae"][axis]


def _np_pd_mae(dt=0.1, episode_steps=200, integrator="explicit", mode="observation", pole=0.0,
               brake=5.0, order=2):
    """Position MAE of the PD of uavjax.control's docstring, written out in float64 numpy and flown in
    the numpy twin of docs/task.md §1 on the spiral from rest (gains of the double pole ``pole``, λ = ½)."""
    from experiments.numpy_env import NumpyTrackingEnv

    kd, kp = (1 - pole**2) / dt, (1 - pole) ** 2 / dt**2
    sigma = 1.0 if integrator == "explicit" else 0.0

    def shaped(x, velocity_error, feedforward):
        closing = kp / kd * x
        if brake is not None:
            b = 0.5 * brake * dt
            limit = -b + np.sqrt(b * b + 2 * brake * np.abs(x))
            closing = np.where(np.abs(closing) <= limit, closing, np.sign(x) * limit)
        return feedforward + kd * (closing - velocity_error)

    env = NumpyTrackingEnv(1, dt=dt, episode_steps=episode_steps, integrator=integrator)
    s, obs = env.reset()
    seen, errors = [], []
    for t in range(episode_steps):
        p, v, att, omega, r = obs[0, 0:3], obs[0, 3:6], obs[0, 6:9], obs[0, 9:12], obs[0, 12:15]
        if mode == "oracle":  # the spiral (3 cos 0.3t, 3 sin 0.3t, 0.3t) and its derivatives
            ta, tm = (t + sigma) * dt, (t + sigma - 0.5) * dt
            ahead = np.array([3 * np.cos(0.3 * ta), 3 * np.sin(0.3 * ta), 0.3 * ta])
            w = np.array([-0.9 * np.sin(0.3 * tm), 0.9 * np.cos(0.3 * tm), 0.3])
            f = np.array([-0.27 * np.cos(0.3 * ta), -0.27 * np.sin(0.3 * ta), 0.0])
        else:  # r̂_{t+k} = r_t + k∇ + k(k+1)/2 ∇², backward differences, 0 until seen
            d1 = r - seen[-1] if seen and order >= 1 else 0 * r
            d2 = r - 2 * seen[-1] + seen[-2] if len(seen) >= 2 and order >= 2 else 0 * r
            def extrapolate(k):
                return r + k * d1 + 0.5 * k * (k + 1) * d2

            ahead = extrapolate(sigma)
            w, f = (ahead - extrapolate(sigma - 1)) / dt, d2 / dt**2
        seen.append(r)
        a_lin = shaped(ahead - (p + sigma * dt * v), v - w, f)
        a_ang = shaped(-((att + sigma * dt * omega + np.pi) % (2 * np.pi) - np.pi), omega, 0.0)
        s, obs = env.step(s, np.clip(np.concatenate([a_lin, a_ang]), -5, 5)[None])[:2]
        errors.append(np.abs(s.p[0] - env.target(s.t)[0][0]))
    return float(np.mean(errors))


def test_first_action_by_hand():
    """Observation form, first step (no target velocity yet: w = f = 0), dt = 0.1, deadbeat gains
    kp = 100/s², kd = 10/s, braking limiter A = 5, λ = ½ (linear for |x| ≤ 2·A·dt²·(1-λ) = 5 cm).
    x: x = 0.68 - (0 + 0.1·1.8) = 0.5, G(0.5) = -0.25 + sqrt(0.0625 + 5) = 2 < 10·0.5,
       a = 10·(2 - 1.8) = 2.
    y: x = 0.01 (linear): a = 100·0.01 = 1.
    z: x = 0 - 0.1·0.1 = -0.01 (linear): a = 100·(-0.01) + 10·(0 - 0.1) = -2.
    roll 0.01 at rest: a = -1; pitch: at rest on 0: 0; yaw 3.1 turning at 0.5 rad/s: predicted 3.15 is
    -3.133 after wrapping, the shortest way to 0 is on through π: braking-limited, +5 after the clip."""
    init, apply = pd_controller(EnvConfig(), "observation")
    obs = jnp.array([0, 0, 0, 1.8, 0, 0.1, 0.01, 0, 3.1, 0, 0, 0.5, 0.68, 0.01, 0], jnp.float32)
    action, carry = jax.jit(apply)(init(obs), obs)
    np.testing.assert_allclose(np.asarray(action), [2.0, 1.0, -2.0, -1.0, 0.0, 5.0], atol=2e-5)
    assert action.dtype == jnp.float32 and action.shape == (6,)
    assert int(carry.step) == 1
    np.testing.assert_array_equal(np.asarray(carry.prev_target), np.asarray(obs[12:15]))


def test_linear_closed_loop_has_the_placed_double_pole():
    """Autodiff of (controller ∘ dynamics) around a still target: per axis the 2×2 closed-loop map of
    (p, v) has trace 2ρ and determinant ρ² (double pole ρ), for both integrators."""
    for integrator in ("explicit", "semi_implicit"):
        for rho in (0.0, 0.6):
            cfg = EnvConfig(integrator=integrator)
            init, apply = pd_controller(cfg, "observation", pd_gains(cfg.dt, rho, brake=None))
            target = jnp.array([1.0, 2.0, 3.0])
            carry = init(jnp.concatenate([jnp.zeros(12), target]))
            carry = carry._replace(step=jnp.int32(5))       # memory full; the target is still

            def closed_loop(pv):
                obs = jnp.concatenate([pv[:3], pv[3:], jnp.zeros(6), target])
                action, _ = apply(carry, obs)
                state = dynamics.step(UAVState(pv[:3], pv[3:], jnp.zeros(3), jnp.zeros(3)),
                                      action, cfg.dt, integrator)
                return jnp.concatenate([state.position, state.velocity])

            jac = np.asarray(jax.jacobian(closed_loop)(jnp.concatenate([target, jnp.zeros(3)])),
                             np.float64)
            for i in range(3):
                block = jac[np.ix_([i, i + 3], [i, i + 3])]
                assert np.trace(block) == pytest.approx(2 * rho, abs=1e-5)
                assert np.linalg.det(block) == pytest.approx(rho**2, abs=1e-5)


def test_deadbeat_tracks_a_quadratic_target_exactly():
    """Numpy simulation (float64 explicit Euler) of the observation form on r(t) = c0 + c1 t + c2 t²:
    the quadratic extrapolation is exact once two differences are in (step 2), and deadbeat gains
    remove the rest in two more steps; the errors stay inside the limiter's linear zone."""
    dt = 0.1
    init, apply = pd_controller(EnvConfig(dt=dt), "observation")
    apply = jax.jit(apply)
    c0, c1, c2 = np.array([0.5, -0.2, 1.0]), np.array([0.1, 0.05, -0.1]), np.array([0.2, -0.1, 0.05])
    ref = lambda t: c0 + c1 * t + c2 * t * t  # noqa: E731
    p, v = ref(0.0) + np.array([0.01, -0.01, 0.005]), np.zeros(3)
    carry, errors = None, []
    for t in range(12):
        obs = np.concatenate([p, v, np.zeros(6), ref(t * dt)]).astype(np.float32)
        carry = init(obs) if carry is None else carry
        action, carry = apply(carry, obs)
        a = np.asarray(action, np.float64)[:3]
        assert np.all(np.abs(a) < 5.0)
        p, v = p + dt * v, v + dt * a
        errors.append(np.abs(p - ref((t + 1) * dt)).max())
    assert errors[0] > 1e-3
    assert max(errors[5:]) < 2e-6


def test_spiral_figures():
    """docs/task.md §6: oracle ≈ 0.043 and observation-only ≈ 0.047 (acceptance ≤ 0.048). Each figure equals
    the numpy twin's (:func:`_np_pd_mae`); no controller beats the limit."""
    cfg = EnvConfig()
    oracle = evaluate_policy(cfg, *pd_controller(cfg, "oracle"))
    observation = evaluate_policy(cfg, *pd_controller(cfg, "observation"))
    assert _mae(oracle) == pytest.approx(_np_pd_mae(mode="oracle"), abs=2e-6)
    assert _mae(observation) == pytest.approx(_np_pd_mae(), abs=2e-6)
    assert L1_LIMIT_SPIRAL - 1e-4 <= _mae(oracle) < _mae(observation) <= 0.048
    assert _mae(oracle, "x") >= 0.1138 - 1e-4          # the x start-up from rest is unavoidable
    # the plain linear PD (no limiter) is worse but still within the acceptance
    linear = evaluate_policy(cfg, *pd_controller(cfg, "observation", linear_pd_gains(cfg.dt)))
    assert _mae(linear) == pytest.approx(_np_pd_mae(pole=math.exp(-LINEAR_POLE_RATE * cfg.dt),
                                                    brake=None), abs=2e-6)
    assert _mae(observation) < _mae(linear) <= 0.048
    # without the lag compensation (first differences only) it is worse again
    first_order = evaluate_policy(cfg, *pd_controller(cfg, "observation", order=1))
    assert _mae(first_order) == pytest.approx(_np_pd_mae(order=1), abs=2e-6)
    assert _mae(first_order) > _mae(observation)


def test_dt_005_and_disturbance():
    cfg = EnvConfig(dt=0.05, episode_steps=400)
    assert _mae(evaluate_policy(cfg, *pd_controller(cfg, "observation"))) == pytest.approx(
        _np_pd_mae(dt=0.05, episode_steps=400), abs=2e-6)
    cfg = EnvConfig(action_noise_std=0.5)
    noisy = evaluate_policy(cfg, *pd_controller(cfg, "observation"), num_episodes=4)
    assert 0.040 < _mae(noisy) < 0.047


def test_followable_reference_is_followed():
    """Waypoints starting at the origin can be followed exactly (limit 0, tests/test_limit.py):
    the oracle stays within 0.1 mm on average, the observer within 3 mm."""
    cfg = EnvConfig(trajectory="waypoints", trajectory_params=dict(z0=0.0))
    assert _mae(evaluate_policy(cfg, *pd_controller(cfg, "oracle"))) < 1e-4
    assert _mae(evaluate_policy(cfg, *pd_controller(cfg, "observation"))) < 3e-3


def test_attitude_and_start_offsets_are_driven_to_zero():
    """From a tilted, spinning, displaced and moving start (yaw near π), Θ, ω and the position
    error are ~0 after 3 s (semi-implicit integrator, oracle)."""
    cfg = EnvConfig(integrator="semi_implicit", trajectory="circle")
    env = UAVTrackingEnv(cfg)
    init, apply = pd_controller(cfg, "oracle")
    start = UAVState(position=jnp.array([-1.0, 2.0, 0.5]), velocity=jnp.array([1.0, -0.5, 0.2]),
                     attitude=jnp.array([0.4, -0.3, 3.0]),
                     angular_velocity=jnp.array([0.5, 0.2, 1.0]))
    params = {k: jnp.float32(v) for k, v in env.reference.params().items()}

    @jax.jit
    def run():
        state = env.reset_to(start, params, jax.random.PRNGKey(0))

        def body(c, _):
            state, carry = c
            action, carry = apply(carry, state.obs)
            state = env.step(state, action)
            return (state, carry), None

        (state, _), _ = jax.lax.scan(body, (state, init(state.obs)), None, length=30)
        return state

    state = run()
    np.testing.assert_allclose(np.asarray(state.pipeline_state.attitude), 0.0, atol=1e-4)
    np.testing.assert_allclose(np.asarray(state.pipeline_state.angular_velocity), 0.0, atol=1e-3)
    np.testing.assert_allclose(np.asarray(state.pipeline_state.position),
                               np.asarray(state.info["target_position"]), atol=1e-3)


def test_semi_implicit_spiral_near_its_limit():
    cfg = EnvConfig(integrator="semi_implicit")
    mae = _mae(evaluate_policy(cfg, *pd_controller(cfg, "oracle")))
    assert mae == pytest.approx(_np_pd_mae(integrator="semi_implicit", mode="oracle"), abs=2e-6)
    assert mae >= optimal_control_limit(cfg, "l1").metrics["position"]["mae"]["overall"] - 1e-6


def test_arguments_are_validated():
    with pytest.raises(ValueError, match="mode"):
        pd_controller(EnvConfig(), "clairvoyant")
    with pytest.raises(ValueError, match="order"):
        pd_controller(EnvConfig(), order=3)
    with pytest.raises(ValueError, match="reference_params"):
        pd_controller(EnvConfig(), "observation", reference_params={"radius": 2.0})
    with pytest.raises(ValueError, match="kd"):
        PDGains(kp=1.0, kd=0.0)
    with pytest.raises(ValueError, match="pole"):
        pd_gains(0.1, pole=1.0)
    with pytest.raises(TypeError):
        pd_controller(object())


def test_weak_pd_in_numpy_scores_the_issue_figure():
    """The weak PD written out in plain numpy (a_lin = 6 (r - p) + 4 ((r - r_prev)/dt - v), ŵ = 0 at
    the first step; a_ang = -4 Θ - 4 ω; clipped to ±5), flown in the numpy twin of docs/task.md on the spiral
    from rest: the library's controller gives the same action at every step, the library's evaluation
    scores the numpy episode's MAE, and that is the 0.0699 an independent implementation measured
    (docs/task.md §6)."""
    from experiments.numpy_env import NumpyTrackingEnv
    from uavjax.control import weak_pd_controller

    init, apply = weak_pd_controller(EnvConfig())
    apply = jax.jit(apply)
    env = NumpyTrackingEnv(1)
    s, obs = env.reset()
    carry = init(jnp.asarray(obs[0], jnp.float32))
    prev, errors = obs[0, 12:15].copy(), []
    for _ in range(200):
        o = obs[0]
        w = (o[12:15] - prev) / 0.1
        expected = np.clip(np.concatenate([6 * (o[12:15] - o[0:3]) + 4 * (w - o[3:6]),
                                           -4 * o[6:9] - 4 * o[9:12]]), -5, 5)
        action, carry = apply(carry, jnp.asarray(o, jnp.float32))
        np.testing.assert_allclose(np.asarray(action), expected, rtol=1e-4, atol=1e-4)
        prev = o[12:15].copy()
        s, obs = env.step(s, expected[None])[:2]
        errors.append(np.abs(s.p - env.target(s.t)[0]))
    assert _mae(evaluate_policy(EnvConfig(), init, apply)) == pytest.approx(np.mean(errors), abs=2e-6)
    assert np.mean(errors) == pytest.approx(0.0699, abs=1e-4)
