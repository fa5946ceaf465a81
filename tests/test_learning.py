"""TD3 learns: a tiny seeded run improves its deterministic evaluation by a wide margin.

The task is the paper's vehicle on a set point: the ``circle`` family with radius 0 holds the target
at (1, 0, 0), so each axis is a double integrator started at rest, 1 m from the target on x and on
it on y and z. The initial actor is near zero (its last layer starts 0.01 small), so it stays at the
origin: overall MAE 1/3 over the 20-step evaluation. The reward is scaled by λ = 1 instead of 0.1:
at this budget (2,048 short episodes, 5,120 updates) the λ = 0.1 rewards' differences were too small
for the critic (measured: most seeds ended worse than they started).

Two seeds train with the config's actor learning rate and a third run, vmapped beside them in the
same program, with an actor learning rate of 1e-9: the control shows that the improvement comes from
the actor's updates, so that a broken actor loss or update leaves the test failing.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uavjax import experts
from uavjax.envs.uav_env import EnvConfig
from uavjax.trainer import make_train
from uavjax import presets

SET_POINT = EnvConfig(episode_steps=20, trajectory="circle", reward_scale=1.0,
                      trajectory_params={"radius": 0.0, "center_x": 1.0, "height": 0.0})
CONFIG = presets.load(
    algorithm="td3", overlays=("published",), env=SET_POINT, num_envs=16, episodes=16 * 128, updates_per_step=2,
    batch_size=64, buffer_steps=400, warmup_steps=20, actor_freeze_steps=100, gamma=0.9,
    actor_lr=1e-4, actor_hidden=(32, 32), critic_hidden=(32, 32), chunk_rounds=128)


@pytest.mark.slow
def test_td3_improves_on_its_start_and_a_frozen_actor_does_not():
    trainer = make_train(CONFIG)
    assert CONFIG.num_chunks == 1

    def run(key, actor_lr):
        state = trainer.init(key, experts.placeholder())
        state = state.replace(hp=state.hp.replace(actor_lr=actor_lr))
        before = trainer.evaluate(state.agent.actor)
        state, (rounds, after) = trainer.run_chunk(state, jnp.int32(0))
        return before, after, rounds.actor_updates.sum()

    keys = jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1), jax.random.PRNGKey(0)])
    actor_lr = jnp.array([CONFIG.actor_lr, CONFIG.actor_lr, 1e-9], jnp.float32)
    before, after, actor_updates = jax.device_get(jax.jit(jax.vmap(run))(keys, actor_lr))
    mae0, mae1 = np.asarray(before.position_mae), np.asarray(after.position_mae)
    ret0, ret1 = np.asarray(before.return_), np.asarray(after.return_)

    # Every run updated its actor: 2,560 lockstep steps less 20 warm-up and 100 critic-only ones,
    # each with 2 updates of which every 2nd moves the actor. The control differs in step size only.
    assert actor_updates.tolist() == [2440] * 3
    # The start: at rest at the origin for 20 steps, 1 m off on x only.
    np.testing.assert_allclose(mae0, 1 / 3, atol=0.01)
    # Trained seeds: the evaluation error falls by at least 40 % and the return rises with it
    # (measured: 0.335 -> 0.10-0.13 on six seeds).
    assert np.all(mae1[:2] < 0.6 * mae0[:2]), (mae0, mae1)
    assert np.all(ret1[:2] > ret0[:2] + 0.4 * np.abs(ret0[:2])), (ret0, ret1)
    # Control: the same run with a vanishing actor step stays where it started.
    assert abs(mae1[2] - mae0[2]) < 0.01, (mae0, mae1)
