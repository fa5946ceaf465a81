"""The one training configuration, validated when it is built.

Fields that a sweep may vary without recompiling (learning rates, noise scales, λ_bc, …) are gathered by
:meth:`TrainConfig.hyperparams` into an array pytree, so that ``jax.vmap`` can run several values in one
program; everything else fixes the shape of the compiled program.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax.numpy as jnp
from flax import struct

from uavjax.defaults import (DEFAULT_EPISODES, DEFAULT_EPISODES_PER_TASK, DEFAULT_RECIPES,  # noqa: F401
                             RECIPE_PER_TASK, RECIPES, STABLE_ACTOR_INIT_DAMPING, STABLE_CRITIC_HISTORY,
                             STABLE_POLICY_DELAY, TASK_GAMMA)
from uavjax.envs.tasks import TASKS, task_named, task_of
from uavjax.envs.uav_env import EnvConfig
from uavjax.errors import ConfigError
from uavjax.validation import check_known_fields, fail, is_finite_number, is_integer, is_number

ALGORITHMS: tuple[str, ...] = ("ddpg", "td3", "td3_lstm", "td3_bc", "td3_lstm_bc")
CRITIC_INPUTS: tuple[str, ...] = ("own", "actor_features")
CRITIC_HISTORIES: tuple[str, ...] = ("full", "target")
RECIPE_IMPLIED: tuple[str, ...] = ("window", "bc_regularisation", "actor_init_damping", "critic_history",
                                   "policy_delay")
"""The fields outside :data:`RECIPES` whose ``None`` resolves by the recipe (and the algorithm and task)."""
BC_REGULARISATIONS: tuple[str, ...] = ("none", "paper", "td3bc", "qfilter")
TARGET_UPDATES: tuple[str, ...] = ("with_actor", "every_update")


@struct.dataclass
class Hyperparams:
    """Array leaves of the update rules (each a float32 scalar; vmappable for sweeps)."""

    actor_lr: Any
    critic_lr: Any
    bc_lr: Any
    gamma: Any
    tau: Any
    exploration_noise: Any
    exploration_noise_min: Any
    target_noise: Any
    target_noise_clip: Any
    bc_weight: Any
    td3bc_alpha: Any


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that defines one training run of one algorithm (per seed).

    Time is counted in *rounds*: one round runs ``num_envs`` training episodes side by side, so a run
    has ``episodes // num_envs`` rounds of ``env.episode_steps`` lockstep steps, each followed by
    ``updates_per_step`` gradient updates (after ``warmup_steps`` collection-only steps).

    Attributes (noise scales are in action units, m/s²; the action bound is 5):
      algorithm: one of ``ALGORITHMS``. ``ddpg``: one critic, no target smoothing, no policy delay.
        ``td3``: twin critics, clipped target-policy noise, policy delay. ``*_lstm*``: LSTM actor over
        the window. ``*_bc``: behaviour-cloning pre-training of the actor from an expert dataset.
      env: the training environment: an :class:`~uavjax.envs.EnvConfig` (the paper's task) or a
        :class:`~uavjax.envs.QuadrotorConfig` (:mod:`uavjax.envs.tasks`; sizes, action bound and
        input scaling follow from it, and :data:`RECIPE_PER_TASK` adapts the recipe's noise scales).
      recipe: ``stable`` or ``paper`` (:data:`RECIPES`): the values of the fields left at ``None``
        below (``None``: :data:`DEFAULT_RECIPES`, ``stable`` for every algorithm).
      window: k, observations per actor input (``None``: 1 for MLP actors; for LSTM actors 8 under
        the ``paper`` recipe, 2 under ``stable``: two frames give the target's velocity by finite
        difference, which is what the memory is for on these references, at a quarter of the cost).
      episodes: training episodes per seed (a multiple of ``num_envs``; ``None``: the algorithm's
        entry of ``DEFAULT_EPISODES``).
      num_envs: environments stepped in parallel.
      updates_per_step: gradient updates after each lockstep step of all envs.
      batch_size: transitions per gradient update.
      buffer_steps: replay capacity in lockstep steps (× ``num_envs`` transitions).
      warmup_steps: lockstep steps collected before the first update.
      policy_delay: critic updates per actor (and target) update (``ddpg`` forces 1; ``None``: 3 for
        TD3-LSTM-BC under ``stable`` on the paper's task (:data:`STABLE_POLICY_DELAY`), else 2).
      actor_freeze_steps: lockstep steps after the warm-up during which only the critics learn (so
        that the actor's first gradients come from a critic that has seen data, not from its init).
      random_warmup: act uniformly at random in ``[-5, 5]^6`` during the warm-up (standard TD3)
        instead of with the (initial or cloned) policy plus exploration noise.
      actor_hidden, critic_hidden, lstm_size: network sizes.
      critic_input: for LSTM agents, ``own`` (the critic encodes the window itself) or
        ``actor_features`` (the paper's: the actor's LSTM state ``h_t``, held fixed in the critic loss).
      bc_steps: Phase-1 behaviour-cloning updates (BC agents), batch ``bc_batch_size``.
      bc_regularisation: online actor loss: ``none`` (``-Q``, Algorithm 1), ``paper``
        (``λ_bc·L_BC - (1-λ_bc)·Q``), ``td3bc`` (``L_BC - α·Q/mean|Q|``) or ``qfilter`` (``td3bc``
        with the BC term only on demonstrations whose expert action the critic rates higher than the
        actor's, Nair et al. 2018); ``None``: for the BC agents ``qfilter`` under the ``stable`` recipe
        (measured: it leaves a weak expert behind and keeps a good one, where ``none`` first wrecks
        the clone, docs/learning.md) and ``td3bc`` under ``paper``; ``none`` for the others.
      n_step: steps of the TD target, ``y = Σ_{i<n} γ^i r_{t+i} + γ^n · min Q'(s_{t+n}, a')``
        (shorter at episode ends; :func:`uavjax.replay.sample`). 1 is the paper's one-step target.
      bootstrap_truncation: bootstrap the TD target through time-limit ends (SPEC §2) instead of the
        paper's ``(1 - d)`` form.
      chunk_rounds: rounds per compiled chunk, at most (progress, evaluation and checkpoints happen
        between chunks); the run uses the largest divisor of its rounds not above it
        (:attr:`rounds_per_chunk`), so that every chunk is the same compiled program.
      target_update: ``with_actor`` (TD3: the target critics move with the delayed actor update) or
        ``every_update`` (the target critics move after every critic update, the target actor with
        the actor; during ``actor_freeze_steps`` the critic's targets then follow it, so it learns
        the action dependence of Q before the actor reads it).
      critic_value_scale: ``c > 0``: the critics fit ``h(Q / c)`` with R2D2's transform
        ``h(x) = sign(x)(sqrt(|x| + 1) - 1) + 1e-3·x``, their TD targets ``h((r + γ c h⁻¹(z')) / c)``
        (Pohlen et al. 2018; resolves the small Q differences near the optimum); 0: plain Q.
      actor_init_scale: scale of the actor's last-layer initial weights (0: the actor starts at
        exactly zero action, the vehicle's free fall compensated by nothing, but no random bias).
      actor_init_damping: ``c > 0``: the actor has a learnable linear velocity feedback into its
        linear accelerations, started at ``a_lin ≈ -c·v`` (:class:`uavjax.networks.VelocityFeedback`;
        1/s): a light damper the position gain is then learned on top of. 0: no such term (the
        parameters are exactly those without it). ``None``: :data:`STABLE_ACTOR_INIT_DAMPING` for
        DDPG and TD3 under ``stable`` on the paper's task, else 0.
      critic_history: what the critic (``critic_input`` ``own``) reads of a window's older frames:
        ``full``, every frame's features; ``target``, the newest frame's features and of each older
        frame only the target's (its position relative to the vehicle now, its position and its
        frame-to-frame motion; :func:`uavjax.networks.window_inputs`), so that the critic does not
        see the previous action. Equal for ``window`` 1. ``None``: ``target`` for TD3-LSTM under
        ``stable`` on the paper's task (:data:`STABLE_CRITIC_HISTORY`), else ``full``.
      actor_lr_ramp_steps: after the freeze the actor's learning rate rises linearly from 0 to
        ``actor_lr`` over this many lockstep steps (0: at once).
      actor_lr_final_fraction: after the ramp the actor's rate falls linearly to this fraction of
        ``actor_lr`` at the run's last step (1: constant).
      exploring_start_velocity: > 0: training episodes start from random offsets
        (``env.initial_position_range``) with velocities uniform in ± this, m/s
        (:meth:`training_env`); 0: from ``env``'s own start. Evaluation always starts at rest.
      exploration_noise_min: each env draws its exploration-noise std uniformly in
        ``[exploration_noise_min, exploration_noise]`` every round (equal: one constant std, the
        paper's). ``None``: the recipe's (``stable``: 0.1, at most ``exploration_noise``).
      actor_lr … td3bc_alpha: the :class:`Hyperparams` (``gamma`` not given: :data:`TASK_GAMMA`).
    """

    algorithm: str = "td3_lstm_bc"
    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    recipe: str | None = None
    window: int | None = None
    episodes: int | None = None
    num_envs: int = 32
    updates_per_step: int = 1
    batch_size: int = 256
    buffer_steps: int = 2000
    warmup_steps: int = 200
    policy_delay: int | None = None
    actor_freeze_steps: int | None = None
    random_warmup: bool = False
    actor_hidden: tuple[int, ...] = (64, 64)
    critic_hidden: tuple[int, ...] = (64, 64)
    lstm_size: int = 32
    critic_input: str = "own"
    bc_steps: int = 2000
    bc_batch_size: int = 256
    bc_regularisation: str | None = None
    n_step: int = 1
    bootstrap_truncation: bool = True
    chunk_rounds: int | None = None
    target_update: str | None = None
    critic_value_scale: float | None = None
    actor_init_scale: float | None = None
    actor_init_damping: float | None = None
    critic_history: str | None = None
    actor_lr_ramp_steps: int | None = None
    actor_lr_final_fraction: float | None = None
    exploring_start_velocity: float | None = None
    actor_lr: float | None = None
    critic_lr: float = 1e-3
    bc_lr: float = 1e-3
    gamma: float | None = None
    tau: float | None = None
    exploration_noise: float | None = None
    exploration_noise_min: float | None = None
    target_noise: float | None = None
    target_noise_clip: float | None = None
    bc_weight: float = 0.5
    td3bc_alpha: float = 2.5

    def __post_init__(self):
        owner = "TrainConfig"
        if self.algorithm not in ALGORITHMS:
            fail(owner, "algorithm", self.algorithm, f"one of {ALGORITHMS}")
        if self.recipe is None:
            object.__setattr__(self, "recipe", DEFAULT_RECIPES[self.algorithm])
        if self.recipe not in RECIPES:
            fail(owner, "recipe", self.recipe, f"one of {tuple(RECIPES)}")
        try:
            task = task_of(self.env)
        except ConfigError:
            fail(owner, "env", self.env, f"an env config of a task ({', '.join(t.config_type.__name__ for t in TASKS.values())})")
        noise_min_given = self.exploration_noise_min is not None
        recipe = {**RECIPES[self.recipe],
                  **RECIPE_PER_TASK.get((self.recipe, task.name), {})}
        for name, value in recipe.items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        if self.exploration_noise_min is None:  # the paper's constant noise
            object.__setattr__(self, "exploration_noise_min", self.exploration_noise)
        elif not noise_min_given and is_number(self.exploration_noise):  # the recipe's, capped
            object.__setattr__(self, "exploration_noise_min",
                               min(self.exploration_noise_min, self.exploration_noise))
        if self.gamma is None:
            object.__setattr__(self, "gamma", TASK_GAMMA[task.name])
        # The per-algorithm adjustments of uavjax.defaults were measured on the paper's task only.
        stable_on_paper = self.recipe == "stable" and task.name == "paper"
        if self.actor_init_damping is None:
            object.__setattr__(self, "actor_init_damping",
                               STABLE_ACTOR_INIT_DAMPING if stable_on_paper and not self.uses_bc else 0.0)
        if self.critic_history is None:
            object.__setattr__(self, "critic_history",
                               STABLE_CRITIC_HISTORY.get(self.algorithm, "full") if stable_on_paper else "full")
        if self.policy_delay is None:
            object.__setattr__(self, "policy_delay",
                               STABLE_POLICY_DELAY.get(self.algorithm, 2) if stable_on_paper else 2)
        if self.episodes is None:
            object.__setattr__(self, "episodes", DEFAULT_EPISODES_PER_TASK.get(task.name, DEFAULT_EPISODES)
                               [self.algorithm])
        if self.bc_regularisation is None:
            object.__setattr__(self, "bc_regularisation", "none" if not self.uses_bc
                               else "qfilter" if self.recipe == "stable" else "td3bc")
        if self.window is None:
            object.__setattr__(self, "window", (8 if self.recipe == "paper" else 2) if self.uses_lstm else 1)
        for name in ("window", "episodes", "num_envs", "updates_per_step", "batch_size",
                     "buffer_steps", "warmup_steps", "policy_delay", "lstm_size", "bc_batch_size",
                     "chunk_rounds", "n_step"):
            if not is_integer(getattr(self, name), 1):
                fail(owner, name, getattr(self, name), "an integer >= 1")
        for name in ("bc_steps", "actor_freeze_steps", "actor_lr_ramp_steps"):
            if not is_integer(getattr(self, name), 0):
                fail(owner, name, getattr(self, name), "an integer >= 0")
        for name in ("actor_hidden", "critic_hidden"):
            value = getattr(self, name)
            value = tuple(value) if isinstance(value, (tuple, list)) else None
            if not value or not all(is_integer(w, 1) for w in value):
                fail(owner, name, getattr(self, name), "a non-empty tuple of integers >= 1")
            object.__setattr__(self, name, value)
        for name in ("bootstrap_truncation", "random_warmup"):
            if not isinstance(getattr(self, name), bool):
                fail(owner, name, getattr(self, name), "True or False")
        if self.target_update not in TARGET_UPDATES:
            fail(owner, "target_update", self.target_update, f"one of {TARGET_UPDATES}")
        if not (is_finite_number(self.actor_lr_final_fraction) and 0 <= self.actor_lr_final_fraction <= 1):
            fail(owner, "actor_lr_final_fraction", self.actor_lr_final_fraction, "a number in [0, 1]")
        for name in ("critic_value_scale", "actor_init_scale", "actor_init_damping", "exploring_start_velocity"):
            value = getattr(self, name)
            if not (is_finite_number(value) and value >= 0):
                fail(owner, name, value, "a finite number >= 0")
        if task.name != "paper" and self.actor_init_damping != 0:
            fail(owner, "actor_init_damping", self.actor_init_damping,
                 f"0 on the {task.name} task (its actions are not the paper's accelerations)")
        if task.name != "paper" and self.exploring_start_velocity != 0:
            fail(owner, "exploring_start_velocity", self.exploring_start_velocity,
                 f"0 on the {task.name} task (its training starts are env.initial_state, e.g. 'random')")
        if self.critic_input not in CRITIC_INPUTS:
            fail(owner, "critic_input", self.critic_input, f"one of {CRITIC_INPUTS}")
        if self.critic_history not in CRITIC_HISTORIES:
            fail(owner, "critic_history", self.critic_history, f"one of {CRITIC_HISTORIES}")
        if self.critic_history != "full" and task.name != "paper":
            fail(owner, "critic_history", self.critic_history,
                 f"'full' on the {task.name} task (its frames have no target part)")
        if self.critic_history != "full" and self.uses_lstm and self.critic_input != "own":
            fail(owner, "critic_history", self.critic_history,
                 "'full' with critic_input 'actor_features' (that critic reads no frames)")
        if self.bc_regularisation not in BC_REGULARISATIONS:
            fail(owner, "bc_regularisation", self.bc_regularisation, f"one of {BC_REGULARISATIONS}")
        if self.bc_regularisation != "none" and not self.uses_bc:
            fail(owner, "bc_regularisation", self.bc_regularisation,
                  "'none' unless the algorithm is td3_bc or td3_lstm_bc (it needs an expert dataset)")
        if self.episodes % self.num_envs:
            fail(owner, "episodes", self.episodes, f"a multiple of num_envs = {self.num_envs}")
        if self.window > self.env.episode_steps:
            fail(owner, "window", self.window, f"<= env.episode_steps = {self.env.episode_steps}")
        if self.n_step > self.env.episode_steps:
            fail(owner, "n_step", self.n_step, f"<= env.episode_steps = {self.env.episode_steps}")
        if self.buffer_steps * self.num_envs < self.batch_size:
            fail(owner, "batch_size", self.batch_size,
                  f"<= buffer_steps * num_envs = {self.buffer_steps * self.num_envs}")
        if self.warmup_steps * self.num_envs < self.batch_size:
            fail(owner, "warmup_steps", self.warmup_steps,
                  f">= batch_size / num_envs = {math.ceil(self.batch_size / self.num_envs)} "
                  "(the first update needs a full batch)")
        if self.warmup_steps > self.total_steps:
            fail(owner, "warmup_steps", self.warmup_steps, f"<= the run's {self.total_steps} steps")
        for name in ("actor_lr", "critic_lr", "bc_lr", "tau", "gamma"):
            value = getattr(self, name)
            if not (is_number(value) and 0 < value <= 1):
                fail(owner, name, value, "a number in (0, 1]")
        for name in ("exploration_noise", "target_noise", "target_noise_clip", "td3bc_alpha"):
            value = getattr(self, name)
            if not (is_finite_number(value) and value >= 0):
                fail(owner, name, value, "a finite number >= 0")
        if not (is_finite_number(self.exploration_noise_min)
                and 0 <= self.exploration_noise_min <= self.exploration_noise):
            fail(owner, "exploration_noise_min", self.exploration_noise_min,
                 f"a number in [0, exploration_noise = {self.exploration_noise}]")
        if not (is_number(self.bc_weight) and 0 <= self.bc_weight <= 1):
            fail(owner, "bc_weight", self.bc_weight, "a number in [0, 1]")

    # -- derived ------------------------------------------------------------------------------------
    @property
    def uses_lstm(self) -> bool:
        return "lstm" in self.algorithm

    @property
    def uses_bc(self) -> bool:
        return self.algorithm.endswith("_bc")

    @property
    def num_critics(self) -> int:
        return 1 if self.algorithm == "ddpg" else 2

    @property
    def effective_policy_delay(self) -> int:
        return 1 if self.algorithm == "ddpg" else self.policy_delay

    @property
    def per_env_noise(self) -> bool:
        """Each env draws its exploration-noise std per round (FastTD3's mixed noise scales)."""
        return self.exploration_noise_min < self.exploration_noise

    @property
    def task(self) -> str:
        """The name of the task ``env`` belongs to (:data:`uavjax.envs.tasks.TASKS`)."""
        return task_of(self.env).name

    def training_env(self):
        """The env of the training episodes: ``env``, started from random offsets with velocities in
        ``±exploring_start_velocity`` when that is positive (evaluation always starts at rest)."""
        if self.exploring_start_velocity == 0:
            return self.env
        return self.env.replace(initial_state="random_offset",
                                initial_velocity_range=self.exploring_start_velocity)

    @property
    def rounds(self) -> int:
        return self.episodes // self.num_envs

    @property
    def total_steps(self) -> int:
        return self.rounds * self.env.episode_steps

    @property
    def rounds_per_chunk(self) -> int:
        return max(d for d in range(1, min(self.chunk_rounds, self.rounds) + 1) if self.rounds % d == 0)

    @property
    def num_chunks(self) -> int:
        return self.rounds // self.rounds_per_chunk

    def hyperparams(self) -> Hyperparams:
        """The sweepable fields as float32 arrays (DDPG: no target smoothing)."""
        target_noise = 0.0 if self.algorithm == "ddpg" else self.target_noise
        f = lambda v: jnp.float32(v)  # noqa: E731
        return Hyperparams(
            actor_lr=f(self.actor_lr), critic_lr=f(self.critic_lr), bc_lr=f(self.bc_lr),
            gamma=f(self.gamma), tau=f(self.tau), exploration_noise=f(self.exploration_noise),
            exploration_noise_min=f(self.exploration_noise_min),
            target_noise=f(target_noise), target_noise_clip=f(self.target_noise_clip),
            bc_weight=f(self.bc_weight), td3bc_alpha=f(self.td3bc_alpha),
        )

    def replace(self, **overrides: Any) -> "TrainConfig":
        """This config with some fields changed. ``recipe`` cannot change here: the fields it governs
        were resolved when this config was built, and would keep the old recipe's values."""
        check_known_fields("TrainConfig", TrainConfig, overrides)
        if "recipe" in overrides and overrides["recipe"] != self.recipe:
            raise ConfigError(f"TrainConfig.replace(recipe={overrides['recipe']!r}) on a config built "
                              f"under recipe {self.recipe!r} would keep that recipe's values; use "
                              f"config.under_recipe({overrides['recipe']!r}) or build "
                              f"TrainConfig(recipe={overrides['recipe']!r}, ...) instead")
        return dataclasses.replace(self, **overrides)

    def under_recipe(self, recipe: str, **keep: Any) -> "TrainConfig":
        """This config's task, algorithm and sizes under ``recipe``: every field the recipe governs
        (its :data:`RECIPES` entry and those it implies, :data:`RECIPE_IMPLIED`) takes the new
        recipe's value, except those given in ``keep``."""
        if recipe not in RECIPES:
            raise ConfigError(f"TrainConfig.recipe = {recipe!r} is invalid: allowed one of {tuple(RECIPES)}")
        d = self.to_dict()
        for name in (*RECIPES[recipe], *RECIPE_IMPLIED):
            d[name] = keep.pop(name, None)
        d.update(keep, recipe=recipe)
        return TrainConfig.from_dict(d)

    def to_dict(self) -> dict:
        """The fields as JSON data; ``task`` names the env's task when it is not the paper's (a paper
        config's dict is what it was before there were other tasks)."""
        d = dataclasses.asdict(self)
        d["env"] = self.env.to_dict()
        if self.task != "paper":
            d["task"] = self.task
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        """The config of :meth:`to_dict`'s output; a field it lacks takes its default (but
        ``actor_init_damping`` 0 and ``critic_history`` ``full``: a dict without them was written
        before the field, for networks without it), an unknown field or a bad value is a :class:`ConfigError` naming it."""
        if not isinstance(d, dict):
            raise ConfigError(f"a TrainConfig dict is expected, got {type(d).__name__}")
        d = dict(d)
        env = d.pop("env", {})
        task = task_named(d.pop("task", "paper"))
        if not isinstance(env, dict):
            raise ConfigError(f"TrainConfig.env = {env!r} is invalid: allowed a dict of "
                              f"{task.config_type.__name__} fields")
        check_known_fields("TrainConfig", cls, d)
        # A config saved before the field existed was trained without the term.
        d.setdefault("actor_init_damping", 0.0)
        d.setdefault("critic_history", "full")
        for name in ("actor_hidden", "critic_hidden"):
            if isinstance(d.get(name), list):
                d[name] = tuple(d[name])
        return cls(env=task.config_type.from_dict(env), **d)
