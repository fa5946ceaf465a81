"""The from-scratch learner's elements, each against an independent computation (and each element's
off-setting the published form)."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from numpy_twins import as_np, np_actor, np_critic, np_policy
from test_agents import _assert_tree_close, _changed, perturbed, random_batch, small_config
from uavjax.agents.td3 import make_agent, squash, unsquash
from uavjax.config import TrainConfig
from uavjax.envs.uav_env import EnvConfig, UAVTrackingEnv
from uavjax.errors import ConfigError
from uavjax.trainer import exploration_scales, ramped_hyperparams


# -- the value transform ----------------------------------------------------------------------------
def np_h(x, c, eps=1e-3):
    y = np.asarray(x, np.float64) / c
    return np.sign(y) * (np.sqrt(np.abs(y) + 1.0) - 1.0) + eps * y


def test_value_transform_matches_its_formula_and_inverts():
    x = np.array([-300.0, -12.5, -0.3, -1e-4, 0.0, 2e-3, 0.7, 40.0])
    for c in (1.0, 0.01):
        np.testing.assert_allclose(np.asarray(squash(jnp.float32(x), c)), np_h(x, c), rtol=2e-6,
                                   atol=1e-6)
        # h⁻¹ solved numerically (bisection on the monotone h), not by the closed form under test.
        z = np_h(x, c)
        lo, hi = np.full_like(z, -1e6), np.full_like(z, 1e6)
        for _ in range(200):
            mid = (lo + hi) / 2
            below = np_h(mid, c) < z
            lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
        np.testing.assert_allclose(np.asarray(unsquash(jnp.float32(z), c)), (lo + hi) / 2,
                                   rtol=2e-5, atol=1e-9)


def test_td_target_in_transformed_space():
    """``z = h((r + γ c h⁻¹(min_i z'_i)) / c)``, the critics' outputs read as transformed values."""
    c = 0.01
    config = small_config(target_noise=0.0, gamma=0.9, critic_value_scale=c)
    agent = make_agent(config)
    state = perturbed(agent.init(jax.random.PRNGKey(0)))
    batch = random_batch(jax.random.PRNGKey(1))
    y = agent.td_target(state, batch, config.hyperparams(), jax.random.PRNGKey(2))
    nb = as_np(batch)
    a_next = np.clip(np_actor(as_np(state.actor_target), nb.next_obs_window), -5, 5)
    z = np.minimum(np_critic(state.critic_target, 0, nb.next_obs_window, a_next),
                   np_critic(state.critic_target, 1, nb.next_obs_window, a_next))
    q_next = np.asarray(unsquash(jnp.asarray(z, jnp.float32), c), np.float64)
    np.testing.assert_allclose(np.asarray(y), np_h(nb.reward + 0.9 * q_next, c), rtol=1e-4, atol=1e-4)
    # and the loss still reports Q itself: the plain agent's target is r + γ z (z read as Q)
    plain = make_agent(small_config(target_noise=0.0, gamma=0.9))
    y_plain = plain.td_target(state, batch, config.hyperparams(), jax.random.PRNGKey(2))
    np.testing.assert_allclose(np.asarray(y_plain), nb.reward + 0.9 * z, rtol=1e-5, atol=1e-5)


# -- soft updates on every critic update ------------------------------------------------------------
def test_every_update_moves_the_critic_targets_with_each_critic_update():
    config = small_config(tau=0.25, policy_delay=2, target_update="every_update")
    agent = make_agent(config)
    hp = config.hyperparams()
    state = perturbed(agent.init(jax.random.PRNGKey(11)))
    batch = random_batch(jax.random.PRNGKey(12))
    update = jax.jit(agent.update)
    old_a, old_c = as_np(state.actor_target), as_np(state.critic_target)
    # A critic-only update (index 0 of a delay of 2, and with the actor frozen): the critic targets
    # follow the new critics, the actor target stays.
    for index, actor_on in ((0, True), (1, False)):
        new, _ = update(state, batch, None, hp, jax.random.PRNGKey(13), index, actor_on)
        assert not _changed(new.actor, state.actor)
        _assert_tree_close(new.critic_target,
                           jax.tree.map(lambda o, t: 0.25 * o + 0.75 * t, as_np(new.critic), old_c))
        assert not _changed(new.actor_target, state.actor_target)
    # An update that moves the actor moves its target, and the critic targets exactly once.
    new, _ = update(state, batch, None, hp, jax.random.PRNGKey(13), 1, True)
    _assert_tree_close(new.actor_target,
                       jax.tree.map(lambda o, t: 0.25 * o + 0.75 * t, as_np(new.actor), old_a))
    _assert_tree_close(new.critic_target,
                       jax.tree.map(lambda o, t: 0.25 * o + 0.75 * t, as_np(new.critic), old_c))


# -- the actor's start and its learning-rate ramp ---------------------------------------------------
@pytest.mark.parametrize("algorithm", ["td3", "td3_lstm"])
def test_zero_actor_init_scale_starts_at_exactly_zero_action(algorithm):
    config = small_config(algorithm=algorithm, actor_init_scale=0.0, window=2 if "lstm" in algorithm else 1)
    agent = make_agent(config)
    state = agent.init(jax.random.PRNGKey(3))
    obs = jax.random.normal(jax.random.PRNGKey(4), (7, config.window, 15)) * 3.0
    assert np.all(np.asarray(agent.act(state.actor, obs)) == 0.0)
    default = make_agent(small_config(algorithm=algorithm, window=config.window))
    assert np.any(np.asarray(default.act(default.init(jax.random.PRNGKey(3)).actor, obs)) != 0.0)


@pytest.mark.parametrize("algorithm", ["td3", "td3_lstm"])
def test_velocity_feedback_starts_as_a_damper_and_learns(algorithm):
    """``actor_init_damping = c`` with a zero last layer: the actor starts at exactly
    ``5·tanh(-c·v/5)`` on the linear accelerations (closed form, the newest frame's velocity) and 0
    on the angular ones, so from rest it is the zero-action policy; the feedback kernel is a
    parameter the actor's gradient reaches; the numpy twin agrees on a perturbed actor."""
    c = 0.7
    config = small_config(algorithm=algorithm, actor_init_scale=0.0, actor_init_damping=c,
                          window=2 if "lstm" in algorithm else 1)
    agent = make_agent(config)
    actor = agent.init(jax.random.PRNGKey(3)).actor
    obs = np.asarray(jax.random.normal(jax.random.PRNGKey(4), (7, config.window, 15)) * 3.0)
    got = np.asarray(agent.act(actor, obs))
    np.testing.assert_allclose(got[:, :3], 5.0 * np.tanh(-c * obs[:, -1, 3:6] / 5.0), rtol=1e-6, atol=1e-6)
    assert np.all(got[:, 3:] == 0.0)
    at_rest = obs.copy()
    at_rest[..., 3:6] = 0.0
    assert np.all(np.asarray(agent.act(actor, at_rest)) == 0.0)

    grad = jax.grad(lambda p: jnp.sum(agent.act(p, obs)[:, :3]))(actor)
    assert np.abs(np.asarray(grad["params"]["velocity_feedback"]["kernel"])).min() > 0
    moved = jax.tree.map(lambda x: x * 1.3 + 0.05, actor)
    np.testing.assert_allclose(np.asarray(agent.act(moved, obs)), np_policy(as_np(moved), obs),
                               rtol=1e-4, atol=1e-5)


def test_actor_init_damping_off_setting_and_validation():
    """0 leaves the parameters exactly those of the actor without the term; bad values name the field."""
    from uavjax.envs.quadrotor_config import QuadrotorConfig

    for algorithm in ("td3", "td3_lstm"):
        off = make_agent(small_config(algorithm=algorithm, actor_init_damping=0.0)).init(jax.random.PRNGKey(0))
        on = make_agent(small_config(algorithm=algorithm, actor_init_damping=0.3)).init(jax.random.PRNGKey(0))
        assert "velocity_feedback" not in off.actor["params"]
        assert set(on.actor["params"]) - set(off.actor["params"]) == {"velocity_feedback"}
    for bad in (-0.1, float("nan"), "x"):
        with pytest.raises(ConfigError, match="actor_init_damping"):
            TrainConfig(algorithm="td3", actor_init_damping=bad)
    with pytest.raises(ConfigError, match="actor_init_damping.*quadrotor"):
        TrainConfig(algorithm="td3", env=QuadrotorConfig(), actor_init_damping=0.3)
    # A config saved before the field existed describes an actor without the term.
    d = TrainConfig(algorithm="td3").to_dict()
    del d["actor_init_damping"]
    assert TrainConfig.from_dict(d).actor_init_damping == 0.0


def test_actor_learning_rate_ramp():
    config = small_config(actor_lr=1e-3, warmup_steps=2, actor_freeze_steps=3, actor_lr_ramp_steps=4,
                          actor_lr_final_fraction=1.0)
    hp = config.hyperparams()
    # the first actor update happens at step 2 + 3 = 5: rate 1/4 there, full from step 8
    expected = {0: 0.0, 4: 0.0, 5: 0.25e-3, 6: 0.5e-3, 7: 0.75e-3, 8: 1e-3, 100: 1e-3}
    for step, lr in expected.items():
        got = ramped_hyperparams(config, hp, jnp.int32(step))
        np.testing.assert_allclose(float(got.actor_lr), lr, rtol=1e-6)
        assert float(got.critic_lr) == float(hp.critic_lr)
    assert ramped_hyperparams(small_config(actor_lr_ramp_steps=0, actor_lr_final_fraction=1.0), hp,
                              jnp.int32(0)) is hp


def test_actor_learning_rate_decay_after_the_ramp():
    # 4 rounds x 10 steps = steps 0 … 39; the actor moves from step 5, ramps to step 8, then the
    # rate falls linearly from 1e-3 at step 8 to 0.2e-3 at step 39 (31 steps).
    config = small_config(episodes=16, actor_lr=1e-3, warmup_steps=2, actor_freeze_steps=3,
                          actor_lr_ramp_steps=3, actor_lr_final_fraction=0.2)
    assert config.total_steps == 40
    hp = config.hyperparams()
    for step in (0, 4, 5, 6, 7, 8, 20, 39, 45):
        ramp = min(max((step - 5 + 1) / 3, 0.0), 1.0)
        decay = 1.0 - 0.8 * min(max((step - 8) / 31, 0.0), 1.0)
        got = float(ramped_hyperparams(config, hp, jnp.int32(step)).actor_lr)
        np.testing.assert_allclose(got, 1e-3 * ramp * decay, rtol=1e-5, atol=1e-12)


# -- per-env exploration noise ----------------------------------------------------------------------
def test_exploration_scales_are_uniform_per_env():
    s = np.asarray(exploration_scales(jax.random.PRNGKey(5), 20000, 0.1, 1.0))
    assert s.shape == (20000, 1) and s.min() >= 0.1 and s.max() <= 1.0
    # moments of U[0.1, 1]: mean 0.55, variance 0.9² / 12; and every decile of the range is filled
    assert abs(s.mean() - 0.55) < 0.01 and abs(s.var() - 0.81 / 12) < 0.003
    counts = np.histogram(s, bins=9, range=(0.1, 1.0))[0]
    assert counts.min() > 0.9 * 20000 / 9


def test_training_env_starts_moving_and_evaluation_at_rest():
    config = TrainConfig(algorithm="td3", exploring_start_velocity=2.0,
                         env=EnvConfig(initial_position_range=1.0))
    env = UAVTrackingEnv(config.training_env())
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(6), 4000))
    v = np.asarray(states.obs[:, 3:6])
    p = np.asarray(states.obs[:, 0:3])
    assert np.abs(v).max() <= 2.0 and np.abs(v).max() > 1.9 and abs(np.abs(v).mean() - 1.0) < 0.05
    assert np.abs(p).max() <= 1.0 + 1e-6
    assert config.env.evaluation_config().initial_state == "rest"
    assert dataclasses.replace(config, exploring_start_velocity=0.0).training_env() == config.env


def test_policy_delay_is_kept_and_validated():
    assert TrainConfig(algorithm="ddpg", policy_delay=3).effective_policy_delay == 1
    assert TrainConfig(algorithm="td3_lstm_bc", policy_delay=2).effective_policy_delay == 2
    d = TrainConfig(algorithm="td3_lstm_bc", policy_delay=4).to_dict()
    assert TrainConfig.from_dict(d).policy_delay == 4
    with pytest.raises(ConfigError, match="policy_delay"):
        TrainConfig(algorithm="td3_lstm_bc", policy_delay=0)
