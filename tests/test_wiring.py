"""The trainer/agent wiring against independent calculations: the critic's input, the actor's gradient,
the actor learning-rate schedule, per-env exploration noise, DDPG's policy delay and gamma.

Each test observes what the library actually does (the agent :func:`make_train` builds, a compiled
``run_chunk``) and compares it with numbers worked out here in float64 numpy (``numpy_twins``).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from numpy_twins import as_np, np_actor, np_critic_on, np_encode, np_features, np_lstm_actor
from uavjax import experts, replay
from uavjax.agents.td3 import Transitions
from uavjax.config import TrainConfig
from uavjax.envs.uav_env import EnvConfig
from uavjax.trainer import make_train

# Every field a test relies on is given: the config's defaulting is not what these tests pin.
BASE = dict(
    algorithm="td3", window=1, episodes=4, num_envs=2, updates_per_step=1, batch_size=4,
    buffer_steps=20, warmup_steps=2, policy_delay=2, actor_freeze_steps=0, random_warmup=False,
    actor_hidden=(16,), critic_hidden=(16,), lstm_size=4, critic_input="own", bc_steps=0,
    bc_regularisation="none", n_step=1, bootstrap_truncation=True, chunk_rounds=1,
    target_update="with_actor", critic_value_scale=0.0, actor_init_scale=0.01, actor_init_damping=0.0,
    critic_history="full", actor_lr_ramp_steps=0, actor_lr_final_fraction=1.0,
    exploring_start_velocity=0.0, actor_lr=1e-3, critic_lr=1e-3, gamma=0.9, tau=0.005,
    exploration_noise=0.5, exploration_noise_min=0.5, target_noise=0.0, target_noise_clip=0.5)


def config(episode_steps: int = 10, **fields) -> TrainConfig:
    return TrainConfig(env=EnvConfig(episode_steps=episode_steps), **{**BASE, **fields})


def host(tree):
    return jax.tree.map(np.asarray, tree)


def random_batch(key, b=6, k=3) -> Transitions:
    ks = jax.random.split(key, 4)
    window = jax.random.normal(ks[0], (b, k, 15))
    next_window = jnp.concatenate([window[:, 1:], jax.random.normal(ks[1], (b, 1, 15))], axis=1)
    return Transitions(obs_window=window, action=jax.random.uniform(ks[2], (b, 6), minval=-5, maxval=5),
                       reward=jax.random.normal(ks[3], (b,)), next_obs_window=next_window,
                       done=jnp.zeros((b,)))


def flat_features(window):
    """The critic's own input (history ``full``): every frame's features, flattened."""
    x = np_features(window)
    return x.reshape(x.shape[:-2] + (-1,))


def np_critic_update_stats(state, batch, gamma, inputs_of, policy):
    """``(Σ_i mean (Q_i(s, a) - y)², mean Q)`` with ``y = r + γ min_i Q'_i(s', π'(s'))`` (no target
    noise, never terminal); ``inputs_of(actor, window)`` is the critic's input."""
    nb = as_np(batch)
    actor = as_np(state.actor)
    next_inputs = inputs_of(actor, nb.next_obs_window)
    next_action = policy(as_np(state.actor_target), nb.next_obs_window)
    n = jax.tree.leaves(state.critic)[0].shape[0]
    next_q = np.min([np_critic_on(state.critic_target, i, next_inputs, next_action) for i in range(n)], 0)
    y = nb.reward + gamma * next_q
    inputs = inputs_of(actor, nb.obs_window)
    q = np.stack([np_critic_on(state.critic, i, inputs, nb.action) for i in range(n)])
    return np.sum(np.mean((q - y) ** 2, -1)), q.mean()


# -- 1. critic_input="actor_features": the critic reads the actor's LSTM state h_t -----------------
def lstm_trainer_agent(critic_input):
    cfg = config(algorithm="td3_lstm", window=3, critic_input=critic_input, actor_init_scale=1.0)
    agent = make_train(cfg).agent
    state = agent.init(jax.random.PRNGKey(0))
    # Targets unlike the online networks, so that reading the wrong ones is caught.
    state = state.replace(actor_target=jax.tree.map(lambda x: 1.5 * x + 0.01, state.actor_target),
                          critic_target=jax.tree.map(lambda x: 0.7 * x - 0.02, state.critic_target))
    return cfg, agent, state


def with_scaled_lstm(state, factor):
    params = dict(state.actor["params"])
    params["rnn"] = jax.tree.map(lambda x: factor * x, params["rnn"])
    return state.replace(actor={**state.actor, "params": params})


@pytest.mark.parametrize("critic_input", ["actor_features", "own"])
def test_critic_in_the_update_reads_the_configured_input(critic_input):
    """The update's critic loss and mean Q against numpy with the critic on h_t of the online actor
    (``actor_features``) or on the window's own features (``own``); scaling the actor's LSTM weights
    changes the loss only in the first case."""
    cfg, agent, state = lstm_trainer_agent(critic_input)
    lstm = critic_input == "actor_features"
    inputs_of = (lambda actor, w: np_encode(actor, w)) if lstm else (lambda actor, w: flat_features(w))
    width = cfg.lstm_size if lstm else 18 * cfg.window
    assert state.critic["params"]["MLP_0"]["Dense_0"]["kernel"].shape[1:] == (width + 6, 16)
    batch = random_batch(jax.random.PRNGKey(1))
    hp = cfg.hyperparams()
    update = jax.jit(agent.update)
    losses = []
    for s in (state, with_scaled_lstm(state, 1.7)):
        _, (loss, _, q_mean, _) = update(s, batch, None, hp, jax.random.PRNGKey(2), 0, True)
        expected_loss, expected_q = np_critic_update_stats(s, batch, 0.9, inputs_of, np_lstm_actor)
        np.testing.assert_allclose(float(loss), expected_loss, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(float(q_mean), expected_q, rtol=1e-5, atol=1e-6)
        losses.append(float(loss))
    if lstm:
        assert abs(losses[1] - losses[0]) > 1e-3 * abs(losses[0])
    else:
        assert losses[1] == losses[0]


# -- 2. the actor's gradient flows through the action and the actor features into the critic ------
def fd_grad(f, params, eps=1e-6):
    """Central differences of ``f`` in every parameter element (float64)."""
    leaves, treedef = jax.tree.flatten(jax.tree.map(lambda a: np.array(a, np.float64), params))
    grads = []
    for leaf in leaves:
        g = np.zeros_like(leaf)
        for idx in np.ndindex(leaf.shape):
            x = leaf[idx]
            leaf[idx] = x + eps
            up = f(jax.tree.unflatten(treedef, leaves))
            leaf[idx] = x - eps
            down = f(jax.tree.unflatten(treedef, leaves))
            leaf[idx] = x
            g[idx] = (up - down) / (2 * eps)
        grads.append(g)
    return jax.tree.unflatten(treedef, grads)


def assert_trees_close(actual, expected, rtol, atol):
    for a, e in zip(jax.tree.leaves(actual), jax.tree.leaves(expected), strict=True):
        np.testing.assert_allclose(np.asarray(a, np.float64), e, rtol=rtol, atol=atol)


@pytest.mark.parametrize("algorithm", ["td3", "td3_lstm"])
def test_actor_gradient_matches_finite_differences(algorithm):
    """``∇θ -mean Q_1(φ_θ(s), π_θ(s))`` against central differences of the numpy twin, ``φ_θ`` the
    actor's LSTM state (``td3_lstm``, ``actor_features``) or the window's features (MLP actor)."""
    lstm = algorithm == "td3_lstm"
    cfg = config(algorithm=algorithm, window=3 if lstm else 1, actor_init_scale=1.0,
                 critic_input="actor_features" if lstm else "own")
    agent = make_train(cfg).agent
    state = agent.init(jax.random.PRNGKey(3))
    batch = random_batch(jax.random.PRNGKey(4), k=cfg.window)
    grad = jax.jit(jax.grad(agent.actor_loss))(state.actor, state.critic, batch, None, cfg.hyperparams())

    window = np.asarray(batch.obs_window, np.float64)
    policy = np_lstm_actor if lstm else np_actor

    def loss(actor, features_of=None):
        inputs = np_encode(features_of or actor, window) if lstm else flat_features(window)
        return -np.mean(np_critic_on(state.critic, 0, inputs, policy(actor, window)))

    expected = fd_grad(loss, state.actor)
    assert_trees_close(grad, expected, rtol=1e-3, atol=1e-6)
    assert min(np.max(np.abs(g)) for g in jax.tree.leaves(grad)) > 1e-5  # every leaf, well above atol
    if lstm:
        # With h_t held the LSTM's gradient differs well beyond the tolerance: the path is live.
        held = fd_grad(lambda actor: loss(actor, features_of=as_np(state.actor)), state.actor)
        diff = [np.max(np.abs(a - b)) for a, b in zip(jax.tree.leaves(expected["params"]["rnn"]),
                                                         jax.tree.leaves(held["params"]["rnn"]))]
        assert max(diff) > 1e-2


# -- 3. the actor learning-rate ramp and decay, recovered from the trainer's Adam steps ------------
RAMP = config(episode_steps=1, episodes=28, num_envs=2, buffer_steps=14, warmup_steps=4,
              actor_freeze_steps=2, policy_delay=1, actor_lr=1e-2, actor_lr_ramp_steps=4,
              actor_lr_final_fraction=0.25, chunk_rounds=1)


def closed_form_actor_lr(g):
    """TrainConfig's schedule for RAMP by hand: the first actor update at g0 = 4 + 2 = 6, the ramp
    (g - 5) / 4 up to g = 9, then a linear fall to 0.25 at the last step g = 13 (span 13 - 10 = 3)."""
    ramp = min(max((g - 5) / 4, 0.0), 1.0)
    decay = 1.0 - 0.75 * min(max((g - 10) / 3, 0.0), 1.0)
    return 1e-2 * ramp * decay


def test_trainer_applies_the_actor_lr_ramp_and_decay():
    """One lockstep step per chunk; after each, the learning rate that moved the actor is
    ``-Δθ · u / |u|²``, ``u`` Adam's direction recomputed from the trainer's own moments."""
    assert RAMP.total_steps == 14 and RAMP.num_chunks == 14
    trainer = make_train(RAMP)
    chunk = jax.jit(trainer.run_chunk)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(5), experts.placeholder())
    rates = []
    for g in range(RAMP.total_steps):
        new, (log, _) = chunk(state, jnp.int32(g))
        before, after = host(state.agent), host(new.agent)
        steps = int(after.actor_opt.count) - int(before.actor_opt.count)
        assert steps == int(log.actor_updates[0]) == (1 if g >= 6 else 0)
        if steps:
            n = int(after.actor_opt.count)
            u = jax.tree.map(lambda m, v: (np.float64(m) / (1 - 0.9 ** n))
                             / (np.sqrt(np.float64(v) / (1 - 0.999 ** n)) + 1e-8),
                             after.actor_opt.mu, after.actor_opt.nu)
            delta = jax.tree.map(lambda a, b: np.float64(a) - np.float64(b), after.actor, before.actor)
            num = sum(np.sum(d * x) for d, x in zip(jax.tree.leaves(delta), jax.tree.leaves(u)))
            den = sum(np.sum(x * x) for x in jax.tree.leaves(u))
            rates.append(-num / den)
        else:
            assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(after.actor),
                                                            jax.tree.leaves(before.actor)))
        state = new
    expected = [closed_form_actor_lr(g) for g in range(6, 14)]
    np.testing.assert_allclose(rates, expected, rtol=1e-3)


# -- 4. per-env exploration noise: each env's std uniform in [min, max], redrawn each round ---------
NOISE = config(episode_steps=20, episodes=16, num_envs=8, buffer_steps=40, warmup_steps=40,
               exploration_noise=1.0, exploration_noise_min=0.1, chunk_rounds=2)


def test_trainer_draws_an_exploration_std_per_env_and_round():
    """No update runs (warm-up throughout), so every stored action is ``π₀(s) + σ_e ε``; the
    residuals' std per round and env (120 draws each) lies in [0.1, 1] and varies across envs and
    rounds."""
    trainer = make_train(NOISE)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(6), experts.placeholder())
    final, (log, _) = jax.jit(trainer.run_chunk)(state, jnp.int32(0))
    assert np.asarray(log.critic_updates).tolist() == [0, 0]
    buf = host(final.replay)
    assert int(buf.size) == 40
    policy = np_actor(as_np(state.agent.actor), np.asarray(buf.obs, np.float64)[:, :, None, :])
    assert np.max(np.abs(policy)) < 0.5          # no noisy action near the ±5 clip
    noise = (buf.action - policy).reshape(2, 20, 8, 6)          # round, step, env, action
    std = np.sqrt(np.mean(noise ** 2, axis=(1, 3)))             # [round, env]
    assert np.all(std > 0.1 * 0.75) and np.all(std < 1.0 * 1.25), std
    assert np.all(std.max(1) / std.min(1) > 2.0), std             # envs differ within a round
    assert np.max(np.abs(std[1] - std[0]) / std[0]) > 0.5, std    # and are redrawn each round


# -- 5. DDPG updates its actor on every critic update, whatever policy_delay says -----------------
@pytest.mark.parametrize("algorithm,actor_updates", [("ddpg", [4, 6]), ("td3", [1, 2])])
def test_ddpg_ignores_policy_delay(algorithm, actor_updates):
    """2 rounds of 6 steps, updates from g = 2: u = g - 2 = 0 … 9. Delay 1 (DDPG): an actor update
    after each; delay 3 (TD3): after u = 2 | 5, 8."""
    cfg = config(algorithm=algorithm, policy_delay=3, episode_steps=6, episodes=4, warmup_steps=2,
                 chunk_rounds=2)
    trainer = make_train(cfg)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(7), experts.placeholder())
    final, (log, _) = jax.jit(trainer.run_chunk)(state, jnp.int32(0))
    assert np.asarray(log.critic_updates).tolist() == [4, 6]
    assert np.asarray(log.actor_updates).tolist() == actor_updates
    assert int(final.agent.actor_opt.count) == sum(actor_updates)
    assert int(final.agent.critic_opt.count) == 10


# -- 6. the TD target's gamma is the config's, through config -> hyperparams -> trainer -> update ---
@pytest.mark.parametrize("gamma", [0.5, 0.9])
def test_trainer_td_target_uses_the_configured_gamma(gamma, monkeypatch):
    """One critic update (at the last of 3 steps); its logged loss against numpy on the batch the
    trainer sampled, with the target critics raised by 5 so that γ moves the loss a lot."""
    cfg = config(gamma=gamma, episode_steps=3, episodes=2, warmup_steps=2)
    sampled = []
    real_sample = replay.sample

    def recording_sample(*args, **kwargs):
        batch = real_sample(*args, **kwargs)
        jax.debug.callback(lambda b: sampled.append(host(b)), batch)
        return batch

    monkeypatch.setattr(replay, "sample", recording_sample)
    trainer = make_train(cfg)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(8), experts.placeholder())
    last = state.agent.critic_target["params"]["MLP_0"]["Dense_1"]
    raised = {"params": {"MLP_0": {**state.agent.critic_target["params"]["MLP_0"],
                                   "Dense_1": {**last, "bias": last["bias"] + 5.0}}}}
    state = state.replace(agent=state.agent.replace(critic_target=raised))
    _, (log, _) = jax.jit(trainer.run_chunk)(state, jnp.int32(0))
    assert np.asarray(log.critic_updates).tolist() == [1] and len(sampled) == 1
    batch = sampled[0]
    assert np.all(batch.terminal == 0)

    def stats(g):
        return np_critic_update_stats(state.agent, batch, g, lambda actor, w: flat_features(w), np_actor)

    loss, q_mean = stats(gamma)
    np.testing.assert_allclose(float(log.critic_loss[0]), loss, rtol=1e-5)
    np.testing.assert_allclose(float(log.q_mean[0]), q_mean, rtol=1e-5, atol=1e-6)
    other = stats(1.4 - gamma)
    assert abs(other[0] - loss) > 0.1 * loss
