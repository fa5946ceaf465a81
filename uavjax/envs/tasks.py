"""The tasks a learner can be trained on (``paper``, ``quadrotor``), and what the learning code needs
to know of each: the trainer, networks, experts and policies ask :func:`task_of` their env config, so
nothing above the env layer names an env class. A new task is one more entry of :data:`TASKS`.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable

from uavjax.envs import quadrotor as quad
from uavjax.envs.dynamics import ACTION_BOUND, ACTION_SIZE
from uavjax.envs.quadrotor_config import QuadrotorConfig
from uavjax.envs.uav_env import OBSERVATION_SIZE, EnvConfig, UAVTrackingEnv
from uavjax.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class Task:
    """What is fixed per environment family: sizes (``observation_size`` is what the critic may read,
    ``actor_observation_size`` its leading part), the action bound, ``input_scale`` (typical magnitudes
    for the networks to divide by; ``None``: the paper's frame features), the ``expert_starts`` and
    default ``expert_noise`` of expert collection, and ``can_terminate`` (an episode can crash before
    its time limit: the trainer then restarts such envs within a round)."""

    name: str
    config_type: type
    env_type: type
    action_size: int
    action_bound: float
    observation_size: Callable[[Any], int]
    actor_observation_size: Callable[[Any], int]
    input_scale: Callable[[Any], tuple[float, ...] | None]
    expert_starts: tuple[str, ...]
    expert_noise: float
    without_action_noise: Callable[[Any], Any]
    can_terminate: bool = False

    def make_env(self, config):
        return self.env_type(config)


def _quadrotor_observation_size(config: QuadrotorConfig) -> int:
    return quad.actor_observation_size(config) + (quad.PRIVILEGED_SIZE if config.privileged_observation else 0)


TASKS: dict[str, Task] = {
    "paper": Task(
        name="paper", config_type=EnvConfig, env_type=UAVTrackingEnv, action_size=ACTION_SIZE,
        action_bound=ACTION_BOUND, observation_size=lambda c: OBSERVATION_SIZE,
        actor_observation_size=lambda c: OBSERVATION_SIZE, input_scale=lambda c: None,
        expert_starts=("rest", "random_offset"), expert_noise=0.5,
        without_action_noise=lambda c: c.replace(action_noise_std=0.0)),
    "quadrotor": Task(
        name="quadrotor", config_type=QuadrotorConfig, env_type=quad.QuadrotorEnv,
        action_size=quad.ACTION_SIZE, action_bound=1.0, observation_size=_quadrotor_observation_size,
        actor_observation_size=quad.actor_observation_size, input_scale=quad.observation_scale,
        # Noise 0.4 so that the data hold Lee's answer to large errors too (0.05: clones crashed).
        expert_starts=("reference", "random"), expert_noise=0.4, without_action_noise=lambda c: c,
        can_terminate=True),
}


def task_of(config) -> Task:
    """The :class:`Task` whose config type ``config`` is (a ``ConfigError`` for anything else)."""
    for task in TASKS.values():
        if isinstance(config, task.config_type):
            return task
    raise ConfigError(f"an env config is expected ({', '.join(t.config_type.__name__ for t in TASKS.values())}),"
                      f" got {type(config).__name__}")


def task_named(name: str) -> Task:
    if name not in TASKS:
        raise ConfigError(f"task {name!r} is unknown: allowed one of {tuple(TASKS)}")
    return TASKS[name]


__all__ = ["TASKS", "Task", "task_named", "task_of"]
