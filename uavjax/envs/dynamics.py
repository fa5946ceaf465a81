"""The UAV point-mass model of Qi et al. (2025), Section 2 and Table 1 (docs/task.md §1).

State ``x = (p, v, Θ, ω)``; the action ``a = (a_lin, a_ang)`` is a commanded acceleration applied
directly (no gravity, no mass: the paper's equations). Pure functions: they jit, vmap, differentiate.
"""
from __future__ import annotations

import math
from typing import Literal

import jax
import jax.numpy as jnp
from flax import struct

ACTION_BOUND = 5.0
"""Every action element is clipped to ``[-ACTION_BOUND, ACTION_BOUND]`` before use (Table 1)."""

ATTITUDE_TILT_BOUND = math.pi / 2
"""Roll and pitch are clipped to ``[-π/2, π/2]`` (Table 1)."""

STATE_SIZE = 12
ACTION_SIZE = 6

Integrator = Literal["explicit", "semi_implicit"]
INTEGRATORS: tuple[str, ...] = ("explicit", "semi_implicit")


@struct.dataclass
class UAVState:
    """Physical state of one vehicle (last axis 3): ``position`` p (m), ``velocity`` v (m/s),
    ``attitude`` Θ = (roll, pitch, yaw) (rad; roll, pitch in ``[-π/2, π/2]``, yaw in ``[-π, π)``) and
    ``angular_velocity`` ω (rad/s, Euler-angle rates as the paper integrates them)."""

    position: jax.Array
    velocity: jax.Array
    attitude: jax.Array
    angular_velocity: jax.Array

    @classmethod
    def at_rest(cls, position: jax.Array | None = None) -> "UAVState":
        """A vehicle at rest with zero attitude, at ``position`` (default: the origin)."""
        zeros = jnp.zeros(3, jnp.float32)
        p = zeros if position is None else jnp.asarray(position, jnp.float32)
        return cls(position=p, velocity=zeros, attitude=zeros, angular_velocity=zeros)

    def as_vector(self) -> jax.Array:
        """The 12 numbers ``[p, v, Θ, ω]`` concatenated along the last axis."""
        return jnp.concatenate(
            [self.position, self.velocity, self.attitude, self.angular_velocity], axis=-1
        )

    @classmethod
    def from_vector(cls, x: jax.Array) -> "UAVState":
        """Inverse of :meth:`as_vector`."""
        return cls(x[..., 0:3], x[..., 3:6], x[..., 6:9], x[..., 9:12])


def clip_action(action: jax.Array) -> jax.Array:
    """Clip every element of a ``(..., 6)`` action to ``±ACTION_BOUND``."""
    return jnp.clip(action, -ACTION_BOUND, ACTION_BOUND)


def wrap_angle(angle: jax.Array) -> jax.Array:
    """Wrap an angle to ``[-π, π)`` as ``angle - 2π·floor((angle + π) / 2π)`` (corrected at the ends):
    ``jnp.mod`` lowers on CPU to a scalar ``fmodf`` call per element, as costly as a whole env step."""
    two_pi = 2.0 * math.pi
    wrapped = angle - two_pi * jnp.floor((angle + math.pi) * (1.0 / two_pi))
    wrapped = jnp.where(wrapped >= math.pi, wrapped - two_pi, wrapped)
    return jnp.where(wrapped < -math.pi, wrapped + two_pi, wrapped)


def constrain_attitude(attitude: jax.Array) -> jax.Array:
    """Clip roll and pitch to ``[-π/2, π/2]`` and wrap yaw (a select: a concatenation would branch)."""
    is_tilt = jnp.arange(3) < 2
    tilt = jnp.clip(attitude, -ATTITUDE_TILT_BOUND, ATTITUDE_TILT_BOUND)
    return jnp.where(is_tilt, tilt, wrap_angle(attitude))


def step(
    state: UAVState,
    action: jax.Array,
    dt: float | jax.Array,
    integrator: Integrator = "explicit",
    external_acceleration: jax.Array | None = None,
) -> UAVState:
    """Advance by ``dt`` s (docs/task.md §1), then clip roll/pitch and wrap yaw. ``explicit`` (the paper's)
    moves ``p``, ``Θ`` with the old velocities, so an action first moves the position two steps on;
    ``semi_implicit`` with the new. ``external_acceleration`` (m/s²) is added after the ±5 clip."""
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    a = clip_action(action)
    a_lin, a_ang = a[..., :3], a[..., 3:]
    if external_acceleration is not None:
        a_lin = a_lin + external_acceleration
    velocity = state.velocity + a_lin * dt
    angular_velocity = state.angular_velocity + a_ang * dt
    if integrator == "explicit":
        position = state.position + state.velocity * dt
        attitude = state.attitude + state.angular_velocity * dt
    else:
        position = state.position + velocity * dt
        attitude = state.attitude + angular_velocity * dt
    return UAVState(
        position=position,
        velocity=velocity,
        attitude=constrain_attitude(attitude),
        angular_velocity=angular_velocity,
    )
