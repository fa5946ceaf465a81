"""TD3/DDPG/BC update rules against plain-numpy re-computations."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uavjax.agents.td3 import Demonstrations, Transitions, bc_loss, make_agent
from uavjax.config import TrainConfig

SCALE = np.array([1.0] * 9 + [5.0] * 3 + [3.0] * 3 + [1.0] * 3)


def np_features(window, dt=0.1):
    """Plain-numpy twin of uavjax.networks.frame_features: (..., k, 15) -> (..., k, 18)."""
    p, rest, target = window[..., 0:3], window[..., 3:12], window[..., 12:15]
    prev = np.concatenate([target[..., :1, :], target[..., :-1, :]], axis=-2)
    return np.concatenate([p - target, rest, target, (target - prev) / dt], -1) / SCALE


def np_mlp(params, x):
    names = sorted((k for k in params if k.startswith("Dense_")), key=lambda n: int(n.split("_")[1]))
    for i, name in enumerate(names):
        x = x @ np.asarray(params[name]["kernel"], np.float64) + np.asarray(params[name]["bias"], np.float64)
        if i < len(names) - 1:
            x = np.maximum(x, 0.0)
    return x


def np_actor(actor_params, window):
    x = np_features(window)[..., -1, :]
    return 5.0 * np.tanh(np_mlp(actor_params["params"]["MLP_0"], x))


def np_critic(critic_params, i, window, action):
    one = jax.tree.map(lambda a: np.asarray(a)[i], critic_params)
    x = np_features(window)
    x = np.concatenate([x.reshape(x.shape[:-2] + (-1,)), action / 5.0], -1)
    return np_mlp(one["params"]["MLP_0"], x)[..., 0]


def small_config(**kw):
    base = dict(algorithm="td3", episodes=4, num_envs=4, actor_hidden=(8, 8), critic_hidden=(8, 8),
                batch_size=4, buffer_steps=10, warmup_steps=1, actor_freeze_steps=0,
                env=TrainConfig().env.replace(episode_steps=10))
    return TrainConfig(**{**base, **kw})


def random_batch(key, b=5, k=1):
    ks = jax.random.split(key, 5)
    window = jax.random.normal(ks[0], (b, k, 15))
    next_window = jnp.concatenate([window[:, 1:], jax.random.normal(ks[1], (b, 1, 15))], axis=1)
    return Transitions(obs_window=window, action=jax.random.uniform(ks[2], (b, 6), minval=-5, maxval=5),
                       reward=jax.random.normal(ks[3], (b,)), next_obs_window=next_window,
                       done=(jax.random.uniform(ks[4], (b,)) < 0.5).astype(jnp.float32))


@pytest.mark.parametrize("bootstrap", [True, False])
def test_td3_target_matches_numpy(bootstrap):
    config = small_config(target_noise=0.0, bootstrap_truncation=bootstrap, gamma=0.9)
    agent = make_agent(config)
    state = agent.init(jax.random.PRNGKey(0))
    # Make the targets differ from the online networks so that using the wrong ones is caught.
    state = state.replace(actor_target=jax.tree.map(lambda x: x * 1.5 + 0.01, state.actor_target),
                          critic_target=jax.tree.map(lambda x: x * 0.7 - 0.02, state.critic_target))
    batch = random_batch(jax.random.PRNGKey(1))
    y = agent.td_target(state, batch, config.hyperparams(), jax.random.PRNGKey(2))

    nb = jax.tree.map(lambda a: np.asarray(a, np.float64), batch)
    a_next = np.clip(np_actor(jax.tree.map(np.asarray, state.actor_target), nb.next_obs_window), -5, 5)
    q = np.minimum(np_critic(state.critic_target, 0, nb.next_obs_window, a_next),
                   np_critic(state.critic_target, 1, nb.next_obs_window, a_next))
    mask = 1.0 if bootstrap else 1.0 - nb.done
    np.testing.assert_allclose(np.asarray(y), nb.reward + 0.9 * mask * q, rtol=1e-5, atol=1e-5)

    # n-step samples bootstrap with γ^m, m = each sample's horizon.
    horizon = jnp.array([1.0, 3.0, 2.0, 3.0, 1.0])
    y = agent.td_target(state, batch._replace(horizon=horizon), config.hyperparams(),
                        jax.random.PRNGKey(2))
    np.testing.assert_allclose(np.asarray(y), nb.reward + 0.9 ** np.asarray(horizon) * mask * q,
                               rtol=1e-5, atol=1e-5)


def test_critic_loss_is_sum_of_twin_mse():
    config = small_config()
    agent = make_agent(config)
    state = agent.init(jax.random.PRNGKey(3))
    batch = random_batch(jax.random.PRNGKey(4))
    target = jnp.arange(5.0)
    loss, _ = agent.critic_loss(state.critic, state, batch, target)
    nb = jax.tree.map(np.asarray, batch)
    expected = sum(np.mean((np_critic(state.critic, i, nb.obs_window, nb.action) - np.arange(5.0)) ** 2)
                   for i in range(2))
    np.testing.assert_allclose(float(loss), expected, rtol=1e-5)


def test_target_noise_is_clipped_and_action_bounded():
    config = small_config(target_noise=10.0, target_noise_clip=0.3)
    agent = make_agent(config)
    state = agent.init(jax.random.PRNGKey(5))
    window = jax.random.normal(jax.random.PRNGKey(6), (4000, 1, 15))
    clean = agent.act(state.actor_target, window)
    noisy = agent.target_action(state.actor_target, window, config.hyperparams(), jax.random.PRNGKey(7))
    delta = np.asarray(noisy - clean)
    inside = np.abs(np.asarray(clean)) < 5 - 0.3
    assert np.all(np.abs(delta) <= 0.3 + 1e-6)
    # With σ̃ ≫ c almost every draw is clipped: the noise sits at ±c.
    assert np.mean(np.isclose(np.abs(delta[inside]), 0.3, atol=1e-6)) > 0.95
    assert np.all(np.abs(np.asarray(noisy)) <= 5.0)
    # Unclipped regime: std of the noise ≈ σ̃ (N = 24000 draws: 3 standard errors ≈ 1.4%).
    config = small_config(target_noise=0.2, target_noise_clip=10.0)
    noisy = agent.target_action(state.actor_target, window, config.hyperparams(), jax.random.PRNGKey(8))
    delta = np.asarray(noisy - clean)[inside]
    assert abs(delta.std() - 0.2) < 0.2 * 0.03 and abs(delta.mean()) < 0.01


def _changed(a, b):
    return any(not np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def test_policy_delay_and_ddpg_path():
    batch = random_batch(jax.random.PRNGKey(9))
    for algorithm, delay in (("td3", 2), ("td3", 3), ("ddpg", 1)):
        config = small_config(algorithm=algorithm, policy_delay=delay)
        agent = make_agent(config)
        hp = config.hyperparams()
        state = agent.init(jax.random.PRNGKey(10))
        if algorithm == "ddpg":
            assert agent.num_critics == 1 and float(hp.target_noise) == 0.0
            assert jax.tree.leaves(state.critic)[0].shape[0] == 1
        update = jax.jit(agent.update)
        moved = []
        for i in range(6):
            new, (closs, aloss, _) = update(state, batch, None, hp, jax.random.PRNGKey(i), i, True)
            assert _changed(new.critic, state.critic)
            moved.append(_changed(new.actor, state.actor))
            assert moved[-1] == _changed(new.actor_target, state.actor_target)
            assert moved[-1] == (not np.isnan(float(aloss)))
            state = new
        assert moved == [(i + 1) % delay == 0 for i in range(6)], (algorithm, delay, moved)
        # Frozen actor: the critic still learns, the actor never moves.
        new, _ = update(state, batch, None, hp, jax.random.PRNGKey(0), delay - 1, False)
        assert not _changed(new.actor, state.actor) and _changed(new.critic, state.critic)


def test_soft_update_formula():
    config = small_config(tau=0.25)
    agent = make_agent(config)
    state = agent.init(jax.random.PRNGKey(11))
    state = state.replace(actor_target=jax.tree.map(jnp.zeros_like, state.actor_target))
    new, _ = agent.update_actor(state, random_batch(jax.random.PRNGKey(12)), None, config.hyperparams())
    for t, o in zip(jax.tree.leaves(new.actor_target), jax.tree.leaves(new.actor)):
        np.testing.assert_allclose(np.asarray(t), 0.25 * np.asarray(o), rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("algorithm", ["td3_bc", "td3_lstm_bc"])
def test_bc_loss_falls_to_near_zero(algorithm):
    config = small_config(algorithm=algorithm, bc_lr=3e-3, window=3, lstm_size=8,
                          actor_hidden=(32, 32))
    agent = make_agent(config)
    state = agent.init(jax.random.PRNGKey(13))
    window = jax.random.normal(jax.random.PRNGKey(14), (64, 3, 15))
    # A smooth expert the networks can represent: a bounded function of the newest frame.
    expert = 2.0 * jnp.tanh(window[:, -1, :6] - window[:, -1, 6:12])
    demos = Demonstrations(obs_window=window, action=expert)
    hp = config.hyperparams()
    start = float(bc_loss(agent, state.actor, demos))

    @jax.jit
    def fit(state):
        return jax.lax.scan(lambda s, _: agent.update_bc(s, demos, hp), state, None, length=1500)

    state, losses = fit(state)
    loss = losses[-1]
    assert float(loss) < 0.03 * start, (start, float(loss))
    # The Phase-1 targets follow the actor.
    assert not _changed(state.actor, state.actor_target)
