"""A Gymnasium adapter of the tracking task: numpy in, numpy out, for PyTorch RL libraries (SB3 ...).

:class:`UAVTrackingGymEnv` jits the very same :class:`~uavjax.envs.uav_env.UAVTrackingEnv`, so its
numbers are the JAX env's bit for bit; a step is one compiled call plus a host copy, so for throughput
use the JAX env in a compiled loop. Registered as ``"uavjax/UAVTracking-v0"`` (it truncates by itself).
"""
from __future__ import annotations

from typing import Any, Mapping

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from uavjax.envs.dynamics import ACTION_BOUND, ACTION_SIZE, UAVState
from uavjax.envs.uav_env import ENV_PRESETS, OBSERVATION_SIZE, EnvConfig, UAVTrackingEnv

ENV_ID = "uavjax/UAVTracking-v0"


class UAVTrackingGymEnv(gymnasium.Env):
    """The docs/task.md §1–2 tracking task as a ``gymnasium.Env`` (``config``: an :class:`EnvConfig` or
    a preset name, ``overrides`` its fields); ``terminated`` is always False, ``truncated`` True at the
    time limit. ``reset`` options: ``"initial_state"`` (12 numbers or a :class:`UAVState`) and
    ``"reference_params"``; each episode's JAX key is drawn from ``np_random`` (``episode_key``).
    """

    metadata = {"render_modes": []}

    def __init__(self, config: EnvConfig | str | None = None, render_mode: str | None = None,
                 **overrides: Any):
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r} is not supported (only None)")
        if config is None or isinstance(config, str):
            name = "paper" if config is None else config
            if name not in ENV_PRESETS:
                raise ValueError(f"unknown environment {name!r}; known: {sorted(ENV_PRESETS)}")
            config = ENV_PRESETS[name]
        self.env = UAVTrackingEnv(config, **overrides)
        self.config: EnvConfig = self.env.config
        self.render_mode = None
        self.observation_space = spaces.Box(-np.inf, np.inf, (OBSERVATION_SIZE,), np.float32)
        self.action_space = spaces.Box(-ACTION_BOUND, ACTION_BOUND, (ACTION_SIZE,), np.float32)
        with_outputs = lambda fn: lambda *args: (lambda s: (s, _outputs(s)))(fn(*args))  # noqa: E731
        self._reset = jax.jit(with_outputs(self.env.reset))
        self._reset_to = jax.jit(with_outputs(self.env.reset_to))
        self._step = jax.jit(with_outputs(self.env.step))
        self._host = None          # numpy copy of the last outputs
        self.state = None          # the brax State of the JAX env
        self.episode_key = None

    def reset(self, *, seed: int | None = None, options: Mapping[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - {"initial_state", "reference_params"})
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; known: initial_state, "
                             "reference_params")
        self.episode_key = jax.random.PRNGKey(int(self.np_random.integers(2**31)))
        if options:
            init_key, noise_key = jax.random.split(self.episode_key)
            physical = options.get("initial_state")
            if physical is None:
                physical = self.env.initial_state(init_key)
            elif not isinstance(physical, UAVState):
                vector = jnp.asarray(np.asarray(physical, np.float32).reshape(12))
                physical = UAVState.from_vector(vector)
            family_params = self.env.reference.params(
                {**dict(self.config.trajectory_params), **dict(options.get("reference_params") or {})})
            params = {k: jnp.float32(v) for k, v in family_params.items()}
            self.state, outputs = self._reset_to(physical, params, noise_key)
        else:
            self.state, outputs = self._reset(self.episode_key)
        self._host = jax.device_get(outputs)
        return self._obs(), self._info()

    def step(self, action):
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (ACTION_SIZE,):
            raise ValueError(f"action must have shape ({ACTION_SIZE},), got {action.shape}")
        self.state, outputs = self._step(self.state, action)
        self._host = host = jax.device_get(outputs)
        return self._obs(), float(host["reward"]), False, bool(host["done"]), self._info()

    def _obs(self) -> np.ndarray:
        return np.array(self._host["obs"], dtype=np.float32)

    def _info(self) -> dict:
        host = self._host
        return {
            "step": int(host["step"]),
            "position_error": float(host["position_error"]),
            "target_position": np.array(host["target_position"], np.float32),
            "target_velocity": np.array(host["target_velocity"], np.float32),
            "position": np.array(host["position"], np.float32),
            "velocity": np.array(host["velocity"], np.float32),
            "nonfinite_action": bool(host["nonfinite_action"]),
        }


def _outputs(state) -> dict:
    """What one reset/step hands to numpy, gathered in the compiled call (one transfer)."""
    return {
        "obs": state.obs,
        "reward": state.reward,
        "done": state.done,
        "step": state.info["step"],
        "position_error": state.metrics["position_error"],
        "target_position": state.info["target_position"],
        "target_velocity": state.info["target_velocity"],
        "position": state.pipeline_state.position,
        "velocity": state.pipeline_state.velocity,
        "nonfinite_action": state.info["nonfinite_action"],
    }


def make_gym_env(config: EnvConfig | str | None = None, **overrides: Any) -> UAVTrackingGymEnv:
    """:class:`UAVTrackingGymEnv` from a config or preset name plus ``make_env``-style overrides."""
    return UAVTrackingGymEnv(config, **overrides)


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="uavjax.gym:UAVTrackingGymEnv",
                       disable_env_checker=False)
