"""Lee's geometric controller for the quadrotor: the law against an independent NumPy
computation in matrix form, hover, the preview fit against a polynomial, closed-loop tracking and
the score helpers, bad input."""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uavjax import quadrotor_evaluation as qe
from uavjax.envs import make_env
from uavjax.envs import quadrotor_dynamics as qd
from uavjax.envs import quadrotor_references as qref
from uavjax.envs.quadrotor import hover_command, observation_layout
from uavjax.quadrotor_control import (FIRMWARE_GAINS, TUNED_GAINS, LeeGains, lee_controller, lee_law,
                                      preview_fit)

G = qd.GRAVITY


def lee_numpy(e_p, e_v, rot, omega, acc, jerk, g, m=qd.MASS, inertia=qd.INERTIA, int_p=np.zeros(3),
              int_r=np.zeros(3)):
    """Lee's law in matrix form (T. Lee et al. 2010; the Crazyflie firmware's controller_lee)."""
    kp, kv, kr, kw, kip, kir = (np.asarray(getattr(g, k), np.float64) for k in
                                ("kp", "kv", "kr", "kw", "kip", "kir"))
    e3 = np.array([0.0, 0.0, 1.0])
    force = m * (acc + G * e3 - kp * e_p - kv * e_v - kip * int_p)
    thrust = force @ rot @ e3
    z = force / np.linalg.norm(force)
    y = np.cross(z, [1.0, 0.0, 0.0])
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    rd = np.stack([x, y, z], axis=1)
    err = rd.T @ rot - rot.T @ rd
    e_r = 0.5 * np.array([err[2, 1], err[0, 2], err[1, 0]])
    h = m / thrust * (jerk - (z @ jerk) * z)
    omega_r = rot.T @ rd @ np.array([-h @ y, h @ x, 0.0])
    jmat = np.diag(inertia)
    moment = -kr * e_r - kw * (omega - omega_r) - kir * int_r + np.cross(omega, jmat @ omega)
    f = np.linalg.solve(qd.allocation_matrix(), np.concatenate([[thrust], moment]))
    return 2 * np.clip(f, 0, qd.MAX_THRUST) / qd.MAX_THRUST - 1, e_r


@pytest.mark.parametrize("gains", [FIRMWARE_GAINS, TUNED_GAINS], ids=["firmware", "tuned"])
def test_law_against_numpy_matrix_form(gains):
    rng = np.random.default_rng(0)
    cfg = make_env("quadrotor").config
    law = jax.jit(lambda e_p, e_v, rot, omega, acc, jerk, int_p, int_r: lee_law(
        e_p, e_v, rot, omega, acc, jerk, gains, cfg, int_p, int_r))
    for _ in range(5):
        q = rng.normal(size=4) * [3, 0.3, 0.3, 0.3]
        q /= np.linalg.norm(q)
        rot = np.asarray(qd.rotation_matrix(jnp.asarray(q, jnp.float32)), np.float64)
        e_p, e_v = rng.normal(0, 0.05, 3), rng.normal(0, 0.2, 3)
        omega, acc, jerk = rng.normal(0, 1.0, 3), rng.normal(0, 3.0, 3), rng.normal(0, 10.0, 3)
        int_p, int_r = rng.normal(0, 0.01, 3), rng.normal(0, 0.01, 3)
        u, e_r = law(*(jnp.asarray(a, jnp.float32) for a in (e_p, e_v, rot.ravel(), omega, acc, jerk,
                                                              int_p, int_r)))
        u_np, e_r_np = lee_numpy(e_p, e_v, rot, omega, acc, jerk, gains, int_p=int_p, int_r=int_r)
        np.testing.assert_allclose(np.asarray(e_r), e_r_np, atol=1e-6)
        np.testing.assert_allclose(np.asarray(u), u_np, atol=2e-4)


def test_hover_command_at_the_hover_state():
    env = make_env("quadrotor", trajectory="hover")
    init, apply = lee_controller(env)
    s = env.reset(jax.random.key(0))
    u, carry = apply(init(s.obs), s.obs)
    np.testing.assert_allclose(np.asarray(u), hover_command(env.config), atol=1e-6)
    assert int(carry.step) == 1


def test_preview_fit_recovers_a_polynomial():
    """Offsets of Δ(τ) = vτ + aτ²/2 + jτ³/6 + sτ⁴/24 are fitted exactly by the four-term map."""
    times = (0.05, 0.1, 0.2, 0.3)
    v, a, j, snap = 1.3, -4.0, 25.0, -80.0
    tau = np.asarray(times)
    offsets = v * tau + a * tau**2 / 2 + j * tau**3 / 6 + snap * tau**4 / 24
    np.testing.assert_allclose(preview_fit(times) @ offsets, [a, j], rtol=1e-9)
    with pytest.raises(ValueError, match="at least 3 preview times"):
        preview_fit((0.1, 0.2))


@pytest.fixture(scope="module")
def agile_env():
    # The agile figure-8 (period 3 s, ramped in from rest over 3 s), 4 s.
    family, params = qref.EVALUATION_REFERENCES["figure8_agile"]
    return make_env("quadrotor", trajectory=family, trajectory_params=params, episode_steps=400)


@pytest.mark.parametrize("mode", ["oracle", "observation"])
def test_closed_loop_tracks_the_agile_figure8(agile_env, mode):
    init, apply = lee_controller(agile_env, mode, TUNED_GAINS)
    s = qe.evaluate(agile_env, init, apply)
    assert s["crashes"] == 0
    # Measured over these 4 s: RMSE overall 3.2 mm (oracle), 4.8 mm (observation); a broken sign,
    # mixer or frame makes it crash or drift by decimetres.
    assert s["position"]["rmse"]["overall"] < 0.02, s["position"]["rmse"]
    # Without feedforward of the reference's motion the error is an order of magnitude larger (65 mm):
    # the score tells tracking from merely staying aloft.
    assert s["position"]["rmse"]["overall"] < 0.5 * _no_feedforward_rmse(agile_env)


def _no_feedforward_rmse(env):
    layout = observation_layout(env.config)
    cfg = env.config

    def apply(carry, obs):
        zero = jnp.zeros(3, jnp.float32)
        u, _ = lee_law(obs[layout["position_error"]], obs[layout["velocity_error"]],
                       obs[layout["rotation"]], obs[layout["body_rate"]], zero, zero, TUNED_GAINS, cfg)
        return u, carry

    return qe.evaluate(env, lambda o: (), apply)["position"]["rmse"]["overall"]


def test_evaluate_references_matches_per_reference_evaluation():
    env = make_env("quadrotor", reference_distribution="train", episode_steps=100)
    refs = {name: h for name, h in qref.evaluation_references().items()
            if name in ("hover", "figure8_slow")}
    together = qe.evaluate_references(env, lambda r: lee_controller(env, "oracle", reference=r), refs)
    family, params = qref.EVALUATION_REFERENCES["figure8_slow"]
    single_env = make_env("quadrotor", trajectory=family, trajectory_params=params, episode_steps=100)
    single = qe.evaluate(single_env, *lee_controller(single_env, "oracle"))
    np.testing.assert_allclose(together["figure8_slow"]["position"]["rmse"]["overall"],
                               single["position"]["rmse"]["overall"], rtol=1e-3, atol=1e-7)
    assert together["hover"]["position"]["rmse"]["overall"] < 1e-6
    assert together["hover"]["crashes"] == 0 and together["hover"]["episodes"] == 1


def test_crashed_episodes_are_counted_and_left_out_of_the_errors():
    env = make_env("quadrotor", trajectory="hover", episode_steps=60, max_position_error=0.05)
    drop = lambda carry, obs: (-jnp.ones(4), carry)  # noqa: E731  motors off: falls 5 cm in 0.1 s
    s = qe.evaluate(env, lambda o: (), drop, num_episodes=2)
    assert s["crashes"] == 2 and math.isnan(s["position"]["rmse"]["x"])
    # z(t) = z0 - g t²/2 after the spool-down; the bound 5 cm passes between 0.1 and 0.2 s.
    assert all(10 <= k <= 20 for k in s["crash_steps"]), s["crash_steps"]


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match=r"LeeGains.kp .* > 0"):
        LeeGains.create(kp=0.0, kv=1.0, kr=1.0, kw=1.0)
    with pytest.raises(ValueError, match=r"LeeGains.kir .* >= 0"):
        LeeGains.create(kp=1.0, kv=1.0, kr=1.0, kw=1.0, kir=-1.0)
    drawn = make_env("quadrotor", reference_distribution="train")
    with pytest.raises(ValueError, match="needs the episode's reference"):
        lee_controller(drawn, "oracle")
    with pytest.raises(ValueError, match="mode must be one of"):
        lee_controller(drawn, "psychic")
    with pytest.raises(TypeError, match="QuadrotorConfig"):
        lee_controller(make_env("paper"))
