"""``critic_history``: what the critic reads of a window's older frames, against the numpy twin and
by what it must not see (the older frames' vehicle state, i.e. the previous action)."""
import jax
import numpy as np
import pytest

from numpy_twins import as_np, np_critic_on, np_target_history
from test_agents import small_config
from uavjax.agents.td3 import make_agent
from uavjax.config import TrainConfig
from uavjax.envs.quadrotor_config import QuadrotorConfig
from uavjax.errors import ConfigError
from uavjax.networks import window_inputs
from uavjax import presets


def _windows(k, n=6, seed=0):
    return np.asarray(jax.random.normal(jax.random.PRNGKey(seed), (n, k, 15)) * 2.0, np.float32)


@pytest.mark.parametrize("k", [2, 3])
def test_target_history_matches_the_numpy_twin(k):
    w = _windows(k)
    got = np.asarray(window_inputs(w, 0.1, None, "target"))
    assert got.shape == (6, 18 + 9 * (k - 1))
    np.testing.assert_allclose(got, np_target_history(w, 0.1), rtol=1e-5, atol=1e-5)
    # dt scales only the target's motion (the last three numbers of every part).
    half = np.asarray(window_inputs(w, 0.05, None, "target"))
    np.testing.assert_allclose(half, np_target_history(w, 0.05), rtol=1e-5, atol=1e-5)


def test_target_history_ignores_the_older_vehicle_state_only():
    w = _windows(3)
    base = np.asarray(window_inputs(w, 0.1, None, "target"))
    older_vehicle = w.copy()
    older_vehicle[:, :-1, :12] += 5.0  # p, v, Θ, ω of the older frames: the previous actions
    np.testing.assert_array_equal(np.asarray(window_inputs(older_vehicle, 0.1, None, "target")), base)
    assert not np.allclose(np.asarray(window_inputs(older_vehicle, 0.1, None, "full")),
                           np.asarray(window_inputs(w, 0.1, None, "full")))
    for frame, cols in ((-1, slice(3, 6)), (0, slice(12, 15)), (1, slice(12, 15))):
        moved = w.copy()
        moved[:, frame, cols] += 1.0
        assert not np.allclose(np.asarray(window_inputs(moved, 0.1, None, "target")), base)
    one = _windows(1)
    np.testing.assert_array_equal(np.asarray(window_inputs(one, 0.1, None, "target")),
                                  np.asarray(window_inputs(one, 0.1, None, "full")))
    with pytest.raises(ValueError, match="history"):
        window_inputs(w, 0.1, None, "other")
    with pytest.raises(ValueError, match="input_scale"):
        window_inputs(w, 0.1, (1.0,) * 15, "target")


def test_the_agent_critic_reads_the_target_history():
    """The agent's critic values under ``target`` equal the numpy critic on the twin's inputs."""
    config = small_config(algorithm="td3_lstm", window=3, critic_history="target")
    agent = make_agent(config)
    state = agent.init(jax.random.PRNGKey(1))
    w = _windows(3, seed=2)
    action = np.asarray(jax.random.uniform(jax.random.PRNGKey(3), (6, 6), minval=-5, maxval=5))
    inputs = agent.critic_inputs(state.actor, w)
    np.testing.assert_allclose(np.asarray(inputs), np_target_history(w), rtol=1e-5, atol=1e-5)
    q = np.asarray(agent.q_values(state.critic, inputs, action))
    for i in range(2):
        np.testing.assert_allclose(q[i], np_critic_on(as_np(state.critic), i, np_target_history(w), action),
                                   rtol=1e-4, atol=1e-5)


def test_critic_history_defaults_and_validation():
    assert presets.load(algorithm="td3_lstm").critic_history == "target"
    for config in (presets.load(algorithm="td3_lstm", overlays=("published",)), presets.load(algorithm="td3"),
                   presets.load(algorithm="td3_lstm_bc"), presets.load(algorithm="td3_lstm", env=QuadrotorConfig())):
        assert config.critic_history == "full"
    for bad in ("x", 1):
        with pytest.raises(ConfigError, match="critic_history.*one of"):
            presets.load(algorithm="td3_lstm", critic_history=bad)
    with pytest.raises(ConfigError, match="critic_history.*quadrotor"):
        presets.load(algorithm="td3_lstm", env=QuadrotorConfig(), critic_history="target")
    with pytest.raises(ConfigError, match="critic_history.*actor_features"):
        presets.load(algorithm="td3_lstm", critic_input="actor_features", critic_history="target")
    # A config saved before the field existed had a critic over every frame.
    d = presets.load(algorithm="td3_lstm").to_dict()
    del d["critic_history"]
    assert TrainConfig.from_dict(d).critic_history == "full"
