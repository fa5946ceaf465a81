"""Expert demonstrations (uavjax.experts): DAgger-style collection and the demonstration windows.

The collection is checked against the recorded episodes themselves: the labels against a numpy
evaluation of the expert on the stored observations, the executed actions recovered from the
stored velocities (docs/task.md §1: ``v' = v + clip(a)·dt``). Windows are checked on a dataset whose
observations encode their own episode and step.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from numpy_twins import np_spiral
from uavjax import experts
from uavjax.envs.uav_env import EnvConfig, UAVTrackingEnv
from uavjax import presets

DT, STEPS, EPISODES = 0.1, 12, 3


def expert():
    """A small deterministic controller with a memory: the carry is the previous observation, used
    for a finite-difference target velocity (so that a wrong carry shows in the labels)."""

    def init(first_obs):
        return first_obs

    def apply(previous, obs):
        p, v, th, om, ref = obs[0:3], obs[3:6], obs[6:9], obs[9:12], obs[12:15]
        ref_velocity = (ref - previous[12:15]) / DT
        a_lin = jnp.clip(0.8 * (ref - p) + 0.5 * (ref_velocity - v), -3.0, 3.0)
        a_ang = jnp.clip(-0.5 * th - 0.8 * om + 0.2, -3.0, 3.0)
        return jnp.concatenate([a_lin, a_ang]), obs

    return init, apply


def np_expert_labels(obs):
    """The same law in numpy on stored episodes ``[M, N, 15]`` (previous of step 0: itself)."""
    obs = np.asarray(obs, np.float64)
    previous = np.concatenate([obs[:, :1], obs[:, :-1]], axis=1)
    p, v, th, om, ref = obs[..., 0:3], obs[..., 3:6], obs[..., 6:9], obs[..., 9:12], obs[..., 12:15]
    ref_velocity = (ref - previous[..., 12:15]) / DT
    a_lin = np.clip(0.8 * (ref - p) + 0.5 * (ref_velocity - v), -3.0, 3.0)
    a_ang = np.clip(-0.5 * th - 0.8 * om + 0.2, -3.0, 3.0)
    return np.concatenate([a_lin, a_ang], -1)


def executed_actions(obs):
    """``[M, N-1, 6]``: the accelerations that moved the stored velocities, ``(v_{t+1} - v_t)/dt``."""
    obs = np.asarray(obs, np.float64)
    return np.concatenate([np.diff(obs[..., 3:6], axis=1), np.diff(obs[..., 9:12], axis=1)], -1) / DT


@pytest.fixture(scope="module")
def env():
    return UAVTrackingEnv(EnvConfig(episode_steps=STEPS, initial_state="random_offset"))


@pytest.mark.parametrize("noise", [0.5, 0.0])
def test_collect_labels_clean_expert_actions_in_the_states_of_noisy_execution(env, noise):
    init, apply = expert()
    data = experts.collect(env, init, apply, jax.random.PRNGKey(7), EPISODES,
                           execution_noise_std=noise, metadata={"source": "test"})
    obs, labels = np.asarray(data.observations), np.asarray(data.actions)
    assert obs.shape == (EPISODES, STEPS, 15) and labels.shape == (EPISODES, STEPS, 6)
    assert data.metadata["source"] == "test" and data.metadata["execution_noise_std"] == noise
    assert data.metadata["num_episodes"] == EPISODES
    # Each episode starts from its own random start (EnvConfig: position in ±1 m, velocity in ±0.5 m/s).
    start = obs[:, 0]
    assert len({tuple(np.round(s[:6], 6)) for s in start}) == EPISODES
    assert np.all(np.abs(start[:, :3]) <= 1.0) and np.all(np.abs(start[:, 3:6]) <= 0.5)
    # The stored observations are one trajectory: p' = p + v dt, the target on the spiral.
    np.testing.assert_allclose(obs[:, 1:, 0:3], obs[:, :-1, 0:3] + obs[:, :-1, 3:6] * DT, atol=1e-5)
    np.testing.assert_allclose(obs[..., 12:], np.broadcast_to(np_spiral(np.arange(STEPS) * DT),
                                                              obs[..., 12:].shape), atol=1e-5)
    # The labels are the expert's clean actions in the states reached.
    np.testing.assert_allclose(labels, np_expert_labels(obs), rtol=1e-5, atol=1e-5)
    residual = executed_actions(obs) - labels[:, :-1]     # 3 × 11 × 6 = 198 numbers
    if noise == 0.0:
        np.testing.assert_allclose(residual, 0.0, atol=1e-3)
    else:
        # |label| <= 3, so the executed clip(label + ε) only clips for |ε| > 2 = 4σ.
        assert abs(residual.std() - noise) < 0.08 and abs(residual.mean()) < 0.1


@pytest.mark.parametrize("window", [1, 4])
def test_sample_demonstrations_windows_repeat_the_first_observation(window):
    m, n = 3, 6
    ep, t = np.meshgrid(np.arange(m), np.arange(n), indexing="ij")
    obs = np.zeros((m, n, 15), np.float32)
    obs[..., 0], obs[..., 1] = ep, t                           # each frame names its own (episode, step)
    actions = np.zeros((m, n, 6), np.float32)
    actions[..., 0], actions[..., 1] = ep, t
    dataset = experts.ExpertDataset(observations=jnp.asarray(obs), actions=jnp.asarray(actions))
    demos = jax.jit(experts.sample_demonstrations, static_argnums=(2, 3))(
        dataset, jax.random.PRNGKey(8), 540, window)
    w, a = np.asarray(demos.obs_window), np.asarray(demos.action)
    assert w.shape == (540, window, 15) and a.shape == (540, 6)
    episode, step = w[:, -1, 0].astype(int), w[:, -1, 1].astype(int)
    # The label is the expert's action at the window's newest frame.
    np.testing.assert_array_equal(a[:, 0], episode)
    np.testing.assert_array_equal(a[:, 1], step)
    # Frame j is step max(t - (k-1-j), 0) of the same episode: the first observation repeats.
    back = np.arange(window - 1, -1, -1)
    np.testing.assert_array_equal(w[..., 0], np.repeat(episode[:, None], window, 1))
    np.testing.assert_array_equal(w[..., 1], np.maximum(step[:, None] - back[None], 0))
    # Uniform over the 18 (episode, step) cells: 540 draws, 30 expected in each.
    counts = np.bincount(episode * n + step, minlength=m * n)
    assert counts.min() > 12 and counts.max() < 50, counts


def test_the_ablation_takes_a_trained_policy_as_its_expert(tmp_path):
    """``--experts DIR/<algorithm>/seed_<i>``: a saved policy is an expert of the ablation, under its
    own directory name, its data tied to the policy's bytes; an unknown name is still refused."""
    import jax
    import numpy as np

    from experiments.studies import ablation
    from uavjax.agents.td3 import make_agent
    from uavjax.errors import UsageError
    from uavjax.policy import load_policy, save_policy

    config = presets.load(algorithm="td3", actor_hidden=(8,), critic_hidden=(8,), overlays=("published",),
                         actor_init_scale=1.0)
    params = make_agent(config).init(jax.random.PRNGKey(0)).actor
    seed_dir = tmp_path / "runs" / "td3" / "seed_3"
    save_policy(seed_dir / "policy", config, params, metadata={"seed": 3})
    name = str(seed_dir)
    assert ablation.is_policy_expert(name) and not ablation.is_policy_expert("pd")
    assert ablation.expert_dir(name) == ablation.expert_dir(name + "/policy") == "policy_td3_seed_3"
    assert ablation.expert_dir("pd_weak") == "pd_weak"
    label, init, apply = ablation.expert_source(name, EnvConfig(dt=0.05))
    assert label == "policy_td3_seed_3"
    # the expert acts as the loaded policy does
    policy = load_policy(name)
    obs = np.linspace(-1, 1, 15).astype(np.float32)
    action, _ = jax.jit(apply)(init(obs), obs)
    np.testing.assert_allclose(np.asarray(action), policy.act(policy.reset(obs), obs)[0], rtol=1e-6)
    identity = ablation._expert_identity(name)
    assert identity["source"] == "policy td3" and len(identity["policy_sha256"]) == 64
    with pytest.raises(UsageError, match="unknown"):
        ablation.run(ablation.Args(experts=("no_such_expert",)), tmp_path / "out")
