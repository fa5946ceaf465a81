"""The flags generated from the configs (:func:`experiments.cli.config_flags`), shared by the
command lines: every :class:`~uavjax.config.TrainConfig` and :class:`~uavjax.envs.EnvConfig` field is
a flag, with the help of its docstring entry, and follows every change of the configs."""
from __future__ import annotations

from experiments.cli import config_flags
from uavjax.config import TrainConfig
from uavjax.envs.quadrotor_config import INITIAL_STATES as QUADROTOR_STARTS
from uavjax.envs.quadrotor_config import POSITION_COSTS, REFERENCE_DISTRIBUTIONS, QuadrotorConfig
from uavjax.envs.uav_env import EnvConfig

EnvOptions = config_flags(EnvConfig, "EnvOptions")
"""Every EnvConfig field with its default (``experiments.train``)."""
TrainOptions = config_flags(TrainConfig, "TrainOptions", optional=True, exclude=("algorithm",),
                            nested={"env": EnvOptions}, suffix=" (not given: the algorithm's preset)")
"""Every TrainConfig field but the algorithm, optional, the task as ``--env.FIELD`` (``experiments.train``)."""
EnvFlags = config_flags(EnvConfig, "EnvFlags", optional=True, suffix=" (not given: unchanged)")
"""Every EnvConfig field, optional (the evaluation condition, the sweep's training task)."""
TrainFlags = config_flags(TrainConfig, "TrainFlags", optional=True, exclude=("algorithm", "episodes", "env"),
                          suffix=" (for every algorithm; not given: the sweep preset's, else the algorithm's preset)")
"""Every TrainConfig field but the algorithm, its length and its task, optional (the sweep)."""

QuadrotorFlags = config_flags(
    QuadrotorConfig, "QuadrotorFlags", optional=True,
    suffix=" (with --task quadrotor, quadrotor_randomized or quadrotor_recovery; not given: the preset's, "
    "see QuadrotorConfig)",
    choices={"initial_state": QUADROTOR_STARTS, "reference_distribution": REFERENCE_DISTRIBUTIONS,
             "position_cost": POSITION_COSTS})
"""Every QuadrotorConfig field, optional (``experiments.train --task quadrotor``)."""

__all__ = ["EnvFlags", "EnvOptions", "QuadrotorFlags", "TrainFlags", "TrainOptions"]
