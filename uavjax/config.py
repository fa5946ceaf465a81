"""The one training configuration: concrete values, validated when it is built.

:mod:`uavjax.presets` holds the values each algorithm trains with per task (one TOML file each);
``TrainConfig()`` is TD3 on the paper's task. The sweepable fields are gathered by
:meth:`TrainConfig.hyperparams` into an array pytree, so ``jax.vmap`` runs several values in one program.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax.numpy as jnp
from flax import struct

from uavjax.envs.tasks import TASKS, task_named, task_of
from uavjax.envs.uav_env import EnvConfig
from uavjax.errors import ConfigError
from uavjax.validation import check_known_fields, fail, is_finite_number, is_integer, is_number


@dataclasses.dataclass(frozen=True)
class AlgorithmTraits:
    """What an algorithm name switches: the actor, the Phase-1 cloning, the critics, the delay."""

    lstm_actor: bool
    behaviour_cloning: bool
    num_critics: int
    fixed_policy_delay: int | None = None
    """``None``: ``TrainConfig.policy_delay``; DDPG updates its actor after every critic update."""
    target_smoothing: bool = True


ALGORITHM_TRAITS: dict[str, AlgorithmTraits] = {
    "ddpg": AlgorithmTraits(False, False, 1, fixed_policy_delay=1, target_smoothing=False),
    "td3": AlgorithmTraits(False, False, 2),
    "td3_lstm": AlgorithmTraits(True, False, 2),
    "td3_bc": AlgorithmTraits(False, True, 2),
    "td3_lstm_bc": AlgorithmTraits(True, True, 2),
}
ALGORITHMS: tuple[str, ...] = tuple(ALGORITHM_TRAITS)
CRITIC_INPUTS: tuple[str, ...] = ("own", "actor_features")
CRITIC_HISTORIES: tuple[str, ...] = ("full", "target")
BC_REGULARISATIONS: tuple[str, ...] = ("none", "weighted", "td3bc", "qfilter")
TARGET_UPDATES: tuple[str, ...] = ("with_actor", "every_update")
LEGACY_VALUES: dict[str, dict[Any, Any]] = {"bc_regularisation": {"paper": "weighted"}}
"""Values of configs saved by earlier versions, mapped to today's names by :meth:`TrainConfig.from_dict`."""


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

    A run has ``episodes // num_envs`` rounds; a round steps ``num_envs`` episodes of
    ``env.episode_steps`` lockstep steps side by side, each step followed by ``updates_per_step``
    gradient updates once ``warmup_steps`` steps are collected. Noise scales are in action units.

    Attributes:
      algorithm: one of ``ALGORITHMS`` (:data:`ALGORITHM_TRAITS` says what each switches).
      env: the training environment, an env config of a task (:mod:`uavjax.envs.tasks`).
      window: k, observations per actor input (1 for MLP actors).
      episodes: training episodes per seed (a multiple of ``num_envs``).
      num_envs: environments stepped in parallel.
      updates_per_step: gradient updates after each lockstep step of all envs.
      batch_size: transitions per gradient update.
      buffer_steps: replay capacity in lockstep steps (× ``num_envs`` transitions).
      warmup_steps: lockstep steps collected before the first update.
      policy_delay: critic updates per actor (and target) update (DDPG: always 1).
      actor_freeze_steps: steps after the warm-up in which only the critics learn, so the actor's
        first gradients come from a critic that has seen data.
      random_warmup: act uniformly at random during the warm-up instead of with the policy plus noise.
      actor_hidden, critic_hidden, lstm_size: network sizes.
      critic_input: for LSTM agents, ``own`` (the critic encodes the window) or ``actor_features``
        (the actor's LSTM state ``h_t``, held fixed in the critic loss).
      bc_steps: Phase-1 behaviour-cloning updates (BC agents), batch ``bc_batch_size``.
      bc_regularisation: online actor loss: ``none`` (``-Q``), ``weighted``
        (``λ_bc·L_BC - (1-λ_bc)·Q``), ``td3bc`` (``L_BC - α·Q/mean|Q|``) or ``qfilter`` (``td3bc``
        with the BC term only where the critic rates the expert's action above the actor's).
      n_step: steps of the TD target ``y = Σ_{i<n} γ^i r_{t+i} + γ^n · min Q'(s_{t+n}, a')``.
      bootstrap_truncation: bootstrap through time-limit ends instead of the ``(1 - d)`` form.
      chunk_rounds: rounds per compiled chunk at most (the largest divisor of the rounds not above it).
      target_update: ``with_actor`` (target critics move with the delayed actor update) or
        ``every_update`` (after every critic update; the target actor with the actor).
      critic_value_scale: ``c > 0``: the critics fit ``h(Q / c)``, R2D2's
        ``h(x) = sign(x)(sqrt(|x| + 1) - 1) + 1e-3·x``; 0: plain Q.
      actor_init_scale: scale of the actor's last-layer initial weights (0: zero action at start).
      actor_init_damping: ``c > 0``: a learnable velocity feedback started at ``a_lin ≈ -c·v``
        (paper task only); 0: none.
      critic_history: what an ``own`` critic reads of a window's older frames: ``full``, or ``target``
        (of each older frame only the target's part, so it cannot read the previous action).
      actor_lr_ramp_steps: after the freeze the actor's rate rises linearly from 0 over these steps.
      actor_lr_final_fraction: then falls linearly to this fraction of ``actor_lr`` at the last step.
      exploring_start_velocity: > 0: training episodes start from random offsets with velocities
        uniform in ± this (m/s; paper task only); evaluation always starts at rest.
      exploration_noise_min: each env draws its noise std uniformly in
        ``[exploration_noise_min, exploration_noise]`` every round (equal: one constant std).
      actor_lr … td3bc_alpha: the :class:`Hyperparams`.
    """

    algorithm: str = "td3"
    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    window: int = 1
    episodes: int = 6400
    num_envs: int = 32
    updates_per_step: int = 1
    batch_size: int = 256
    buffer_steps: int = 2000
    warmup_steps: int = 200
    policy_delay: int = 2
    actor_freeze_steps: int = 1000
    random_warmup: bool = False
    actor_hidden: tuple[int, ...] = (64, 64)
    critic_hidden: tuple[int, ...] = (64, 64)
    lstm_size: int = 32
    critic_input: str = "own"
    bc_steps: int = 2000
    bc_batch_size: int = 256
    bc_regularisation: str = "none"
    n_step: int = 1
    bootstrap_truncation: bool = True
    chunk_rounds: int = 1
    target_update: str = "every_update"
    critic_value_scale: float = 0.01
    actor_init_scale: float = 0.0
    actor_init_damping: float = 0.3
    critic_history: str = "full"
    actor_lr_ramp_steps: int = 6000
    actor_lr_final_fraction: float = 0.1
    exploring_start_velocity: float = 2.0
    actor_lr: float = 1e-4
    critic_lr: float = 1e-3
    bc_lr: float = 1e-3
    gamma: float = 0.95
    tau: float = 0.1
    exploration_noise: float = 1.0
    exploration_noise_min: float = 0.1
    target_noise: float = 0.1
    target_noise_clip: float = 0.25
    bc_weight: float = 0.5
    td3bc_alpha: float = 2.5

    def __post_init__(self):
        owner = "TrainConfig"
        if self.algorithm not in ALGORITHMS:
            fail(owner, "algorithm", self.algorithm, f"one of {ALGORITHMS}")
        try:
            task = task_of(self.env)
        except ConfigError:
            fail(owner, "env", self.env, f"an env config of a task ({', '.join(t.config_type.__name__ for t in TASKS.values())})")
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

    @property
    def traits(self) -> AlgorithmTraits:
        return ALGORITHM_TRAITS[self.algorithm]

    @property
    def uses_lstm(self) -> bool:
        return self.traits.lstm_actor

    @property
    def uses_bc(self) -> bool:
        return self.traits.behaviour_cloning

    @property
    def num_critics(self) -> int:
        return self.traits.num_critics

    @property
    def effective_policy_delay(self) -> int:
        return self.traits.fixed_policy_delay or self.policy_delay

    @property
    def per_env_noise(self) -> bool:
        """Each env draws its exploration-noise std per round (FastTD3's mixed noise scales)."""
        return self.exploration_noise_min < self.exploration_noise

    @property
    def task(self) -> str:
        """The name of the task ``env`` belongs to (:data:`uavjax.envs.tasks.TASKS`)."""
        return task_of(self.env).name

    def training_env(self):
        """``env``, started from random offsets with velocities in ``±exploring_start_velocity``
        when that is positive."""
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
        """The sweepable fields as float32 arrays (no target smoothing where the algorithm has none)."""
        target_noise = self.target_noise if self.traits.target_smoothing else 0.0
        f = lambda v: jnp.float32(v)  # noqa: E731
        return Hyperparams(
            actor_lr=f(self.actor_lr), critic_lr=f(self.critic_lr), bc_lr=f(self.bc_lr),
            gamma=f(self.gamma), tau=f(self.tau), exploration_noise=f(self.exploration_noise),
            exploration_noise_min=f(self.exploration_noise_min),
            target_noise=f(target_noise), target_noise_clip=f(self.target_noise_clip),
            bc_weight=f(self.bc_weight), td3bc_alpha=f(self.td3bc_alpha),
        )

    def replace(self, **overrides: Any) -> "TrainConfig":
        """This config with some fields changed (validated again)."""
        check_known_fields("TrainConfig", TrainConfig, overrides)
        return dataclasses.replace(self, **overrides)

    def to_dict(self) -> dict:
        """The fields as JSON data; ``task`` names the env's task when it is not the paper's."""
        d = dataclasses.asdict(self)
        d["env"] = self.env.to_dict()
        if self.task != "paper":
            d["task"] = self.task
        return d

    @staticmethod
    def upgrade_dict(d: dict) -> dict:
        """A config dict of an earlier version in today's names: its ``recipe`` key (the values it
        chose are stored beside it) dropped, :data:`LEGACY_VALUES` renamed."""
        d = {k: v for k, v in d.items() if k != "recipe"}
        for name, renamed in LEGACY_VALUES.items():
            if isinstance(d.get(name), str) and d[name] in renamed:
                d[name] = renamed[d[name]]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        """The config of :meth:`to_dict`'s output, or of a config saved by an earlier version (its
        ``recipe`` key dropped, :data:`LEGACY_VALUES` renamed, the fields added since at the value
        that reproduces it); an unknown field or a bad value is a :class:`ConfigError` naming it."""
        if not isinstance(d, dict):
            raise ConfigError(f"a TrainConfig dict is expected, got {type(d).__name__}")
        d = cls.upgrade_dict(d)
        env = d.pop("env", {})
        task = task_named(d.pop("task", "paper"))
        if not isinstance(env, dict):
            raise ConfigError(f"TrainConfig.env = {env!r} is invalid: allowed a dict of "
                              f"{task.config_type.__name__} fields")
        check_known_fields("TrainConfig", cls, d)
        d.setdefault("actor_init_damping", 0.0)
        d.setdefault("critic_history", "full")
        for name in ("actor_hidden", "critic_hidden"):
            if isinstance(d.get(name), list):
                d[name] = tuple(d[name])
        return cls(env=task.config_type.from_dict(env), **d)
