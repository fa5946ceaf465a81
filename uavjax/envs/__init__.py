"""The UAV tracking environment: dynamics, references, the brax Env and its batched form."""
import contextlib
import io

# brax.envs imports mujoco's optional warp backend, which prints "Failed to import warp" if absent.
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
    make_env as _make_paper_env,
)
from uavjax.envs.quadrotor import QUADROTOR_PRESETS, QuadrotorEnv, make_quadrotor_env
from uavjax.envs.quadrotor_config import QuadrotorConfig
from uavjax.envs.wrappers import ActionWrapper, VectorEnv

register_environment("paper", UAVTrackingEnv)
register_environment("quadrotor", QuadrotorEnv)


def make_env(name: str = "paper", **overrides):
    """The preset ``name`` (``"paper"``, ``"quadrotor"``, ``"quadrotor_randomized"``,
    ``"quadrotor_recovery"``), fields overridden."""
    if name in QUADROTOR_PRESETS:
        return make_quadrotor_env(name, **overrides)
    if name not in ENV_PRESETS:
        raise ValueError(f"unknown environment {name!r}; known environments: "
                         f"{sorted([*ENV_PRESETS, *QUADROTOR_PRESETS])}")
    return _make_paper_env(name, **overrides)

__all__ = [
    "ACTION_BOUND", "ACTION_SIZE", "ActionWrapper", "ENV_PRESETS", "EnvConfig", "OBSERVATION_LAYOUT",
    "OBSERVATION_SIZE", "QUADROTOR_PRESETS", "QuadrotorConfig", "QuadrotorEnv", "REFERENCES",
    "Reference", "STATE_SIZE", "UAVState", "UAVTrackingEnv",
    "VectorEnv", "get_reference", "make_env", "register_reference",
]
