"""The from-scratch (``stable``) recipe's elements, each against an independent computation, and the
recipe mechanism itself (the paper's forms one flag away, every element's off-setting the old code)."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from numpy_twins import as_np, np_actor, np_critic, np_policy
from test_agents import _assert_tree_close, _changed, perturbed, random_batch, small_config
from uavjax.agents.td3 import make_agent, squash, unsquash
from uavjax.config import RECIPES, TrainConfig
from uavjax.envs.uav_env import EnvConfig, UAVTrackingEnv
from uavjax.errors import ConfigError
from uavjax.trainer import exploration_scales, ramped_hyperparams


# -- the recipes ------------------------------------------------------------------------------------
def test_paper_recipe_is_the_old_learner():
    """The values the learner had before the recipes (written out here, not read from RECIPES)."""
    c = TrainConfig(algorithm="td3", recipe="paper")
    assert (c.actor_lr, c.tau, c.exploration_noise, c.exploration_noise_min, c.target_noise,
            c.target_noise_clip, c.actor_freeze_steps, c.chunk_rounds) == (
        1e-4, 0.005, 0.5, 0.5, 0.2, 0.5, 400, 16)
    assert (c.target_update, c.critic_value_scale, c.actor_init_scale, c.actor_lr_ramp_steps,
            c.actor_lr_final_fraction, c.exploring_start_velocity) == ("with_actor", 0.0, 0.01, 0, 1.0, 0.0)
    assert not c.per_env_noise and c.training_env() == c.env


@pytest.mark.parametrize("algorithm, recipe", [("ddpg", "stable"), ("td3", "stable"),
                                               ("td3_lstm", "stable"), ("td3_bc", "stable"),
                                               ("td3_lstm_bc", "stable")])
def test_default_recipe_per_algorithm(algorithm, recipe):
    c = TrainConfig(algorithm=algorithm)
    assert c.recipe == recipe
    for name, value in RECIPES[recipe].items():
        assert getattr(c, name) == (c.exploration_noise if value is None else value), name
    assert TrainConfig(algorithm="td3_lstm").actor_lr == 1e-4 == TrainConfig(algorithm="td3").actor_lr


def test_lstm_window_per_recipe():
    assert TrainConfig(algorithm="td3_lstm").window == 2
    assert TrainConfig(algorithm="td3_lstm_bc").window == 2
    assert TrainConfig(algorithm="td3_lstm_bc", recipe="paper").window == 8
    assert TrainConfig(algorithm="td3_lstm", recipe="paper").window == 8
    assert TrainConfig(algorithm="td3").window == 1 and TrainConfig(algorithm="td3_lstm", window=5).window == 5


def test_a_given_field_beats_the_recipe_and_the_dict_round_trips():
    c = TrainConfig(algorithm="td3", tau=0.01, exploration_noise=0.05)
    assert c.recipe == "stable" and c.tau == 0.01 and c.target_update == "every_update"
    assert c.exploration_noise_min == 0.05  # the recipe's 0.1, capped at the noise
    assert TrainConfig.from_dict(c.to_dict()) == c


@pytest.mark.parametrize("fields, message", [
    (dict(recipe="fast"), "TrainConfig.recipe = 'fast' is invalid: allowed one of ('paper', 'stable')"),
    (dict(target_update="never"), "TrainConfig.target_update = 'never' is invalid"),
    (dict(critic_value_scale=-1.0), "TrainConfig.critic_value_scale = -1.0 is invalid"),
    (dict(exploration_noise_min=0.7), "TrainConfig.exploration_noise_min = 0.7 is invalid: allowed "
                                      "a number in [0, exploration_noise = 0.5]"),
    (dict(actor_lr_ramp_steps=-3), "TrainConfig.actor_lr_ramp_steps = -3 is invalid"),
    (dict(exploring_start_velocity=float("nan")), "TrainConfig.exploring_start_velocity = nan"),
])
def test_bad_recipe_fields_are_named(fields, message):
    with pytest.raises(ConfigError) as e:
        TrainConfig(algorithm="td3", exploration_noise=0.5, **fields)
    assert message in str(e.value)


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


def test_actor_init_damping_defaults_and_off_setting():
    """The stable recipe's damper for DDPG, TD3 and TD3-LSTM on the paper's task, none for the BC
    agents (they start from a clone), the paper recipe or the quadrotor; 0 leaves the parameters
    exactly those of the actor without it; bad values name the field."""
    from uavjax.config import STABLE_ACTOR_INIT_DAMPING
    from uavjax.envs.quadrotor_config import QuadrotorConfig

    for algorithm in ("ddpg", "td3", "td3_lstm"):
        assert TrainConfig(algorithm=algorithm).actor_init_damping == STABLE_ACTOR_INIT_DAMPING > 0
        assert TrainConfig(algorithm=algorithm, recipe="paper").actor_init_damping == 0.0
    for algorithm in ("td3_bc", "td3_lstm_bc"):
        assert TrainConfig(algorithm=algorithm).actor_init_damping == 0.0
    assert TrainConfig(algorithm="td3", env=QuadrotorConfig()).actor_init_damping == 0.0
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


def test_a_recipe_is_not_replaced_on_a_built_config():
    """``replace(recipe=...)`` would relabel a config whose fields came from the old recipe (the
    ablation's paper-recipe rows once trained under stable values that way): refused, and the
    ablation builds each method's config whole, so a method's recipe sets what it governs."""
    from experiments.studies import ablation

    c = TrainConfig(algorithm="td3_lstm_bc")
    with pytest.raises(ConfigError, match="replace\\(recipe='paper'\\).*under_recipe"):
        c.replace(recipe="paper")
    assert c.replace(recipe="stable") == c
    paper = ablation.train_config(ablation.Args(), "bc_td3bc")
    assert (paper.recipe, paper.window, paper.tau, paper.target_update, paper.bc_regularisation) == (
        "paper", 8, RECIPES["paper"]["tau"], "with_actor", "td3bc")
    stable = ablation.train_config(ablation.Args(), "bc_qfilter")
    assert (stable.recipe, stable.window, stable.tau, stable.bc_regularisation) == (
        "stable", 2, RECIPES["stable"]["tau"], "qfilter")


def test_under_recipe_re_resolves_what_the_recipe_governs_and_keeps_the_rest():
    """``under_recipe`` gives the config built whole under the other recipe, with the task, the
    algorithm and the sizes kept, and a governed field kept only when asked for."""
    from uavjax.envs.uav_env import EnvConfig

    sizes = dict(algorithm="td3_lstm_bc", batch_size=64, actor_hidden=(32,), episodes=640,
                 env=EnvConfig(dt=0.05))
    stable = TrainConfig(**sizes)
    assert stable.under_recipe("paper") == TrainConfig(recipe="paper", **sizes)
    assert stable.under_recipe("paper").under_recipe("stable") == stable
    kept = stable.under_recipe("paper", window=2, tau=0.01)
    assert kept == TrainConfig(recipe="paper", window=2, tau=0.01, **sizes)
    assert (kept.window, kept.tau, kept.bc_regularisation) == (2, 0.01, "td3bc")
    with pytest.raises(ConfigError, match="recipe"):
        stable.under_recipe("fast")


def test_every_algorithm_has_a_default_length_and_recipe():
    from uavjax.config import ALGORITHMS, DEFAULT_EPISODES, DEFAULT_EPISODES_PER_TASK, DEFAULT_RECIPES

    assert tuple(DEFAULT_EPISODES) == ALGORITHMS and tuple(DEFAULT_RECIPES) == ALGORITHMS
    assert all(tuple(per_task) == ALGORITHMS for per_task in DEFAULT_EPISODES_PER_TASK.values())
    assert all(TrainConfig(algorithm=a).episodes == DEFAULT_EPISODES[a] for a in ALGORITHMS)


def test_policy_delay_defaults():
    # 3 only for TD3-LSTM-BC under the stable recipe on the paper's task (uavjax.defaults); TD3's 2
    # elsewhere, DDPG's effective 1; an explicit value and a saved config's value are kept.
    from uavjax.envs import QuadrotorConfig

    assert TrainConfig(algorithm="td3_lstm_bc").policy_delay == 3
    for config in (TrainConfig(algorithm="td3_lstm_bc", recipe="paper"), TrainConfig(algorithm="td3_bc"),
                   TrainConfig(algorithm="td3_lstm"), TrainConfig(algorithm="td3_lstm_bc", env=QuadrotorConfig())):
        assert config.policy_delay == 2
    assert TrainConfig(algorithm="ddpg").effective_policy_delay == 1
    assert TrainConfig(algorithm="td3_lstm_bc").under_recipe("paper").policy_delay == 2
    assert TrainConfig(algorithm="td3_lstm_bc", recipe="paper").under_recipe("stable").policy_delay == 3
    assert TrainConfig(algorithm="td3_lstm_bc", policy_delay=2).policy_delay == 2
    d = TrainConfig(algorithm="td3_lstm_bc", policy_delay=4).to_dict()
    assert TrainConfig.from_dict(d).policy_delay == 4
    with pytest.raises(ConfigError, match="policy_delay"):
        TrainConfig(algorithm="td3_lstm_bc", policy_delay=0)
