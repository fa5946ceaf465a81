"""Recovery to hover: the preset's starts and the success score, against independent calculations."""
import math

import jax
import numpy as np
import pytest

from uavjax.envs import make_env
from uavjax.quadrotor_control import FIRMWARE_GAINS, lee_controller
from uavjax.quadrotor_recovery import recovery_score, success_times, summary

DT = 0.01
T = 500


def numpy_success(distance, speed, height, terminated, dt=DT):
    """The success definition read literally, one episode at a time with Python loops."""
    out = []
    for d, s, h, term in zip(distance, speed, height, terminated):
        crashed = bool(term) or bool(np.any(h < 0.0))
        time = math.inf
        for k in range(len(d)):
            if k * dt > 3.0 + 1e-9:
                break
            if d[k] < 0.05 and s[k] < 0.1 and all(d[j] < 0.10 for j in range(k, len(d))):
                time = k * dt
                break
        out.append((not crashed and time < math.inf, crashed, time if not crashed else math.inf))
    return out


def synthetic():
    """Closed-form trajectories: exponential approaches ``d0 e^{-t/τ}`` and variations of them."""
    t = np.arange(T + 1) * DT
    rows = []
    for d0, tau in ((0.5, 0.3), (0.8, 0.6), (0.5, 1.5), (0.6, 0.9)):
        rows.append((d0 * np.exp(-t / tau), d0 / tau * np.exp(-t / tau), 1.0 + 0 * t, 0))
    d, s = 0.5 * np.exp(-t / 0.3), 0.5 / 0.3 * np.exp(-t / 0.3)
    rows.append((d + 0.2 * (np.abs(t - 4.0) < 0.05), s, 1.0 + 0 * t, 0))   # leaves 10 cm at 4 s
    rows.append((d, s, 1.0 - 1.2 * (t > 0.5), 0))                          # below the ground
    rows.append((d, s, 1.0 + 0 * t, 1))                                    # terminated by the env
    rows.append((d + 0.07 * (t < 1.0), s, 1.0 + 0 * t, 0))                 # 5-10 cm before 1 s
    return [np.stack([r[i] for r in rows]) for i in range(3)] + [np.asarray([r[3] for r in rows])]


def test_success_times_match_a_literal_numpy_reading_and_closed_forms():
    distance, speed, height, terminated = synthetic()
    got = jax.device_get(jax.jit(lambda *a: success_times(*a, DT))(distance, speed, height, terminated))
    want = numpy_success(distance, speed, height, terminated)
    np.testing.assert_array_equal(got["success"], [w[0] for w in want])
    np.testing.assert_array_equal(got["crashed"], [w[1] for w in want])
    np.testing.assert_allclose(got["time"], [w[2] for w in want], atol=1e-6)
    # d0 e^{-t/τ} < 5 cm and d0/τ e^{-t/τ} < 0.1 m/s first at the next sample after τ ln(max(...))
    for i, (d0, tau) in enumerate(((0.5, 0.3), (0.8, 0.6), (0.5, 1.5), (0.6, 0.9))):
        t_star = tau * math.log(max(d0 / 0.05, d0 / tau / 0.1))
        expected = math.floor(t_star / DT + 1e-9) * DT + DT if t_star <= 3.0 else math.inf
        assert got["time"][i] == pytest.approx(expected, abs=1e-5)
    assert list(got["success"]) == [True, True, False, True, False, False, False, True]
    assert got["time"][7] == pytest.approx(1.0, abs=1e-6)
    s = summary(got)
    assert (s["successes"], s["crashes"], s["episodes"]) == (4, 2, 8)
    assert s["time_to_success"]["max"] == pytest.approx(np.max(got["time"][got["success"]]))
    flown = [d[-1] for d, w in zip(distance, want) if not w[1]]
    assert s["final_distance_median"] == pytest.approx(float(np.median(flown)), rel=1e-6)


def test_recovery_starts_cover_the_stated_ranges():
    env = make_env("quadrotor_recovery")
    assert env.config.episode_steps == 500 and env.config.trajectory == "hover"
    ps = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 4000)).pipeline_state
    offset, v, w = (np.asarray(x) for x in (ps.position - np.array([0.0, 0.0, 1.0]), ps.velocity,
                                            ps.body_rate))
    for x, bound in ((offset, 0.5), (v, 1.0), (w, 2.0)):
        assert np.abs(x).max() <= bound and np.abs(x).max() > 0.99 * bound
        assert np.mean(np.abs(x)) == pytest.approx(bound / 2, rel=0.05)   # uniform per axis
    angle = 2.0 * np.degrees(np.arccos(np.clip(np.abs(np.asarray(ps.quaternion)[:, 0]), 0, 1)))
    assert angle.max() <= 60.0 + 1e-3
    # uniform in the ball: P(angle < θ) = (θ / 60°)³
    for theta in (30.0, 45.0):
        assert np.mean(angle < theta) == pytest.approx((theta / 60.0) ** 3, abs=0.025)


def test_lee_firmware_gains_recover_on_most_starts():
    env = make_env("quadrotor_recovery")
    score = recovery_score(env, *lee_controller(env, "observation", FIRMWARE_GAINS), num_starts=200)
    assert score["success_rate"] >= 0.95 and score["episodes"] == 200
    assert 1.0 < score["time_to_success"]["median"] < 3.0


def test_train_task_recovery_selects_its_env_and_overlay():
    import tyro

    from experiments.train import Options, build_config
    from uavjax import presets
    from uavjax.envs.quadrotor import QUADROTOR_PRESETS

    config = build_config(tyro.cli(Options, args=["--out", "x", "--algorithm", "td3", "--task",
                                                  "quadrotor_recovery"]))
    assert config.env == QUADROTOR_PRESETS["quadrotor_recovery"]
    want = {**presets.preset_fields("td3", "quadrotor"),
            **presets.overlay_fields("recovery", "td3", "quadrotor")}
    assert {k: getattr(config, k) for k in want} == want
    tracking = build_config(tyro.cli(Options, args=["--out", "x", "--algorithm", "td3", "--task",
                                                    "quadrotor"]))
    assert tracking == presets.load("td3", "quadrotor")


def test_distance_position_cost_is_the_norm_of_the_error():
    squared = make_env("quadrotor_recovery", position_weight=1.0)
    distance = make_env("quadrotor_recovery", position_cost="distance", position_weight=3.0)
    key = jax.random.PRNGKey(3)
    action = np.full(4, 0.1, np.float32)
    a, b = (env.step(env.reset(key), action) for env in (squared, distance))
    e = np.asarray(a.pipeline_state.position, np.float64) - np.array([0.0, 0.0, 1.0])
    d = np.linalg.norm(e)
    assert 0.1 < d < 1.0 and float(a.done) == 0.0
    # the same step; only the position term differs: -|e|² (weight 1) against -3 |e|
    assert float(b.reward) - float(a.reward) == pytest.approx(d * d - 3.0 * d, abs=1e-5)
