"""The measured defaults of :class:`uavjax.config.TrainConfig`: the two recipes, their per-task and
per-algorithm adjustments, and the episodes per algorithm (each value's evidence beside it, the
measurements in docs/learning.md). :mod:`uavjax.config` re-exports every name.
"""
from __future__ import annotations

from typing import Any

# The two recipes. A field left at ``None`` takes its value from the config's recipe; ``paper`` is the
# learner as it stood before issue 11 (the paper's TD3 with one-step targets, constant exploration
# noise, targets soft-updated with the actor), ``stable`` the from-scratch recipe chosen by the
# measurements in docs/learning.md (no fly-away phase; every element removed in turn there).
RECIPES: dict[str, dict[str, Any]] = {
    "paper": dict(
        actor_lr=1e-4, tau=0.005, exploration_noise=0.5, exploration_noise_min=None,
        target_noise=0.2, target_noise_clip=0.5, actor_freeze_steps=400, chunk_rounds=16,
        target_update="with_actor", critic_value_scale=0.0, actor_init_scale=0.01,
        actor_lr_ramp_steps=0, actor_lr_final_fraction=1.0, exploring_start_velocity=0.0,
    ),
    "stable": dict(
        actor_lr=1e-4, tau=0.1, exploration_noise=1.0, exploration_noise_min=0.1,
        target_noise=0.1, target_noise_clip=0.25, actor_freeze_steps=1000, chunk_rounds=1,
        target_update="every_update", critic_value_scale=0.01, actor_init_scale=0.0,
        actor_lr_ramp_steps=6000, actor_lr_final_fraction=0.1, exploring_start_velocity=2.0,
    ),
}
# Every algorithm learns under the ``stable`` recipe. The BC agents' online phase there is Q-filtered
# (docs/learning.md, "Leaving the expert behind"): TD3-LSTM-BC, 4 seeds, 5600 episodes at delay 2, from the
# cloned PD (0.0406) to 0.0398-0.0403 and never above 0.044 on the way, from the cloned weak PD
# (0.0701-0.0710) to 0.0405-0.0413; the paper recipe with TD3+BC stayed at its expert (0.0400-0.0406
# from the PD, 0.065 from the weak PD).
# Where a task's scales call for other values than the recipe's (keyed (recipe, task name)). The
# quadrotor's actions are motor commands in ±1 (the paper's accelerations are in ±5) and its policy
# runs at 100 Hz: noise scales are in its action units, gamma 0.99 looks ~1 s ahead as 0.95 does at
# the paper's 10 Hz, and its episodes start where its env config says (no exploring starts); its
# studies were measured at τ 0.05, the stable recipe's value before the paper task's moved to 0.1.
RECIPE_PER_TASK: dict[tuple[str, str], dict[str, Any]] = {
    ("stable", "quadrotor"): dict(exploration_noise=0.2, exploration_noise_min=0.02, target_noise=0.05,
                                  target_noise_clip=0.1, exploring_start_velocity=0.0, tau=0.05),
    ("paper", "quadrotor"): dict(exploration_noise=0.1, target_noise=0.04, target_noise_clip=0.1),
}
STABLE_ACTOR_INIT_DAMPING = 0.3
"""``actor_init_damping`` of the ``stable`` recipe for DDPG, TD3 and TD3-LSTM on the paper's task
(TD3-LSTM with ``critic_history`` ``target``: with the full history the damper did not remove its
excursion, docs/learning.md). 0 for the others: the BC agents start from a clone, other tasks'
actions are not accelerations."""
STABLE_CRITIC_HISTORY = {"td3_lstm": "target"}
"""``critic_history`` of the ``stable`` recipe on the paper's task where it is not ``full``: a
critic that reads the older frames' vehicle state (and so the previous action, ``(v_t - v_{t-1})/dt``)
gave TD3-LSTM its early excursion (docs/learning.md); the BC agents keep ``full``."""
STABLE_POLICY_DELAY = {"td3_lstm_bc": 3}
"""``policy_delay`` of the ``stable`` recipe on the paper's task where it is not 2 (TD3's). TD3-LSTM-BC
from the PD, 4 seeds, 9600 episodes (docs/learning.md): with 3 critic updates per actor update
0.0394-0.0398 against 0.0393-0.0398 with 2, at 0.86x the time side by side (the Q-filtered actor
update, which runs the actor and the critic on a demonstration batch too, is the dearer one); 11200
episodes with 3 (the default length) took less time than 9600 with 2 and end at 0.0394-0.0396."""
TASK_GAMMA: dict[str, float] = {"paper": 0.95, "quadrotor": 0.99}
"""``gamma`` when it is not given, per task."""

DEFAULT_RECIPES: dict[str, str] = {
    "ddpg": "stable", "td3": "stable", "td3_lstm": "stable", "td3_bc": "stable", "td3_lstm_bc": "stable",
}

# Training length per algorithm when ``episodes`` is not given, measured on the 2-core CPU
# (docs/learning.md). From scratch, under the ``stable`` recipe, every seed of TD3 is at 0.043-0.044 after
# 4800 episodes (150 rounds of 32 envs), TD3-LSTM at 0.043-0.044 after 5600 on the host the recipe
# was tuned on; on a second host (another CPU, other float rounding) 4800 left TD3 at 0.0427-0.0466
# and 5600 TD3-LSTM at 0.049-0.073, still converging. 6400 (TD3: 0.0418-0.0431) and 9600 (TD3-LSTM,
# actor lr 1e-4 like the others: 0.0414-0.0423) fit their time goals there. With the damper and the
# critic's target history TD3-LSTM learns faster: at tau 0.1, 0.0410-0.0416 after 6400 episodes and
# 0.0411-0.0421 after 4800 (the default: three quarters of the time). The BC agents' Q-filtered
# online phase leaves a weak expert in about as many episodes as the same network needs from scratch
# (TD3-LSTM-BC from the weak PD: 0.0415-0.0423 at 3200, 0.0405-0.0413 at 5600); from the PD (0.0398,
# 3% from the limit) it passes the expert on every seed only with a longer online phase: 11200
# episodes at policy delay 3 (0.0394-0.0396; 5600 at delay 2: 0.0399-0.0400). DDPG, the noisiest
# (its last evaluations move by 0.01 from round to round), ended at 0.046-0.054 after 4800 on one
# host and 0.048-0.066 on a third (an AVX-512 Xeon); 6400 gave 0.043-0.053 there.
DEFAULT_EPISODES: dict[str, int] = {
    "ddpg": 6400, "td3": 6400, "td3_lstm": 4800, "td3_bc": 4800, "td3_lstm_bc": 11200,
}
# On the quadrotor an episode is 1000 steps (10 s at 100 Hz), five times the paper's: 32 envs x 96
# rounds is ~10^5 lockstep steps (and updates) per seed.
DEFAULT_EPISODES_PER_TASK: dict[str, dict[str, int]] = {
    "quadrotor": {name: 3072 for name in DEFAULT_EPISODES},
}
