"""The UAV model (docs/task.md §1) against closed forms: constant acceleration under both integrators, every
clip and wrap, the state vector layout, and the transformations (vmap, jit, grad)."""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uavjax.envs import dynamics
from uavjax.envs.dynamics import UAVState

A_LIN = np.array([1.5, -2.0, 0.5], np.float32)
A_ANG = np.array([0.1, -0.15, 0.2], np.float32)  # small: attitude stays inside the clip/wrap bounds
ACTION = np.concatenate([A_LIN, A_ANG])


def rollout(n: int, dt: float, integrator: str, action=ACTION, state=None):
    """States 0..n under a constant action (jitted scan)."""
    state = UAVState.at_rest() if state is None else state

    @jax.jit
    def run(s):
        def body(s, _):
            s = dynamics.step(s, jnp.asarray(action), dt, integrator)
            return s, s
        return jax.lax.scan(body, s, None, length=n)[1]

    traj = run(state)
    return jax.tree.map(lambda x0, xs: np.concatenate([np.asarray(x0)[None], np.asarray(xs)]),
                        state, traj)


@pytest.mark.parametrize("dt", [0.1, 0.05])
def test_explicit_euler_constant_acceleration_closed_form(dt):
    n = np.arange(31)[:, None]
    traj = rollout(30, dt, "explicit")
    # p_n = a dt² n(n-1)/2 and v_n = a dt n: the velocity lags the position by one step.
    np.testing.assert_allclose(traj.position, A_LIN * dt**2 * n * (n - 1) / 2, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(traj.velocity, A_LIN * dt * n, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(traj.attitude, A_ANG * dt**2 * n * (n - 1) / 2, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(traj.angular_velocity, A_ANG * dt * n, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("dt", [0.1, 0.05])
def test_semi_implicit_euler_constant_acceleration_closed_form(dt):
    n = np.arange(31)[:, None]
    traj = rollout(30, dt, "semi_implicit")
    np.testing.assert_allclose(traj.position, A_LIN * dt**2 * n * (n + 1) / 2, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(traj.velocity, A_LIN * dt * n, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(traj.attitude, A_ANG * dt**2 * n * (n + 1) / 2, rtol=1e-5, atol=1e-6)


def test_action_reaches_position_two_steps_later_under_explicit_euler():
    traj = rollout(2, 0.1, "explicit")
    assert np.all(traj.position[1] == 0.0)          # step 0 -> 1 moves with the old (zero) velocity
    assert np.all(traj.position[2] != 0.0)


@pytest.mark.parametrize("value, executed", [(7.0, 5.0), (-9.0, -5.0), (5.0, 5.0), (-5.0, -5.0),
                                             (4.99, 4.99), (1e30, 5.0)])
def test_every_action_element_is_clipped_to_five(value, executed):
    for i in range(6):
        action = np.zeros(6, np.float32)
        action[i] = value
        s = dynamics.step(UAVState.at_rest(), jnp.asarray(action), 0.1)
        rates = np.concatenate([np.asarray(s.velocity), np.asarray(s.angular_velocity)])
        expected = np.zeros(6, np.float32)
        expected[i] = np.float32(executed) * np.float32(0.1)
        np.testing.assert_allclose(rates, expected, rtol=1e-6)


@pytest.mark.parametrize("axis", [0, 1])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_roll_and_pitch_are_clipped_to_half_pi(axis, sign):
    att = np.zeros(3, np.float32)
    att[axis] = sign * 1.5
    rate = np.zeros(3, np.float32)
    rate[axis] = sign * 1.0                          # 1.5 + 0.1 > π/2
    s = UAVState(jnp.zeros(3), jnp.zeros(3), jnp.asarray(att), jnp.asarray(rate))
    out = np.asarray(dynamics.step(s, jnp.zeros(6), 0.1).attitude)
    assert out[axis] == np.float32(sign * math.pi / 2)
    assert out[1 - axis] == 0.0 and out[2] == 0.0
    # Inside the bounds nothing is touched.
    s = UAVState(jnp.zeros(3), jnp.zeros(3), jnp.asarray(att * 0.5), jnp.asarray(rate))
    out = np.asarray(dynamics.step(s, jnp.zeros(6), 0.1).attitude)
    np.testing.assert_allclose(out[axis], sign * (0.75 + 0.1), rtol=1e-6)


@pytest.mark.parametrize("yaw, rate, expected", [
    (math.pi - 0.05, 1.0, -math.pi + 0.05),    # crosses +π -> comes back near -π
    (-math.pi + 0.05, -1.0, math.pi - 0.05),   # crosses -π -> near +π
    (0.3, 2.0, 0.5),                           # no wrap
    (3.0, 40.0, 7.0 - 2 * math.pi),            # one full turn in one step
])
def test_yaw_is_wrapped_into_minus_pi_pi(yaw, rate, expected):
    s = UAVState(jnp.zeros(3), jnp.zeros(3), jnp.array([0.0, 0.0, yaw]), jnp.array([0.0, 0.0, rate]))
    out = np.asarray(dynamics.step(s, jnp.zeros(6), 0.1).attitude)
    np.testing.assert_allclose(out[2], expected, atol=2e-6)
    assert -math.pi <= out[2] < math.pi


def test_wrap_angle_matches_numpy_and_stays_in_half_open_interval():
    pi32 = np.float32(np.pi)
    edges = np.array([pi32, -pi32, np.nextafter(pi32, 0), np.nextafter(-pi32, 0), 3 * pi32,
                      -3 * pi32, 2 * pi32, 0.0, -0.0, 1e4, -1e4], np.float32)
    grid = np.linspace(-50, 50, 20001, dtype=np.float32)
    x = np.concatenate([edges, grid])
    got = np.asarray(jax.jit(dynamics.wrap_angle)(x))
    assert np.all(got >= -pi32) and np.all(got < pi32)
    want = np.mod(x.astype(np.float64) + np.pi, 2 * np.pi) - np.pi   # float64 reference
    diff = np.abs(got - want)
    diff = np.minimum(diff, np.abs(diff - 2 * np.pi))                # -π and π are the same angle
    assert diff.max() < 2e-5 * max(1.0, np.abs(x).max() / 50)
    assert got[0] == -pi32 and got[1] == -pi32                       # +π wraps to -π, -π stays


def test_state_vector_layout_round_trip():
    x = jnp.arange(12.0)
    s = UAVState.from_vector(x)
    np.testing.assert_array_equal(s.position, [0, 1, 2])
    np.testing.assert_array_equal(s.velocity, [3, 4, 5])
    np.testing.assert_array_equal(s.attitude, [6, 7, 8])
    np.testing.assert_array_equal(s.angular_velocity, [9, 10, 11])
    np.testing.assert_array_equal(s.as_vector(), x)
    assert dynamics.STATE_SIZE == 12 and dynamics.ACTION_SIZE == 6


def test_unknown_integrator_is_an_error_listing_the_known_ones():
    with pytest.raises(ValueError, match="explicit.*semi_implicit"):
        dynamics.step(UAVState.at_rest(), jnp.zeros(6), 0.1, "rk4")


def random_states(key, n):
    k = jax.random.split(key, 5)
    return UAVState(jax.random.normal(k[0], (n, 3)), jax.random.normal(k[1], (n, 3)),
                    jax.random.uniform(k[2], (n, 3), minval=-1.5, maxval=1.5) * jnp.array([1, 1, 2]),
                    3 * jax.random.normal(k[3], (n, 3))), 4 * jax.random.normal(k[4], (n, 6))


@pytest.mark.parametrize("integrator", ["explicit", "semi_implicit"])
def test_vmapped_equals_unbatched_and_jitted_equals_eager(integrator):
    states, actions = random_states(jax.random.key(1), 16)
    batched = jax.vmap(lambda s, a: dynamics.step(s, a, 0.1, integrator))(states, actions)
    jitted = jax.jit(lambda s, a: dynamics.step(s, a, 0.1, integrator))
    for i in range(16):
        s_i = jax.tree.map(lambda x: x[i], states)
        eager = dynamics.step(s_i, actions[i], 0.1, integrator)
        for got in (jax.tree.map(lambda x: x[i], batched), jitted(s_i, actions[i])):
            for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(eager)):
                np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)


def test_step_differentiates():
    def p1(v0):
        s = UAVState(jnp.zeros(3), v0, jnp.zeros(3), jnp.zeros(3))
        return dynamics.step(s, jnp.zeros(6), 0.1).position.sum()
    np.testing.assert_allclose(jax.grad(p1)(jnp.ones(3)), 0.1, rtol=1e-6)
