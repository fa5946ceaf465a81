"""Physics of the rigid-body quadrotor, each against an independent calculation:
hover, free fall (with and without motor spool-down), a pure yaw command against κ and J, torque-free
tumbling against angular-momentum conservation with a stated RK4 bound (and the h⁴ order in float64),
the unit quaternion, the motor lag's 63 % at τ_m, the allocation against the rotor geometry."""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uavjax.envs import quadrotor_dynamics as qd

DT = 0.01
P = qd.QuadParams.create()
M, G, TAU, KAPPA = qd.MASS, qd.GRAVITY, qd.MOTOR_TIME_CONSTANT, qd.TORQUE_RATIO


def rollout(state, commands, params=P, dt=DT, substeps=1):
    """Jitted scan of ``qd.step`` over ``commands`` (T, 4) N; returns the stacked states."""
    @jax.jit
    def run(s, cmds):
        def body(s, c):
            s = qd.step(s, c, params, dt, substeps)
            return s, s
        return jax.lax.scan(body, s, cmds)[1]
    return run(state, jnp.asarray(commands, jnp.float32))


def test_hover_thrust_holds_still():
    f0 = M * G / 4
    s = qd.QuadState.hover((0.3, -0.2, 1.0), f0)
    traj = rollout(s, np.full((100, 4), f0))
    # Thrust m g exactly balances gravity: in float32 only rounding moves it (|4 f0/m - g| ~ 1e-6).
    np.testing.assert_allclose(np.asarray(traj.position), np.tile([0.3, -0.2, 1.0], (100, 1)), atol=1e-6)
    np.testing.assert_allclose(np.asarray(traj.velocity), 0.0, atol=2e-6)
    np.testing.assert_allclose(np.asarray(traj.quaternion), np.tile([1, 0, 0, 0], (100, 1)), atol=1e-7)
    np.testing.assert_array_equal(np.asarray(traj.body_rate), 0.0)
    np.testing.assert_allclose(np.asarray(traj.thrust), f0, rtol=1e-6)


def test_free_fall_with_motors_off_is_exact():
    s = qd.QuadState.hover((0.0, 0.0, 1.0), 0.0)
    n = 100
    traj = rollout(s, np.zeros((n, 4)))
    t = DT * np.arange(1, n + 1)
    # RK4 integrates a constant acceleration exactly: only float32 rounding remains.
    np.testing.assert_allclose(np.asarray(traj.position[:, 2]), 1.0 - 0.5 * G * t**2, atol=2e-5)
    np.testing.assert_allclose(np.asarray(traj.velocity[:, 2]), -G * t, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(traj.position[:, :2]), 0.0)


def test_spool_down_free_fall_against_closed_form():
    """Motors at hover thrust commanded to 0: f(t) = f0 e^{-t/τ}, so
    v_z(t) = (4 f0/m) τ (1 - e^{-t/τ}) - g t and z(t) = z0 + (4 f0/m) τ (t - τ(1 - e^{-t/τ})) - g t²/2.
    RK4 multiplies f by 1 - x + x²/2 - x³/6 + x⁴/24 per step (x = h/τ = 1/7), x⁵/120 = 4.9e-7 away
    from e^{-x}: after n steps f is within n·x⁵/120·e^x (5.6e-5 at n = 100) of the closed form, and
    equals the discrete product to float32 rounding."""
    f0 = M * G / 4
    n = 100
    traj = rollout(qd.QuadState.hover((0.0, 0.0, 2.0), f0), np.zeros((n, 4)))
    t = DT * np.arange(1, n + 1)
    decay = 1 - np.exp(-t / TAU)
    a0 = 4 * f0 / M
    x = DT / TAU
    n_steps = np.arange(1, n + 1)
    rk4_factor = 1 - x + x**2 / 2 - x**3 / 6 + x**4 / 24
    np.testing.assert_allclose(np.asarray(traj.thrust[:, 0]), f0 * rk4_factor**n_steps, rtol=3e-6)
    np.testing.assert_allclose(np.asarray(traj.thrust[:, 0]), f0 * np.exp(-t / TAU),
                               rtol=1.1 * n * x**5 / 120 * np.exp(x))
    np.testing.assert_allclose(np.asarray(traj.velocity[:, 2]), a0 * TAU * decay - G * t, atol=1e-5)
    np.testing.assert_allclose(np.asarray(traj.position[:, 2]),
                               2.0 + a0 * TAU * (t - TAU * decay) - 0.5 * G * t**2, atol=2e-5)


@pytest.mark.parametrize("delta", [0.002, -0.005])
def test_pure_yaw_command_against_kappa_and_inertia(delta):
    """Thrusts f0 + δ(-1, +1, -1, +1) (held: command = state): Mz = 4 κ δ, Mx = My = 0, total thrust
    m g. So ω̇z = 4κδ/Jz exactly (ω × Jω = 0 with ω along z) and the yaw ψ(t) = ½ ω̇z t²."""
    f = M * G / 4 + delta * np.array([-1.0, 1.0, -1.0, 1.0])
    s = qd.QuadState.hover((0.0, 0.0, 1.0), 0.0).replace(thrust=jnp.asarray(f, jnp.float32))
    n = 30
    traj = rollout(s, np.tile(f, (n, 1)))
    alpha = 4 * KAPPA * delta / qd.INERTIA[2]
    t = DT * np.arange(1, n + 1)
    np.testing.assert_allclose(np.asarray(traj.body_rate[:, 2]), alpha * t, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(traj.body_rate[:, :2]), 0.0, atol=1e-7)
    psi = 0.5 * alpha * t**2
    q = np.asarray(traj.quaternion)
    np.testing.assert_allclose(q[:, 0], np.cos(psi / 2), atol=1e-6)
    np.testing.assert_allclose(q[:, 3], np.sin(psi / 2), atol=1e-6)
    np.testing.assert_allclose(np.asarray(traj.position), np.tile([0, 0, 1.0], (n, 1)), atol=1e-6)


def _tumble(params, omega0, dt, n):
    s = qd.QuadState.hover((0.0, 0.0, 0.0), 0.0).replace(
        body_rate=jnp.asarray(omega0, params.inertia.dtype),
        position=jnp.zeros(3, params.inertia.dtype), velocity=jnp.zeros(3, params.inertia.dtype),
        quaternion=jnp.asarray([1.0, 0.0, 0.0, 0.0], params.inertia.dtype),
        thrust=jnp.zeros(4, params.inertia.dtype))
    traj = rollout(s, np.zeros((n, 4)), params=params, dt=dt)
    momentum = np.asarray(qd.angular_momentum(traj, params), np.float64)
    l0 = np.asarray(params.inertia, np.float64) * np.asarray(omega0)
    return np.max(np.linalg.norm(momentum - l0, axis=-1)) / np.linalg.norm(l0), traj


OMEGA0 = (4.0, -3.0, 6.0)   # |ω| = 7.8 rad/s, about all three axes
ASYMMETRIC = (1.0e-5, 2.0e-5, 3.0e-5)   # well-separated axes: the intermediate axis tumbles


def test_torque_free_tumbling_conserves_angular_momentum_float32():
    """The bound: RK4's global error for a rotation at rate |ω| over T is about T |ω|⁵ h⁴ / 120
    (the first neglected term of the exponential's Taylor series, per step, times T/h steps):
    2 s · 7.8⁵ · 0.01⁴ / 120 = 4.9e-6 relative; float32 rounding adds about 200 steps · 1e-7. We
    assert 2e-5 (measured: 5.7e-7; float64 at the same step: 4.7e-7)."""
    params = qd.QuadParams.create(inertia=ASYMMETRIC, gravity=0.0)
    drift, traj = _tumble(params, OMEGA0, DT, 200)
    assert drift < 2e-5, drift
    # Energy ½ ωᵀJω too (an independent invariant).
    w = np.asarray(traj.body_rate, np.float64)
    energy = 0.5 * np.sum(np.asarray(ASYMMETRIC) * w**2, axis=-1)
    e0 = 0.5 * np.sum(np.asarray(ASYMMETRIC) * np.square(OMEGA0))
    assert np.max(np.abs(energy / e0 - 1)) < 2e-5


def test_rk4_error_is_fourth_order_in_float64():
    """Without float32 rounding the drift is RK4's own: below the bound T|ω|⁵h⁴/120 and falling
    as h⁴ (halving h divides it by 2⁴ = 16, within 30 %)."""
    with jax.enable_x64(True):
        f64 = lambda x: jnp.asarray(x, jnp.float64)  # noqa: E731
        params = qd.QuadParams(mass=f64(M), inertia=f64(ASYMMETRIC), max_thrust=f64([0.15] * 4),
                               motor_time_constant=f64(TAU), arm=f64(qd.ARM),
                               torque_ratio=f64(KAPPA), gravity=f64(0.0))
        coarse, _ = _tumble(params, OMEGA0, 0.02, 100)
        fine, _ = _tumble(params, OMEGA0, 0.01, 200)
    w = np.linalg.norm(OMEGA0)
    assert fine < 2.0 * w**5 * 0.01**4 / 120, fine
    assert 16 / 1.3 < coarse / fine < 16 * 1.3, coarse / fine


def test_quaternion_stays_unit_under_random_commands():
    rng = np.random.default_rng(0)
    commands = rng.uniform(0.0, qd.MAX_THRUST, (200, 4))
    traj = rollout(qd.QuadState.hover((0, 0, 1), M * G / 4), commands)
    norms = np.linalg.norm(np.asarray(traj.quaternion, np.float64), axis=-1)
    np.testing.assert_allclose(norms, 1.0, atol=3e-7)
    assert np.max(np.abs(np.asarray(traj.body_rate))) > 10  # the commands did spin it


def test_motor_step_reaches_63_percent_at_tau():
    """From rest to a full command: f(t) = f_max (1 - e^{-t/τ}); at t = τ = 7 steps, 63.2 %.
    RK4's per-step factor 1 - x + x²/2 - x³/6 + x⁴/24 (x = h/τ = 1/7) differs from e^{-x} by
    x⁵/120 = 4.9e-7, so 7 steps are within 4e-6 of the closed form."""
    traj = rollout(qd.QuadState.hover((0, 0, 1), 0.0), np.full((7, 4), qd.MAX_THRUST))
    frac = np.asarray(traj.thrust[-1]) / qd.MAX_THRUST
    np.testing.assert_allclose(frac, 1 - math.exp(-1), atol=4e-6)
    assert abs(frac[0] - 0.632) < 1e-3


def test_commands_are_clipped_to_zero_and_f_max():
    traj = rollout(qd.QuadState.hover((0, 0, 1), 0.05),
                   np.tile([2 * qd.MAX_THRUST, -1.0, qd.MAX_THRUST, 0.0], (200, 1)))
    f = np.asarray(traj.thrust[-1])
    # After 2 s = 28 τ the lag has settled at the clipped commands.
    np.testing.assert_allclose(f, [qd.MAX_THRUST, 0.0, qd.MAX_THRUST, 0.0], atol=1e-7)


def test_allocation_against_rotor_geometry():
    """Rows T, Mx, My, Mz of the allocation from first principles: motor i at (xᵢ, yᵢ, 0) gives
    moment rᵢ × (0, 0, fᵢ) = (yᵢ fᵢ, -xᵢ fᵢ, 0), spin sᵢ adds sᵢ κ fᵢ about z; the mixer inverts it."""
    a, k = qd.ARM, KAPPA
    xy = np.array([[a, -a], [-a, -a], [-a, a], [a, a]])
    spin = np.array([-1, 1, -1, 1])
    expected = np.stack([np.ones(4), xy[:, 1], -xy[:, 0], spin * k])
    np.testing.assert_allclose(qd.allocation_matrix(), expected, atol=1e-15)
    np.testing.assert_allclose(qd.mixer_matrix() @ qd.allocation_matrix(), np.eye(4), atol=1e-12)
    # The JAX derivative uses the same moments: a roll-only thrust pattern spins about x only.
    f = M * G / 4 + 0.003 * np.array([-1.0, -1.0, 1.0, 1.0])
    s = qd.QuadState.hover((0, 0, 1), 0.0).replace(thrust=jnp.asarray(f, jnp.float32))
    w = np.asarray(qd.step(s, jnp.asarray(f, jnp.float32), P, DT).body_rate)
    np.testing.assert_allclose(w, [4 * a * 0.003 / qd.INERTIA[0] * DT, 0, 0], rtol=1e-5, atol=1e-8)


def test_rotation_and_quaternion_round_trip():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(64, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.sign(q[:, :1])
    r = np.asarray(qd.rotation_matrix(jnp.asarray(q, jnp.float32)))
    np.testing.assert_allclose(r @ r.transpose(0, 2, 1), np.broadcast_to(np.eye(3), r.shape), atol=1e-6)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-6)
    # Rodrigues' form R = (w² - |u|²) I + 2 u uᵀ + 2 w [u]× (independent of the component formula).
    w, u = q[:, 0], q[:, 1:]
    cross = np.zeros((64, 3, 3))
    cross[:, 0, 1], cross[:, 0, 2], cross[:, 1, 2] = -u[:, 2], u[:, 1], -u[:, 0]
    cross -= cross.transpose(0, 2, 1)
    rodrigues = ((w**2 - np.sum(u**2, 1))[:, None, None] * np.eye(3)
                 + 2 * u[:, :, None] * u[:, None, :] + 2 * w[:, None, None] * cross)
    np.testing.assert_allclose(r, rodrigues, atol=1e-6)
    np.testing.assert_allclose(np.asarray(qd.quaternion_from_rotation(jnp.asarray(r))), q, atol=2e-6)


def test_step_validates_substeps_and_vmaps():
    s = qd.QuadState.hover((0, 0, 1), M * G / 4)
    with pytest.raises(ValueError, match="substeps"):
        qd.step(s, jnp.zeros(4), P, DT, substeps=0)
    batch = jax.tree.map(lambda x: jnp.stack([x, x]), s)
    cmds = jnp.asarray([[0.05] * 4, [0.1] * 4], jnp.float32)
    out = jax.vmap(lambda s, c: qd.step(s, c, P, DT, 2))(batch, cmds)
    one = qd.step(s, cmds[1], P, DT, 2)
    np.testing.assert_allclose(np.asarray(out.position[1]), np.asarray(one.position), rtol=1e-6)
