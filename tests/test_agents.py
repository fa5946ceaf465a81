"""TD3/DDPG/BC update rules against plain-numpy re-computations."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from numpy_twins import (as_np, np_actor, np_critic, np_critic_inputs, np_critic_on, np_features,
                         np_policy)
from uavjax.agents.td3 import Demonstrations, Transitions, bc_loss, make_agent
from uavjax import presets


def perturbed(state):
    """Targets that differ from the online networks, so that using the wrong ones is caught."""
    return state.replace(actor_target=jax.tree.map(lambda x: x * 1.5 + 0.01, state.actor_target),
                         critic_target=jax.tree.map(lambda x: x * 0.7 - 0.02, state.critic_target))


def small_config(**kw):
    base = dict(algorithm="td3", overlays=("published",), episodes=4, num_envs=4, actor_hidden=(8, 8),
                critic_hidden=(8, 8),
                batch_size=4, buffer_steps=10, warmup_steps=1, actor_freeze_steps=0,
                env=presets.load().env.replace(episode_steps=10))
    return presets.load(**{**base, **kw})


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
            new, (closs, aloss, _, flag) = update(state, batch, None, hp, jax.random.PRNGKey(i), i, True)
            assert _changed(new.critic, state.critic)
            moved.append(_changed(new.actor, state.actor))
            assert moved[-1] == _changed(new.actor_target, state.actor_target)
            assert moved[-1] == _changed(new.critic_target, state.critic_target)
            assert moved[-1] == (not np.isnan(float(aloss))) == (int(flag) == 1)
            state = new
        assert moved == [(i + 1) % delay == 0 for i in range(6)], (algorithm, delay, moved)
        # Frozen actor: the critic still learns, the actor never moves.
        new, _ = update(state, batch, None, hp, jax.random.PRNGKey(0), delay - 1, False)
        assert not _changed(new.actor, state.actor) and _changed(new.critic, state.critic)


def _assert_tree_close(actual, expected, rtol=1e-6, atol=1e-7):
    la, le = jax.tree.leaves(actual), jax.tree.leaves(expected)
    assert len(la) == len(le)
    for a, e in zip(la, le):
        np.testing.assert_allclose(np.asarray(a, np.float64), np.asarray(e, np.float64), rtol=rtol,
                                   atol=atol)


def test_soft_updates_of_both_targets():
    """θ' ← τθ + (1-τ)θ' for the actor and the critics, with θ the networks after this update's
    own steps, only on the updates that move the actor (TD3's delayed targets)."""
    config = small_config(tau=0.25, policy_delay=2)
    agent = make_agent(config)
    hp = config.hyperparams()
    state = perturbed(agent.init(jax.random.PRNGKey(11)))
    batch = random_batch(jax.random.PRNGKey(12))
    update = jax.jit(agent.update)
    new, _ = update(state, batch, None, hp, jax.random.PRNGKey(13), 1, True)
    assert _changed(new.actor, state.actor) and _changed(new.critic, state.critic)
    old_a, old_c = as_np(state.actor_target), as_np(state.critic_target)
    _assert_tree_close(new.actor_target,
                       jax.tree.map(lambda o, t: 0.25 * o + 0.75 * t, as_np(new.actor), old_a))
    _assert_tree_close(new.critic_target,
                       jax.tree.map(lambda o, t: 0.25 * o + 0.75 * t, as_np(new.critic), old_c))
    # A critic-only update (index 0 of a delay of 2) leaves both targets exactly where they were.
    new, _ = update(state, batch, None, hp, jax.random.PRNGKey(13), 0, True)
    assert not _changed(new.actor_target, state.actor_target)
    assert not _changed(new.critic_target, state.critic_target)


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


# -- actor losses, TD targets and critic losses of every variant, against numpy --------------------
def random_demos(key, b=7, k=1):
    ka, kb = jax.random.split(key)
    return Demonstrations(obs_window=jax.random.normal(ka, (b, k, 15)),
                          action=jax.random.uniform(kb, (b, 6), minval=-5, maxval=5))


def variant(algorithm, **kw):
    """A small agent of ``algorithm`` (LSTM agents: k = 3 windows) with actors scaled up from their
    near-zero initial output, so that the actions, and the losses' dependence on them, are not tiny."""
    lstm = "lstm" in algorithm
    window = kw.pop("window", 3 if lstm else 1)
    config = small_config(algorithm=algorithm, window=window, lstm_size=4, **kw)
    agent = make_agent(config)
    state = perturbed(agent.init(jax.random.PRNGKey(20)))
    state = state.replace(actor=jax.tree.map(lambda x: 3.0 * x, state.actor))
    return config, agent, state


ACTOR_LOSS_VARIANTS = [  # algorithm, bc_regularisation, critic_input
    ("td3", "none", "own"), ("td3_bc", "weighted", "own"), ("td3_bc", "td3bc", "own"),
    ("td3_lstm", "none", "actor_features"), ("td3_lstm_bc", "weighted", "actor_features"),
    ("td3_lstm_bc", "td3bc", "own"), ("td3_bc", "qfilter", "own"),
    ("td3_lstm_bc", "qfilter", "actor_features"),
]


@pytest.mark.parametrize("algorithm,regularisation,critic_input", ACTOR_LOSS_VARIANTS)
def test_actor_loss_matches_numpy(algorithm, regularisation, critic_input):
    config, agent, state = variant(algorithm, bc_regularisation=regularisation,
                                   critic_input=critic_input, bc_weight=0.3, td3bc_alpha=2.0)
    k = config.window
    batch = random_batch(jax.random.PRNGKey(21), b=6, k=k)
    demos = (random_demos(jax.random.PRNGKey(22), b=16 if regularisation == "qfilter" else 7, k=k)
             if regularisation != "none" else None)
    loss = jax.jit(agent.actor_loss)(state.actor, state.critic, batch, demos, config.hyperparams())

    actor, nb = as_np(state.actor), as_np(batch)
    a = np_policy(actor, nb.obs_window)
    q1 = np_critic_on(state.critic, 0, np_critic_inputs(agent, actor, nb.obs_window), a)
    if regularisation == "none":
        expected = -q1.mean()
    else:
        nd = as_np(demos)
        pi_d = np_policy(actor, nd.obs_window)
        errors = np.sum((pi_d - nd.action) ** 2, -1)
        if regularisation == "qfilter":  # BC only where Q_1 prefers the expert's action
            demo_inputs = np_critic_inputs(agent, actor, nd.obs_window)
            keep = (np_critic_on(state.critic, 0, demo_inputs, nd.action)
                    > np_critic_on(state.critic, 0, demo_inputs, pi_d))
            assert 0 < keep.sum() < keep.size  # a mixed filter, else the test could not tell
            errors = errors * keep
        bc = np.mean(errors)
        expected = (0.3 * bc - 0.7 * q1.mean() if regularisation == "weighted"
                    else bc - 2.0 * q1.mean() / (np.abs(q1).mean() + 1e-6))
    np.testing.assert_allclose(float(loss), expected, rtol=1e-5, atol=1e-6)


def linear_critics(state, weights):
    """Critic parameters with ``Q_i(x, a) = w_i·a/5 + 10`` (one live ReLU unit whose pre-activation
    stays in [4, 16] for |a_j| <= 5 and |w_i| <= 1): a toy critic whose action-gradient is known."""
    k0 = np.zeros_like(np.asarray(state.critic["params"]["MLP_0"]["Dense_0"]["kernel"]))
    n_in = k0.shape[1] - 6
    for i, w in enumerate(weights):
        k0[i, n_in:, 0] = w
    b0 = np.zeros_like(np.asarray(state.critic["params"]["MLP_0"]["Dense_0"]["bias"]))
    b0[:, 0] = 10.0
    k1 = np.zeros_like(np.asarray(state.critic["params"]["MLP_0"]["Dense_1"]["kernel"]))
    k1[:, 0, 0] = 1.0
    b1 = np.zeros_like(np.asarray(state.critic["params"]["MLP_0"]["Dense_1"]["bias"]))
    critic = {"params": {"MLP_0": {"Dense_0": {"kernel": jnp.asarray(k0), "bias": jnp.asarray(b0)},
                                   "Dense_1": {"kernel": jnp.asarray(k1), "bias": jnp.asarray(b1)}}}}
    assert jax.tree.structure(critic) == jax.tree.structure(state.critic)
    return critic


@pytest.mark.parametrize("regularisation", ["none", "weighted", "td3bc", "qfilter"])
def test_actor_gradient_on_a_linear_critic(regularisation):
    """∇θ of each actor loss by the chain rule through the actor's Jacobian, on a critic with
    ``∂Q_1/∂a = w/5``: ``none`` -(1/B)Σ J_jᵀw/5; ``paper`` λ∇L_BC - (1-λ)(1/B)Σ J_jᵀw/5; ``td3bc``
    ∇L_BC - α/mean|Q_1| · (1/B)Σ J_jᵀw/5 with mean|Q_1| held (as Q_1 > 0 here, an unheld normaliser
    would cancel the Q term altogether), where ∇L_BC = (2/B')Σ J'_jᵀ(π(s'_j) - a*_j); ``qfilter``
    as ``td3bc`` with the BC sum only over the demonstrations where w·a*_j > w·π(s'_j)."""
    algorithm = "td3" if regularisation == "none" else "td3_bc"
    config, agent, state = variant(algorithm, bc_regularisation=regularisation, critic_hidden=(4,),
                                   bc_weight=0.3, td3bc_alpha=2.0)
    w = np.array([1.0, -0.5, 0.25, 0.0, 0.75, -1.0], np.float32)
    # Critic 2 points the other way: a loss that used it (or the min) gets the sign wrong.
    critic = linear_critics(state, [w, -w])
    batch = random_batch(jax.random.PRNGKey(23), b=6)
    demos = random_demos(jax.random.PRNGKey(24), b=7) if regularisation != "none" else None
    hp = config.hyperparams()
    grad = jax.jit(jax.grad(agent.actor_loss))(state.actor, critic, batch, demos, hp)

    act = jax.jit(agent.act)
    jacobian = jax.jit(jax.jacobian(agent.act))
    jac = jacobian(state.actor, batch.obs_window)          # leaves [B, 6, *param]
    d_mean_q = jax.tree.map(lambda j: np.einsum("bi...,i->...", np.asarray(j, np.float64), w / 5.0)
                            / batch.action.shape[0], jac)
    if regularisation == "none":
        expected = jax.tree.map(lambda g: -g, d_mean_q)
    else:
        pi_d = np.asarray(act(state.actor, demos.obs_window), np.float64)
        err = pi_d - np.asarray(demos.action, np.float64)
        if regularisation == "qfilter":
            keep = np.asarray(demos.action, np.float64) @ w > pi_d @ w
            assert 0 < keep.sum() < keep.size
            err = err * keep[:, None]
        jac_d = jacobian(state.actor, demos.obs_window)
        d_bc = jax.tree.map(lambda j: 2.0 * np.einsum("bi...,bi->...", np.asarray(j, np.float64), err)
                            / err.shape[0], jac_d)
        mean_abs_q = np.mean(np.asarray(act(state.actor, batch.obs_window), np.float64) @ w / 5.0 + 10.0)
        q_weight = 0.7 if regularisation == "weighted" else 2.0 / (mean_abs_q + 1e-6)
        bc_weight = 0.3 if regularisation == "weighted" else 1.0
        expected = jax.tree.map(lambda b, q: bc_weight * b - q_weight * q, d_bc, d_mean_q)
    _assert_tree_close(grad, expected, rtol=1e-4, atol=1e-6)

    if regularisation == "none":
        # Direction: a small step against the gradient raises mean Q_1, i.e. moves π along w.
        step = jax.tree.map(lambda p, g: p - 1e-3 * g, state.actor, grad)
        before = np.mean(np.asarray(act(state.actor, batch.obs_window)) @ w)
        after = np.mean(np.asarray(act(step, batch.obs_window)) @ w)
        assert after > before


TARGET_VARIANTS = [("td3", "own"), ("td3_lstm", "own"), ("td3_lstm", "actor_features")]


@pytest.mark.parametrize("algorithm,critic_input", TARGET_VARIANTS)
def test_td_target_with_windows_and_target_noise(algorithm, critic_input):
    """k = 3 windows (so the Δp_ref/dt feature is non-zero), target smoothing on, and for
    ``actor_features`` the online actor's LSTM state of s' as the target critics' input (Algorithm 1,
    line 28); the smoothing noise is the ``N(0, σ̃²)`` draw of the key passed in."""
    config, agent, state = variant(algorithm, window=3, critic_input=critic_input, target_noise=0.3,
                                   target_noise_clip=0.4, gamma=0.9)
    batch = random_batch(jax.random.PRNGKey(25), b=6, k=3)
    key = jax.random.PRNGKey(26)
    y = jax.jit(agent.td_target)(state, batch, config.hyperparams(), key)

    nb = as_np(batch)
    noise = np.clip(0.3 * np.asarray(jax.random.normal(key, (6, 6)), np.float64), -0.4, 0.4)
    clean = np_policy(as_np(state.actor_target), nb.next_obs_window)
    inputs = np_critic_inputs(agent, as_np(state.actor), nb.next_obs_window)

    def target(a):
        q = np.minimum(np_critic_on(state.critic_target, 0, inputs, a),
                       np_critic_on(state.critic_target, 1, inputs, a))
        return nb.reward + 0.9 * q

    expected = target(np.clip(clean + noise, -5, 5))
    np.testing.assert_allclose(np.asarray(y), expected, rtol=1e-5, atol=1e-5)
    assert np.max(np.abs(expected - target(clean))) > 1e-3  # the noise matters at this tolerance
    assert np.max(np.abs(np_features(nb.obs_window)[..., 15:])) > 1.0  # Δp_ref/dt is non-zero


@pytest.mark.parametrize("algorithm,critic_input", TARGET_VARIANTS)
def test_critic_loss_with_windows(algorithm, critic_input):
    config, agent, state = variant(algorithm, window=3, critic_input=critic_input)
    batch = random_batch(jax.random.PRNGKey(27), b=6, k=3)
    target = jnp.linspace(-1.0, 1.0, 6)
    loss, q_mean = jax.jit(agent.critic_loss)(state.critic, state, batch, target)
    nb = as_np(batch)
    inputs = np_critic_inputs(agent, as_np(state.actor), nb.obs_window)
    q = np.stack([np_critic_on(state.critic, i, inputs, nb.action) for i in range(2)])
    np.testing.assert_allclose(float(loss), np.sum(np.mean((q - np.asarray(target)) ** 2, -1)),
                               rtol=1e-5)
    np.testing.assert_allclose(float(q_mean), q.mean(), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("algorithm", ["td3_bc", "td3_lstm_bc"])
def test_bc_loss_matches_numpy(algorithm):
    """``L_BC = (1/B) Σ_j ||π(window_j) - a*_j||²`` (paper Section 4.3)."""
    config, agent, state = variant(algorithm)
    demos = random_demos(jax.random.PRNGKey(28), b=9, k=config.window)
    nd = as_np(demos)
    expected = np.mean(np.sum((np_policy(as_np(state.actor), nd.obs_window) - nd.action) ** 2, -1))
    loss = jax.jit(lambda p, d: bc_loss(agent, p, d))(state.actor, demos)
    np.testing.assert_allclose(float(loss), expected, rtol=1e-5)


def test_explore_is_the_clipped_noisy_policy():
    """``clip(π(s) + σ·ε, -5, 5)`` with ε the key's standard normal draw (σ = 3: many clip)."""
    config, agent, state = variant("td3_lstm")
    window = jax.random.normal(jax.random.PRNGKey(29), (50, 3, 15))
    key = jax.random.PRNGKey(30)
    action = np.asarray(jax.jit(agent.explore)(state.actor, window, key, jnp.float32(3.0)))
    eps = np.asarray(jax.random.normal(key, (50, 6)), np.float64)
    raw = np_policy(as_np(state.actor), np.asarray(window, np.float64)) + 3.0 * eps
    np.testing.assert_allclose(action, np.clip(raw, -5, 5), rtol=1e-5, atol=1e-5)
    assert 0.05 < np.mean(np.abs(raw) > 5) < 0.5
