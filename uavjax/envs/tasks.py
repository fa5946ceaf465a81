"""The tasks a learner can be trained on, and what the learning code needs to know of each.

A *task* is an environment family with its config type: ``paper`` (the paper's double integrator,
:class:`~uavjax.envs.uav_env.EnvConfig`) and ``quadrotor`` (the rigid-body quadrotor,
:class:`~uavjax.envs.quadrotor_config.QuadrotorConfig`). The trainer, the networks, the experts and
the saved policies ask the :class:`Task` of their env config (:func:`task_of`) for the sizes, the
action bound and the input scaling, so that nothing above the env layer names an env class. A new
task is one more entry of :data:`TASKS`.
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
    """What is fixed per environment family.

    Attributes:
      name: the task's name (``TrainConfig.to_dict`` stores it beside a non-paper env).
      config_type, env_type: the config class and the brax ``Env`` built from it.
      action_size, action_bound: actions are ``action_size`` numbers in ``[-bound, bound]``.
      observation_size, actor_observation_size: ``config -> int``: the stored observation (what the
        critic may read) and its leading part an actor reads.
      input_scale: ``config -> tuple | None``: per-element typical magnitudes of the actor's
        observation for the networks to divide by; ``None``: the paper's frame features
        (:func:`uavjax.networks.frame_features`).
      expert_starts: ``initial_state`` values expert episodes are collected from, in equal shares.
      expert_noise: the default std of the Gaussian execution noise of expert collection (action units).
      without_action_noise: ``config -> config`` with the env's own action noise off (expert collection).
      can_terminate: whether an episode can end before its time limit (a crash: ``done`` with
        ``info["truncation"] = 0``); the trainer then restarts such envs within a round and
        evaluations hold the state after the end.
    """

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
        # On the reference, and perturbed around it (the states a slightly wrong student visits);
        # noise 0.4 so that the data holds Lee's answer to large errors too (with 0.05 the clone
        # crashed on 28 of 64 randomised agile figure-8s, with 0.4 on none: docs/quadrotor.md).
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
