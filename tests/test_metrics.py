"""docs/task.md §4 metrics against plain NumPy: per-axis and overall MAE/RMSE of position and velocity errors,
the "speed relative to a stationary target" figure, and a whole evaluated episode against the
independent NumPy implementation of the environment."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.numpy_env import NumpyTrackingEnv, spiral
from uavjax import evaluation, metrics
from uavjax.envs import make_env


def np_axis_errors(e):
    mae = np.mean(np.abs(e), axis=-2)
    rmse = np.sqrt(np.mean(e**2, axis=-2))
    return {"mae": mae, "rmse": rmse}


def check_figures(got, e, rtol=1e-5, atol=1e-7):
    want = np_axis_errors(np.asarray(e, np.float64))
    for kind in ("mae", "rmse"):
        for i, axis in enumerate(metrics.AXES):
            np.testing.assert_allclose(np.asarray(got[kind][axis]), want[kind][..., i],
                                       rtol=rtol, atol=atol)
        # "Overall" is the mean of the three per-axis figures (not the figure of the stacked error).
        np.testing.assert_allclose(np.asarray(got[kind]["overall"]), want[kind].mean(-1),
                                   rtol=rtol, atol=atol)


@pytest.mark.parametrize("shape", [(200, 3), (4, 50, 3), (2, 3, 17, 3)])
def test_axis_errors_against_numpy(shape):
    e = np.random.default_rng(0).normal(0, [0.5, 2.0, 0.1], shape).astype(np.float32)
    check_figures(metrics.axis_errors(e), e)


def test_overall_rmse_is_mean_of_axes_not_rmse_of_stack():
    e = np.zeros((4, 3), np.float32)
    e[:, 0] = 3.0                                             # only x is off
    got = metrics.axis_errors(e)
    assert float(got["rmse"]["overall"]) == pytest.approx(1.0)   # (3 + 0 + 0) / 3
    assert float(got["mae"]["x"]) == pytest.approx(3.0)


def test_tracking_metrics_against_numpy():
    rng = np.random.default_rng(1)
    p, v, pr, vr = (rng.normal(size=(3, 40, 3)).astype(np.float32) for _ in range(4))
    out = metrics.tracking_metrics(p, v, pr, vr)
    assert set(out) == {"position", "velocity", "speed_relative_to_stationary_target"}
    check_figures(out["position"], p - pr)
    check_figures(out["velocity"], v - vr)
    check_figures(out["speed_relative_to_stationary_target"], v)   # mean |v|: the paper's figure


def test_metric_shape_errors():
    with pytest.raises(ValueError, match=r"\(\.\.\., N, 3\)"):
        metrics.axis_errors(np.zeros((10, 2)))
    with pytest.raises(ValueError, match=r"\(\.\.\., N, 3\)"):
        metrics.axis_errors(np.zeros(3))
    with pytest.raises(ValueError, match="share one shape"):
        metrics.tracking_metrics(np.zeros((5, 3)), np.zeros((5, 3)), np.zeros((5, 3)), np.zeros((4, 3)))


def test_to_floats():
    out = metrics.to_floats(metrics.tracking_metrics(*(jnp.ones((2, 5, 3)),) * 4))
    assert out["position"]["mae"]["x"] == [0.0, 0.0]
    assert out["speed_relative_to_stationary_target"]["rmse"]["overall"] == [1.0, 1.0]
    assert all(isinstance(x, float) for x in jax.tree.leaves(out))


KP, KD = 2.0, 2.5


def pd_numpy(obs):
    a_lin = -KP * (obs[:, 0:3] - obs[:, 12:15]) - KD * obs[:, 3:6]
    a_ang = -KP * obs[:, 6:9] - KD * obs[:, 9:12]
    return np.concatenate([a_lin, a_ang], -1)


@pytest.mark.parametrize("dt, steps", [(0.1, 200), (0.05, 400)])
def test_evaluated_episode_metrics_against_numpy_rollout(dt, steps):
    env = make_env("paper", dt=dt, episode_steps=steps)
    apply = lambda carry, obs: (pd_numpy_jax(obs), carry)
    episode = jax.jit(lambda k: evaluation.rollout(env, lambda obs: None, apply, k))(jax.random.key(0))
    got = evaluation.episode_metrics(episode)

    ref = NumpyTrackingEnv(1, dt=dt, episode_steps=steps)
    s, obs = ref.reset()
    pos, vel, rewards = [], [], []
    for _ in range(steps):
        s, obs, r, done = ref.step(s, pd_numpy(obs))
        pos.append(s.p[0])
        vel.append(s.v[0])
        rewards.append(r[0])
    pos, vel = np.array(pos), np.array(vel)
    t = np.arange(1, steps + 1) * dt                    # post-step pairs: p_{t+1} vs p_ref((t+1) dt)
    p_ref, v_ref = spiral(t)
    assert done[0] == 1.0
    np.testing.assert_allclose(np.asarray(episode.target_position), p_ref, atol=1e-5)
    np.testing.assert_allclose(np.asarray(episode.target_velocity), v_ref, atol=1e-5)
    check_figures(got["position"], pos - p_ref, rtol=1e-4, atol=1e-6)
    check_figures(got["velocity"], vel - v_ref, rtol=1e-4, atol=1e-6)
    check_figures(got["speed_relative_to_stationary_target"], vel, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(float(got["return"]), np.sum(rewards), rtol=1e-4)


def pd_numpy_jax(obs):
    a_lin = -KP * (obs[0:3] - obs[12:15]) - KD * obs[3:6]
    a_ang = -KP * obs[6:9] - KD * obs[9:12]
    return jnp.concatenate([a_lin, a_ang])
