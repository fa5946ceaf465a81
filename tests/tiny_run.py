"""The tiny training run that the runner, reproducibility, NaN-stop and bad-input tests share.

One definition, so that those test modules compile the same programs and a change to the tiny
config reaches all of them: TD3-BC with an MLP actor, 2 seeds, 4 envs × 10-step episodes, 16
episodes (4 rounds = 2 chunks of 2 rounds), 16-unit networks, and a random 3-episode expert dataset.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from uavjax import experts
from uavjax.config import TrainConfig
from uavjax.envs.uav_env import EnvConfig
from uavjax import presets

TINY = dict(algorithm="td3_bc", window=1, episodes=16, num_envs=4, updates_per_step=1,
            batch_size=16, buffer_steps=40, warmup_steps=4, policy_delay=2, actor_freeze_steps=0,
            actor_hidden=(16,), critic_hidden=(16,), lstm_size=8, bc_steps=10, bc_batch_size=16,
            bc_regularisation="none", chunk_rounds=2)
OVERLAYS = ("published",)
EPISODE_STEPS = 10
CONFIG = presets.load(env=EnvConfig(episode_steps=EPISODE_STEPS), overlays=OVERLAYS, **TINY)
SEEDS = (0, 1)


def tiny_expert() -> experts.ExpertDataset:
    """3 episodes of random observations and actions (fixed numpy seed): BC data of the right
    shapes; nothing is expected to learn from them."""
    rng = np.random.default_rng(0)
    return experts.ExpertDataset(
        observations=jnp.asarray(rng.normal(size=(3, EPISODE_STEPS, 15)), jnp.float32),
        actions=jnp.asarray(rng.uniform(-5, 5, size=(3, EPISODE_STEPS, 6)), jnp.float32))


def tiny_flags(episode_steps: int = EPISODE_STEPS) -> list[str]:
    """The ``experiments.train`` flags of :data:`CONFIG` (with ``--algorithm``)."""
    flags = [f"--env.episode-steps={episode_steps}", *(f for name in OVERLAYS for f in ("--overlay", name))]
    for name, value in TINY.items():
        flag = "--" + name.replace("_", "-")
        flags += [flag, *map(str, value)] if isinstance(value, tuple) else [flag, str(value)]
    return flags
