"""The paper's tracking task as a brax ``Env`` (docs/task.md §1–2), one vehicle per instance; the
frozen config is static for ``jit``, so changing it compiles a new program.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State

from uavjax.envs import disturbances, dynamics
from uavjax.envs import reference_distribution as ref_dist
from uavjax.envs.dynamics import ACTION_SIZE, INTEGRATORS, UAVState
from uavjax.envs.references import REFERENCES, get_reference
from uavjax.errors import ConfigError
from uavjax.validation import (PARAMETER_PAIRS, check_known_fields, checker, is_finite_number, is_integer,
                               parameter_pairs)

OBSERVATION_SIZE = 15
"""``[p, v, Θ, ω, p_ref]``: 3 numbers each (docs/task.md §2)."""

OBSERVATION_LAYOUT: dict[str, slice] = {
    "position": slice(0, 3),
    "velocity": slice(3, 6),
    "attitude": slice(6, 9),
    "angular_velocity": slice(9, 12),
    "target_position": slice(12, 15),
}

INITIAL_STATES: tuple[str, ...] = ("rest", "random_offset")


_check = checker("EnvConfig")


def compute_once(x: jax.Array) -> jax.Array:
    """``x`` itself (bit for bit where finite) in one buffer that all consumers read: XLA's CPU fusion
    re-derives cheap chains in each consumer but never a division, and ``1 + 0·x`` is not folded."""
    return x / (1 + 0 * x)


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Everything that defines one tracking task (docs/task.md §2, §5), validated at construction.

    Attributes (each entry is also the help of its command-line flag):
      dt: step length, s (paper 0.1; Experiment 4: 0.05).
      episode_steps: N, steps per episode (a time limit; paper 200).
      trajectory: a registered reference family (``uavjax.envs.references.REFERENCES``).
      trajectory_params: overrides of that family's parameters.
      reward_scale: λ in ``r_t = -λ · mean_i |p_{t+1,i} - p_ref,i|``.
      action_noise_std: σ of the Gaussian added per step and element to the action before the ±5 clip.
      integrator: ``"explicit"`` (the paper's equations) or ``"semi_implicit"`` (docs/task.md §1).
      initial_state: ``"rest"`` or ``"random_offset"`` (position and velocity uniform in a box).
      initial_position_range, initial_velocity_range: half-widths of that box, m and m/s per axis.
      reference_distribution: ``"none"`` or ``"train"`` (each reset draws the reference; needs
        ``trajectory="mixture"``).
      observation_noise_std: std of the Gaussian on the observation (one or 15); state, reward exact.
      wind_acceleration: constant external acceleration ``(x, y, z)``, m/s², after the ±5 clip.
      wind_gust_amplitude, wind_gust_frequency: gusts ``Σ_k A_k sin(2π f_k t + φ_ik)`` per linear axis
        (m/s², Hz; phases drawn per episode).
      action_delay_steps: n; the executed action is the one commanded n steps earlier (zeros before).
      action_gain, action_gain_range: executed = ``g ⊙`` commanded, ``g = g₀ + U[-r, r]`` per episode.
    """

    dt: float = 0.1
    episode_steps: int = 200
    trajectory: str = "spiral"
    trajectory_params: Any = ()
    reward_scale: float = 0.1
    action_noise_std: float = 0.0
    integrator: str = "explicit"
    initial_state: str = "rest"
    initial_position_range: float = 1.0
    initial_velocity_range: float = 0.5
    reference_distribution: str = "none"
    observation_noise_std: float | tuple[float, ...] = 0.0
    wind_acceleration: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wind_gust_amplitude: tuple[float, ...] = ()
    wind_gust_frequency: tuple[float, ...] = ()
    action_delay_steps: int = 0
    action_gain: float | tuple[float, ...] = 1.0
    action_gain_range: float = 0.0

    def __post_init__(self):
        params = parameter_pairs(self.trajectory_params)
        _check(params is not None, "trajectory_params", self.trajectory_params, PARAMETER_PAIRS)
        object.__setattr__(self, "trajectory_params", params)
        for name in ("dt", "reward_scale", "action_noise_std", "initial_position_range",
                     "initial_velocity_range"):
            value = getattr(self, name)
            _check(is_finite_number(value), name, value, "a finite number")
            object.__setattr__(self, name, float(value))
        _check(self.dt > 0, "dt", self.dt, "dt > 0 (seconds)")
        _check(is_integer(self.episode_steps, 1), "episode_steps", self.episode_steps, "an integer >= 1")
        _check(self.reward_scale > 0, "reward_scale", self.reward_scale, "reward_scale > 0")
        _check(self.action_noise_std >= 0, "action_noise_std", self.action_noise_std, ">= 0")
        _check(self.integrator in INTEGRATORS, "integrator", self.integrator, f"one of {INTEGRATORS}")
        _check(self.initial_state in INITIAL_STATES, "initial_state", self.initial_state,
               f"one of {INITIAL_STATES}")
        _check(self.initial_position_range >= 0, "initial_position_range",
               self.initial_position_range, ">= 0")
        _check(self.initial_velocity_range >= 0, "initial_velocity_range",
               self.initial_velocity_range, ">= 0")
        _check(isinstance(self.trajectory, str) and self.trajectory in REFERENCES, "trajectory",
               self.trajectory, f"a registered reference family (unknown trajectory "
               f"{self.trajectory!r}; known trajectories: {sorted(REFERENCES)})")
        try:
            get_reference(self.trajectory).params(dict(self.trajectory_params))
        except ValueError as e:  # an unknown parameter name: the message lists the known ones
            _check(False, "trajectory_params", dict(self.trajectory_params), f"the parameters of "
                   f"{self.trajectory!r} only ({e})")
        _check(self.reference_distribution in ref_dist.REFERENCE_DISTRIBUTIONS, "reference_distribution",
               self.reference_distribution, f"one of {ref_dist.REFERENCE_DISTRIBUTIONS}")
        _check(self.reference_distribution == "none" or self.trajectory == "mixture",
               "reference_distribution", self.reference_distribution,
               "'none' unless trajectory = 'mixture' (the family is drawn per episode)")
        disturbances.validate(self, _check)

    def without_disturbances(self) -> "EnvConfig":
        """This task with every disturbance off (action noise included)."""
        defaults = EnvConfig()
        return self.replace(**{name: getattr(defaults, name) for name in DISTURBANCE_FIELDS})

    def evaluation_config(self) -> "EnvConfig":
        """The deterministic evaluation task: from rest, no disturbance, the fixed reference."""
        return self.without_disturbances().replace(initial_state="rest", reference_distribution="none")

    @property
    def duration(self) -> float:
        """Episode length in s, ``episode_steps · dt``."""
        return self.episode_steps * self.dt

    def replace(self, **overrides: Any) -> "EnvConfig":
        """A copy with ``overrides``; an unknown field name is an error listing the known ones."""
        check_known_fields("EnvConfig", EnvConfig, overrides)
        return dataclasses.replace(self, **overrides)

    def to_dict(self) -> dict:
        """The fields as JSON data (tuples as lists, ``trajectory_params`` a mapping)."""
        d = dataclasses.asdict(self)
        d["trajectory_params"] = dict(self.trajectory_params)
        return {k: _lists(v) for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "EnvConfig":
        """The config of a :meth:`to_dict` output (missing fields default; bad ones: ``ConfigError``)."""
        if not isinstance(d, Mapping):
            raise ConfigError(f"an EnvConfig dict is expected, got {type(d).__name__}")
        check_known_fields("EnvConfig", cls, d)
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def _lists(value: Any) -> Any:
    return [_lists(v) for v in value] if isinstance(value, (tuple, list)) else value


DISTURBANCE_FIELDS: tuple[str, ...] = (
    "action_noise_std", "observation_noise_std", "wind_acceleration", "wind_gust_amplitude",
    "wind_gust_frequency", "action_delay_steps", "action_gain", "action_gain_range")
"""The :class:`EnvConfig` fields of the disturbances (:mod:`uavjax.envs.disturbances`)."""


class UAVTrackingEnv(Env):
    """Trajectory tracking with the paper's UAV model, in brax's ``Env`` API.

    ``obs`` at step t is ``[p_t, v_t, Θ_t, ω_t, p_ref(t·dt)]``, the reward of t → t+1
    ``-λ · mean_i |p_{t+1,i} - p_ref,i((t+1)·dt)|``; ``done`` after ``episode_steps`` is a time limit
    (``info["truncation"]``). NaN/inf action elements become 0, flagged in ``info["nonfinite_action"]``.
    """

    def __init__(self, config: EnvConfig | None = None, **overrides: Any):
        config = EnvConfig() if config is None else config
        self.config = config.replace(**overrides) if overrides else config
        self.reference = get_reference(self.config.trajectory)

    @property
    def observation_size(self) -> int:
        return OBSERVATION_SIZE

    @property
    def action_size(self) -> int:
        return ACTION_SIZE

    @property
    def backend(self) -> str:
        return "uavjax"

    def reset(self, rng: jax.Array) -> State:
        """Start an episode at step 0 from the configured initial-state distribution."""
        if self.config.reference_distribution == "train":
            rng, reference_key = jax.random.split(rng)
            params = ref_dist.sample_training_params(reference_key)
        else:
            params = {k: jnp.float32(v) for k, v in
                      self.reference.params(dict(self.config.trajectory_params)).items()}
        init_key, noise_key = jax.random.split(rng)
        physical = self.initial_state(init_key)
        return self.reset_to(physical, params, noise_key)

    def reset_to(self, physical: UAVState, reference_params: Mapping[str, jax.Array],
                 rng: jax.Array) -> State:
        """Start an episode at step 0 from a given state and reference parameters."""
        ref = self.reference.fn(jnp.float32(0.0), **reference_params)
        zero = jnp.float32(0.0)
        extra = {}
        if disturbances.needs_episode_state(self.config):
            rng, episode_key = jax.random.split(rng)
            extra["disturbance"] = disturbances.reset(self.config, episode_key)
        obs = self._observation(physical, ref.position)
        if disturbances.observation_noise_on(self.config):
            rng, obs_key = jax.random.split(rng)
            obs = disturbances.observe(self.config, obs, obs_key)
        info = {
            "target_position": ref.position,
            "target_velocity": ref.velocity,
            "step": jnp.int32(0),
            "rng": rng,
            "truncation": zero,
            "nonfinite_action": zero,
            "reference_params": dict(reference_params),
            **extra,
        }
        return State(
            pipeline_state=physical,
            obs=obs,
            reward=zero,
            done=zero,
            metrics={"position_error": zero},
            info=info,
        )

    def step(self, state: State, action: jax.Array) -> State:
        """Apply ``action`` (shape (6,), float) for one step of ``dt``."""
        action = jnp.asarray(action)
        if action.shape != (ACTION_SIZE,):
            raise ValueError(
                f"action must have shape ({ACTION_SIZE},) for one environment "
                f"(vmap over a batch), got shape {action.shape}"
            )
        if not jnp.issubdtype(action.dtype, jnp.floating):
            raise TypeError(f"action must be a floating-point array of shape ({ACTION_SIZE},), "
                            f"got dtype {action.dtype}")
        action = action.astype(jnp.float32)
        finite = jnp.isfinite(action)
        action = jnp.where(finite, action, 0.0)
        rng = state.info["rng"]
        extra = {}
        if disturbances.needs_episode_state(self.config):
            action, extra["disturbance"] = disturbances.actuate(
                self.config, state.info["disturbance"], action)
        if self.config.action_noise_std > 0:
            rng, noise_key = jax.random.split(rng)
            noise = self.config.action_noise_std * jax.random.normal(noise_key, (ACTION_SIZE,))
            action = action + noise
        wind = (disturbances.wind(self.config, state.info.get("disturbance"), state.info["step"])
                if disturbances.wind_on(self.config) else None)
        physical = dynamics.step(state.pipeline_state, action, self.config.dt, self.config.integrator,
                                 external_acceleration=wind)
        next_step = state.info["step"] + 1
        ref = self.reference.fn(next_step.astype(jnp.float32) * self.config.dt,
                                **state.info["reference_params"])
        # Each into one buffer (see compute_once): otherwise every kernel of the step re-derives them.
        physical = jax.tree.map(compute_once, physical)
        ref = ref._replace(position=compute_once(ref.position))
        # Written out: jnp.mean is a reduction, which XLA's CPU backend runs as a separate, slow kernel.
        abs_error = jnp.abs(physical.position - ref.position)
        error = (abs_error[0] + abs_error[1] + abs_error[2]) / 3
        done = (next_step >= self.config.episode_steps).astype(jnp.float32)
        obs = self._observation(physical, ref.position)
        if disturbances.observation_noise_on(self.config):
            rng, obs_key = jax.random.split(rng)
            obs = disturbances.observe(self.config, obs, obs_key)
        info = {
            **state.info,
            "target_position": ref.position,
            "target_velocity": ref.velocity,
            "step": next_step,
            "rng": rng,
            "truncation": done,
            "nonfinite_action": 1.0 - jnp.all(finite).astype(jnp.float32),
            **extra,
        }
        return state.replace(
            pipeline_state=physical,
            obs=obs,
            reward=-self.config.reward_scale * error,
            done=done,
            metrics={"position_error": error},
            info=info,
        )

    def initial_state(self, rng: jax.Array) -> UAVState:
        """Draw a start from the configured distribution (deterministic for ``"rest"``)."""
        if self.config.initial_state == "rest":
            return UAVState.at_rest()
        p_key, v_key = jax.random.split(rng)
        p = jax.random.uniform(p_key, (3,), minval=-1.0, maxval=1.0) * self.config.initial_position_range
        v = jax.random.uniform(v_key, (3,), minval=-1.0, maxval=1.0) * self.config.initial_velocity_range
        zeros = jnp.zeros(3, jnp.float32)
        return UAVState(position=p, velocity=v, attitude=zeros, angular_velocity=zeros)

    @staticmethod
    def _observation(physical: UAVState, target_position: jax.Array) -> jax.Array:
        return jnp.concatenate([physical.as_vector(), target_position], axis=-1)


ENV_PRESETS: dict[str, EnvConfig] = {"paper": EnvConfig()}


def make_env(name: str = "paper", **overrides: Any) -> UAVTrackingEnv:
    """The environment preset ``name`` with config fields overridden, e.g. ``make_env("paper", dt=0.05)``."""
    if name not in ENV_PRESETS:
        raise ValueError(f"unknown environment {name!r}; known environments: {sorted(ENV_PRESETS)}")
    return UAVTrackingEnv(ENV_PRESETS[name].replace(**overrides))
