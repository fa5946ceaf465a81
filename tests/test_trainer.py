"""The trainer's schedule, counted from what the compiled program did, against hand counts.

Each test runs a real compiled ``run_chunk`` at a tiny size and checks, from the outside, what it
executed: the per-round counters of :class:`~uavjax.trainer.RoundLog` (set inside the branches that
ran) against counts worked out by hand below, optax's own step counters, which parameters moved in
which chunk, and every transition in the replay buffer against a numpy re-computation of the
environment and of the acting policy.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from numpy_twins import np_actor, np_env_step, np_spiral
from tiny_run import tiny_expert
from uavjax import experts, replay
from uavjax.config import TrainConfig
from uavjax.envs.uav_env import EnvConfig
from uavjax.trainer import make_train
from uavjax import presets


def _same(a, b) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def _host(tree):
    return jax.tree.map(np.asarray, tree)


# -- schedule: warm-up, random warm-up, actor freeze, policy delay with 2 updates per step --------
# 2 envs × 3-step episodes, 6 rounds in 3 chunks of 2: global lockstep steps g = 0 … 17.
SCHEDULE = presets.load(
    algorithm="td3", overlays=("published",), window=1, episodes=12, num_envs=2, updates_per_step=2, policy_delay=4,
    warmup_steps=5, actor_freeze_steps=3, random_warmup=True, exploration_noise=0.0, exploration_noise_min=0.0, batch_size=4,
    buffer_steps=18, actor_hidden=(8,), critic_hidden=(8,), chunk_rounds=2,
    env=EnvConfig(episode_steps=3))
# By hand (TrainConfig's docstring): g < 5 act uniformly at random and do not update; from g = 5 each
# step runs 2 critic updates, numbered u = 2(g - 5) + j, j = 0, 1; the actor (and the targets) update
# after u with (u + 1) % 4 == 0, i.e. u = 3, 7, 11, …, but only from g = 5 + 3 = 8 on: u = 3 (g = 6) is
# frozen out; u = 7 (g = 8), 11 (g = 10), 15 (g = 12), 19 (g = 14), 23 (g = 16) run.
# Rounds hold g = 0-2, 3-5, 6-8, 9-11, 12-14, 15-17.
CRITIC_UPDATES = [0, 2, 6, 6, 6, 6]
ACTOR_UPDATES = [0, 0, 1, 1, 2, 1]
RANDOM_STEPS = [3, 2, 0, 0, 0, 0]


@pytest.fixture(scope="module")
def schedule_run():
    trainer = make_train(SCHEDULE)
    chunk = jax.jit(trainer.run_chunk)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(3), experts.placeholder())
    states, logs = [_host(state)], []
    for c in range(SCHEDULE.num_chunks):
        state, (round_log, _) = chunk(state, jnp.int32(c))
        states.append(_host(state))
        logs.append(_host(round_log))
    rounds = {f: np.concatenate([getattr(log, f) for log in logs]) for f in logs[0]._fields}
    return trainer, states, rounds


def test_round_counters_match_the_hand_count(schedule_run):
    _, _, rounds = schedule_run
    assert SCHEDULE.num_chunks == 3 and SCHEDULE.rounds_per_chunk == 2
    assert rounds["critic_updates"].tolist() == CRITIC_UPDATES
    assert rounds["actor_updates"].tolist() == ACTOR_UPDATES
    assert rounds["random_steps"].tolist() == RANDOM_STEPS
    assert rounds["critic_updates"].dtype == np.int32
    # The losses are NaN exactly where no update of that kind ran.
    assert np.isnan(rounds["critic_loss"]).tolist() == [c == 0 for c in CRITIC_UPDATES]
    assert np.isnan(rounds["actor_loss"]).tolist() == [a == 0 for a in ACTOR_UPDATES]
    assert not np.any(rounds["nonfinite"])


def test_optimiser_step_counts_and_moved_parameters_follow_the_schedule(schedule_run):
    """optax counts its own Adam steps; the networks move only in the chunks the schedule says."""
    _, states, _ = schedule_run
    critic_steps = [int(s.agent.critic_opt.count) for s in states]
    actor_steps = [int(s.agent.actor_opt.count) for s in states]
    assert critic_steps == [0, 2, 14, 26]          # cumulative sums of CRITIC_UPDATES by chunk
    assert actor_steps == [0, 0, 2, 5]
    s0, s1, s2 = states[:3]
    # Chunk 0 (g 0-5): the critics learn at g = 5; the actor and both targets stay put.
    assert not _same(s1.agent.critic, s0.agent.critic)
    assert _same(s1.agent.actor, s0.agent.actor)
    assert _same(s1.agent.actor_target, s0.agent.actor_target)
    assert _same(s1.agent.critic_target, s0.agent.critic_target)
    # Chunk 1 (g 6-11): the actor and the targets move.
    assert not _same(s2.agent.actor, s1.agent.actor)
    assert not _same(s2.agent.actor_target, s1.agent.actor_target)
    assert not _same(s2.agent.critic_target, s1.agent.critic_target)


def test_replay_holds_the_executed_transitions(schedule_run):
    """Every stored transition (18 lockstep rows × 2 envs, none overwritten) against a numpy step
    of the environment from its stored observation and action."""
    _, states, _ = schedule_run
    buf = states[-1].replay
    assert int(buf.size) == 18 and int(buf.insert_index) == 0
    steps = np.tile(np.arange(3), 6)
    np.testing.assert_array_equal(buf.step, np.repeat(steps[:, None], 2, axis=1))
    # Every episode starts at rest at the origin, the target at p_ref(0).
    first = buf.obs[steps == 0]
    np.testing.assert_array_equal(first[..., :12], 0.0)
    np.testing.assert_allclose(first[..., 12:], np.broadcast_to(np_spiral(0.0), first[..., 12:].shape),
                               atol=1e-6)
    next_obs, reward = np_env_step(buf.obs, buf.action, steps[:, None])
    np.testing.assert_allclose(buf.next_obs, next_obs, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(buf.reward, reward, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(buf.done, np.repeat((steps == 2)[:, None], 2, axis=1))
    # Within an episode the next row's observation is this row's next observation.
    within = steps < 2
    np.testing.assert_array_equal(buf.obs[1:][within[:-1]], buf.next_obs[:-1][within[:-1]])


def test_actions_are_random_in_the_warmup_then_the_online_policy(schedule_run):
    """g < 5: uniform in [-5, 5]; g = 5 … 8: the initial actor (exploration noise 0; the actor first
    moves after acting at g = 8); g = 12: the actor at the end of chunk 1 (its next update is after
    acting at g = 12)."""
    _, states, _ = schedule_run
    buf = states[-1].replay
    obs, action = buf.obs[:, :, None, :], buf.action       # windows of k = 1
    initial = np_actor(states[0].agent.actor, obs)
    assert np.all(np.abs(action) <= 5.0)
    np.testing.assert_allclose(action[5:9], initial[5:9], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(action[12], np_actor(states[2].agent.actor, obs[12]), rtol=1e-5,
                               atol=1e-6)
    # The initial actor's actions are near zero (last layer scaled by 0.01); uniform ones are not.
    assert np.max(np.abs(initial)) < 0.5
    assert np.all(np.max(np.abs(action[:5] - initial[:5]), axis=-1) > 0.5)
    assert 1.5 < np.mean(np.abs(action[:5])) < 3.5          # E|U(-5, 5)| = 2.5 (60 draws)


# -- behaviour cloning, the Adam reset, exploration noise and n-step targets through the trainer ---
BC = presets.load(
    algorithm="td3_bc", window=1, episodes=8, num_envs=4, updates_per_step=1, warmup_steps=10,
    actor_freeze_steps=10, exploration_noise=0.5, n_step=3, batch_size=16, buffer_steps=20,
    bc_steps=5, bc_batch_size=8, actor_hidden=(8,), critic_hidden=(8,), chunk_rounds=2,
    overlays=("published",), env=EnvConfig(episode_steps=10))  # the paper's constant exploration noise


@pytest.fixture(scope="module")
def bc_run():
    # Record what the trainer asks the replay buffer for while its programs are traced.
    calls = []
    real_sample = replay.sample

    def recording_sample(state, key, batch_size, window, n_step=1, gamma=None):
        calls.append({"batch_size": batch_size, "window": window, "n_step": n_step,
                      "gamma": gamma is not None})
        return real_sample(state, key, batch_size, window, n_step, gamma)

    trainer = make_train(BC)
    initial = jax.jit(trainer.init)(jax.random.PRNGKey(5), tiny_expert())
    mp = pytest.MonkeyPatch()
    mp.setattr(replay, "sample", recording_sample)
    try:
        pretrained, bc_losses = jax.jit(trainer.pretrain)(initial)
        final, (round_log, _) = jax.jit(trainer.run_chunk)(pretrained, jnp.int32(0))
    finally:
        mp.undo()
    return _host(initial), _host(pretrained), np.asarray(bc_losses), _host(final), _host(round_log), calls


def test_pretrain_clones_then_resets_the_actor_optimiser(bc_run):
    initial, pretrained, bc_losses, _, _, _ = bc_run
    assert bc_losses.shape == (BC.bc_steps,) and np.all(np.isfinite(bc_losses))
    assert not _same(pretrained.agent.actor, initial.agent.actor)
    assert _same(pretrained.agent.actor_target, pretrained.agent.actor)  # targets follow in Phase 1
    assert _same(pretrained.agent.critic, initial.agent.critic)          # BC acts on the actor only
    # Fresh Adam for the online phase: no step count, zero first and second moments.
    opt = pretrained.agent.actor_opt
    assert int(opt.count) == 0
    assert all(np.all(x == 0) for x in jax.tree.leaves((opt.mu, opt.nu)))
    assert int(pretrained.agent.critic_opt.count) == 0


def test_frozen_actor_explores_with_gaussian_noise(bc_run):
    """Warm-up then freeze cover the whole run: 10 critic updates in round 1, no actor update, and
    every stored action is ``clip(π_BC(s) + N(0, 0.5²), ±5)`` for the cloned actor π_BC."""
    _, pretrained, _, final, rounds, _ = bc_run
    assert rounds.critic_updates.tolist() == [0, 10]
    assert rounds.actor_updates.tolist() == [0, 0] and rounds.random_steps.tolist() == [0, 0]
    assert _same(final.agent.actor, pretrained.agent.actor)
    assert not _same(final.agent.critic, pretrained.agent.critic)
    assert int(final.agent.actor_opt.count) == 0 and int(final.agent.critic_opt.count) == 10
    buf = final.replay
    policy = np_actor(pretrained.agent.actor, buf.obs[:, :, None, :])
    assert np.max(np.abs(policy)) < 4.0          # far enough from ±5 that no noisy action clips
    noise = buf.action - policy                  # 20 rows × 4 envs × 6 = 480 draws
    assert abs(noise.std() - 0.5) < 0.05 and abs(noise.mean()) < 0.07
    assert np.max(np.abs(noise)) < 5 * 0.5


def test_trainer_samples_n_step_targets(bc_run):
    *_, calls = bc_run
    assert calls, "the chunk never sampled the replay buffer"
    assert all(c == {"batch_size": 16, "window": 1, "n_step": 3, "gamma": True} for c in calls), calls
