"""The UAV tracking environment: dynamics, references, the brax Env and its batched form."""
import contextlib
import io

# Importing anything of brax.envs imports the package, and with it mujoco's optional warp backend,
# which prints "Failed to import warp" on stdout when warp is absent (it is not needed here).
with contextlib.redirect_stdout(io.StringIO()):
    from brax.envs import register_environment

from uavjax.envs.dynamics import ACTION_BOUND, ACTION_SIZE, STATE_SIZE, UAVState
from uavjax.envs.references import REFERENCES, Reference, get_reference, register_reference
from uavjax.envs import reference_families  # noqa: F401  (registers circle, helix, figure8, ...)
from uavjax.envs.uav_env import (
    ENV_PRESETS,
    OBSERVATION_LAYOUT,
    OBSERVATION_SIZE,
    EnvConfig,
    UAVTrackingEnv,
    make_env,
)
from uavjax.envs.wrappers import ActionWrapper, VectorEnv

register_environment("paper", UAVTrackingEnv)

__all__ = [
    "ACTION_BOUND", "ACTION_SIZE", "ActionWrapper", "ENV_PRESETS", "EnvConfig", "OBSERVATION_LAYOUT",
    "OBSERVATION_SIZE", "REFERENCES", "Reference", "STATE_SIZE", "UAVState", "UAVTrackingEnv",
    "VectorEnv", "get_reference", "make_env", "register_reference",
]
