"""Rigid-body quadrotor: four lagged motor thrusts, attitude dynamics, gravity (docs/quadrotor.md).

State ``x = (p, v, q, ω, f)``: world position (m) and velocity (m/s), unit quaternion ``q = (w, x, y, z)``
(body → world), body rates ``ω`` (rad/s), motor thrusts ``f`` (N); world z up, body z along thrust::

    ṗ = v,   m v̇ = R(q) e₃ Σᵢ fᵢ - m g e₃ + d,   q̇ = ½ q ⊗ (0, ω)
    J ω̇ = M - ω × J ω,   ḟᵢ = (clip(f_cmd,ᵢ, 0, f_max,ᵢ) - fᵢ) / τ_m

X layout, motors clockwise from the front right (body x forward, y left; 1 and 3 spin CCW):
``Mx = a(-f₁ - f₂ + f₃ + f₄)``, ``My = a(-f₁ + f₂ + f₃ - f₄)``, ``Mz = κ(-f₁ + f₂ - f₃ + f₄)``
(rotor gyroscopic and drag terms left out). RK4 holds the command and ``d`` over a call.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

GRAVITY = 9.81
"""m/s² (the Crazyflie firmware's value)."""

MASS = 0.030  # kg, RotorPy crazyflie_params.py
INERTIA = (16.6e-6, 16.7e-6, 29.3e-6)  # kg m², Crazyflie firmware (Förster, ETH 2015)
ARM = 0.0325  # m per axis: crazyflow's 0.046 m to the centre over √2
MAX_THRUST = 0.15  # N per motor: thrust/weight ≈ 2.04
TORQUE_RATIO = 0.006  # m, yaw moment per newton (RLtools Crazyflie model)
MOTOR_TIME_CONSTANT = 0.07  # s, first-order motor lag (RotorPy)

NUM_MOTORS = 4
STATE_SIZE = 17
"""``p (3), v (3), q (4), ω (3), f (4)``."""

_X_SIGNS = np.array([[1, 1, 1, 1], [-1, -1, 1, 1], [-1, 1, 1, -1], [-1, 1, -1, 1]], np.float64)


def allocation_matrix(arm: float = ARM, torque_ratio: float = TORQUE_RATIO) -> np.ndarray:
    """The 4x4 X-layout allocation ``[T, Mx, My, Mz] = A f`` (float64 numpy; static)."""
    return _X_SIGNS * np.array([[1.0], [arm], [arm], [torque_ratio]])


def mixer_matrix(arm: float = ARM, torque_ratio: float = TORQUE_RATIO) -> np.ndarray:
    """``A⁻¹``: motor thrusts from ``[T, Mx, My, Mz]``. The rows of ``A`` are orthogonal, so
    ``A⁻¹ = Aᵀ diag(1/4, 1/(4a²), 1/(4a²), 1/(4κ²))``."""
    a = allocation_matrix(arm, torque_ratio)
    return a.T / np.sum(a * a, axis=1)


@struct.dataclass
class QuadParams:
    """Physical parameters of one vehicle (float32 leaves, drawable per episode): ``mass`` (kg), ``inertia``
    diag J (3,), ``max_thrust`` f_max (4,), ``motor_time_constant`` τ_m, ``arm`` a, ``torque_ratio`` κ."""

    mass: jax.Array
    inertia: jax.Array
    max_thrust: jax.Array
    motor_time_constant: jax.Array
    arm: jax.Array
    torque_ratio: jax.Array
    gravity: jax.Array

    @classmethod
    def create(cls, mass=MASS, inertia=INERTIA, max_thrust=MAX_THRUST,
               motor_time_constant=MOTOR_TIME_CONSTANT, arm=ARM, torque_ratio=TORQUE_RATIO,
               gravity=GRAVITY) -> "QuadParams":
        """Parameters from numbers (``max_thrust`` one number for all motors or four)."""
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        return cls(mass=f32(mass), inertia=jnp.broadcast_to(f32(inertia), (3,)),
                   max_thrust=jnp.broadcast_to(f32(max_thrust), (NUM_MOTORS,)),
                   motor_time_constant=f32(motor_time_constant), arm=f32(arm),
                   torque_ratio=f32(torque_ratio), gravity=f32(gravity))

    def hover_thrust(self) -> jax.Array:
        """``m g / 4``, N per motor."""
        return self.mass * self.gravity / NUM_MOTORS


VECTOR_FIELDS: dict[str, tuple[str, ...]] = {
    "position": ("px", "py", "pz"),
    "velocity": ("vx", "vy", "vz"),
    "quaternion": ("qw", "qx", "qy", "qz"),
    "body_rate": ("wx", "wy", "wz"),
    "thrust": ("f1", "f2", "f3", "f4"),
}
COMPONENTS: tuple[str, ...] = sum(VECTOR_FIELDS.values(), ())


@functools.partial(jax.tree_util.register_dataclass, data_fields=list(COMPONENTS), meta_fields=[])
@dataclasses.dataclass(frozen=True)
class QuadState:
    """Physical state of one vehicle, one leaf per scalar component (vectors assembled on access)."""

    px: jax.Array
    py: jax.Array
    pz: jax.Array
    vx: jax.Array
    vy: jax.Array
    vz: jax.Array
    qw: jax.Array
    qx: jax.Array
    qy: jax.Array
    qz: jax.Array
    wx: jax.Array
    wy: jax.Array
    wz: jax.Array
    f1: jax.Array
    f2: jax.Array
    f3: jax.Array
    f4: jax.Array

    @classmethod
    def create(cls, position, velocity, quaternion, body_rate, thrust) -> "QuadState":
        """From the five vectors (last axes 3, 3, 4, 3, 4; leading batch axes allowed)."""
        vectors = dict(position=position, velocity=velocity, quaternion=quaternion,
                       body_rate=body_rate, thrust=thrust)
        return cls(**_split(vectors))

    @classmethod
    def hover(cls, position=(0.0, 0.0, 0.0), thrust: jax.Array | float = 0.0) -> "QuadState":
        """Level and at rest at ``position`` with every motor at ``thrust`` N."""
        zeros = jnp.zeros(3, jnp.float32)
        return cls.create(position=jnp.asarray(position, jnp.float32), velocity=zeros,
                          quaternion=jnp.array([1.0, 0.0, 0.0, 0.0], jnp.float32), body_rate=zeros,
                          thrust=jnp.broadcast_to(jnp.asarray(thrust, jnp.float32), (NUM_MOTORS,)))

    def replace(self, **updates) -> "QuadState":
        """A copy with vectors (``position=…``) or components (``px=…``) replaced."""
        vectors = {k: v for k, v in updates.items() if k in VECTOR_FIELDS}
        rest = {k: v for k, v in updates.items() if k not in VECTOR_FIELDS}
        unknown = sorted(set(rest) - set(COMPONENTS))
        if unknown:
            raise ValueError(f"QuadState has no field(s) {unknown}; vectors: {list(VECTOR_FIELDS)}, "
                             f"components: {list(COMPONENTS)}")
        return dataclasses.replace(self, **_split(vectors), **rest)

    def components(self) -> tuple[jax.Array, ...]:
        """The 17 scalar components in the order of :data:`COMPONENTS`."""
        return tuple(getattr(self, k) for k in COMPONENTS)

    @classmethod
    def from_components(cls, y) -> "QuadState":
        """Inverse of :meth:`components`."""
        return cls(*y)

    position = property(lambda self: self._vector("position"))
    velocity = property(lambda self: self._vector("velocity"))
    quaternion = property(lambda self: self._vector("quaternion"))
    body_rate = property(lambda self: self._vector("body_rate"))
    thrust = property(lambda self: self._vector("thrust"))

    def _vector(self, name: str) -> jax.Array:
        return assemble(*(getattr(self, k) for k in VECTOR_FIELDS[name]))

    def as_vector(self) -> jax.Array:
        """The 17 numbers ``[p, v, q, ω, f]`` along the last axis."""
        return jnp.stack(self.components(), axis=-1)

    @classmethod
    def from_vector(cls, x: jax.Array) -> "QuadState":
        """Inverse of :meth:`as_vector`."""
        return cls(*(x[..., i] for i in range(STATE_SIZE)))


def _split(vectors: dict) -> dict:
    out = {}
    for name, value in vectors.items():
        value = jnp.asarray(value)
        size = len(VECTOR_FIELDS[name])
        if value.shape[-1:] != (size,):
            raise ValueError(f"QuadState.{name} must have a last axis of size {size}, got shape "
                             f"{value.shape}")
        out.update({k: value[..., i] for i, k in enumerate(VECTOR_FIELDS[name])})
    return out


def assemble(*components: jax.Array) -> jax.Array:
    """Stack scalar components along a new last axis by selects (``jnp.stack`` transposes the batch)."""
    parts = [jnp.asarray(c)[..., None] for c in components]
    axis = jnp.arange(len(parts))
    out = parts[-1]
    for i in range(len(parts) - 2, -1, -1):
        out = jnp.where(axis == i, parts[i], out)
    return out


def rotation_components(qw, qx, qy, qz):
    """The nine entries ``R[i][j]`` (row-major tuple) of the rotation of a unit quaternion."""
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    return (1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
            2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
            2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy))


def rotation_vector_quaternion(rv: jax.Array) -> jax.Array:
    """Unit quaternion of a rotation vector (axis·angle), exact at 0."""
    angle = jnp.linalg.norm(rv)
    half = 0.5 * angle
    # sin(θ/2)/θ, with its Taylor series near 0 (no 0/0)
    k = jnp.where(angle > 1e-4, jnp.sin(half) / jnp.maximum(angle, 1e-4), 0.5 - angle**2 / 48)
    return jnp.concatenate([jnp.cos(half)[None], k * rv])


def quaternion_product(a: jax.Array, b: jax.Array) -> jax.Array:
    """The Hamilton product ``a ⊗ b`` of two (w, x, y, z) quaternions."""
    aw, av, bw, bv = a[0], a[1:], b[0], b[1:]
    return jnp.concatenate([(aw * bw - jnp.dot(av, bv))[None], aw * bv + bw * av + jnp.cross(av, bv)])


def rotation_matrix(quaternion: jax.Array) -> jax.Array:
    """``(..., 3, 3)`` rotation (body → world) of unit quaternions ``(..., 4)`` = (w, x, y, z)."""
    q = jnp.asarray(quaternion)
    r = rotation_components(q[..., 0], q[..., 1], q[..., 2], q[..., 3])
    return jnp.stack(r, axis=-1).reshape(q.shape[:-1] + (3, 3))


def quaternion_from_rotation(r: jax.Array) -> jax.Array:
    """Unit quaternion (w ≥ 0) of rotation matrices by Shepperd's method (largest pivot: a stable sqrt)."""
    r = jnp.asarray(r, jnp.float32)
    r00, r11, r22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    trace = r00 + r11 + r22
    pivots = jnp.stack([1 + trace, 1 + 2 * r00 - trace, 1 + 2 * r11 - trace, 1 + 2 * r22 - trace], -1)
    k = jnp.argmax(pivots, axis=-1)
    s = 2 * jnp.sqrt(jnp.max(pivots, axis=-1))
    a, b = r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0]
    c = r[..., 1, 0] - r[..., 0, 1]
    d, e, f = r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0], r[..., 1, 2] + r[..., 2, 1]
    candidates = jnp.stack([
        jnp.stack([s / 4, a / s, b / s, c / s], -1),
        jnp.stack([a / s, s / 4, d / s, e / s], -1),
        jnp.stack([b / s, d / s, s / 4, f / s], -1),
        jnp.stack([c / s, e / s, f / s, s / 4], -1)], -2)
    q = jnp.take_along_axis(candidates, k[..., None, None], axis=-2)[..., 0, :]
    q = q * jnp.where(q[..., :1] < 0, -1.0, 1.0)
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def _derivative(y, f_cmd, inv_mass, inertia, inv_inertia, inv_tau, arm, kappa, gravity, force):
    """Time derivative of the state tuple ``y`` (17 scalar components), command held."""
    (px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, f1, f2, f3, f4) = y
    jx, jy, jz = inertia
    thrust = f1 + f2 + f3 + f4
    # Third column of R(q): the body z axis in the world frame.
    b3x = 2 * (qx * qz + qw * qy)
    b3y = 2 * (qy * qz - qw * qx)
    b3z = 1 - 2 * (qx * qx + qy * qy)
    ax = (thrust * b3x + force[0]) * inv_mass
    ay = (thrust * b3y + force[1]) * inv_mass
    az = (thrust * b3z + force[2]) * inv_mass - gravity
    dqw = -0.5 * (qx * wx + qy * wy + qz * wz)
    dqx = 0.5 * (qw * wx + qy * wz - qz * wy)
    dqy = 0.5 * (qw * wy + qz * wx - qx * wz)
    dqz = 0.5 * (qw * wz + qx * wy - qy * wx)
    # Pairs summed first: a pure yaw command then gives exactly zero roll and pitch moments.
    mx = arm * ((f3 + f4) - (f1 + f2))
    my = arm * ((f2 + f3) - (f1 + f4))
    mz = kappa * ((f2 + f4) - (f1 + f3))
    dwx = (mx - (jz - jy) * wy * wz) * inv_inertia[0]
    dwy = (my - (jx - jz) * wz * wx) * inv_inertia[1]
    dwz = (mz - (jy - jx) * wx * wy) * inv_inertia[2]
    df = tuple((c - f) * inv_tau for c, f in zip(f_cmd, (f1, f2, f3, f4)))
    return (vx, vy, vz, ax, ay, az, dqw, dqx, dqy, dqz, dwx, dwy, dwz) + df


def components(state: QuadState) -> tuple[jax.Array, ...]:
    """The 17 scalar components of ``state`` (each of the batch shape)."""
    return state.components()


def from_components(y) -> QuadState:
    """Inverse of :func:`components`."""
    return QuadState.from_components(y)


def step_components(y, thrust_command, params: QuadParams, dt, substeps: int = 1,
                    external_force=(0.0, 0.0, 0.0), materialize=None):
    """The step on the 17 scalar components; ``materialize`` buffers each per-vehicle constant once."""
    keep = (lambda x: x) if materialize is None else materialize
    f_max = [keep(params.max_thrust[..., i]) for i in range(NUM_MOTORS)]
    f_cmd = tuple(jnp.clip(thrust_command[i], 0.0, f_max[i]) for i in range(NUM_MOTORS))
    inertia = tuple(keep(params.inertia[..., i]) for i in range(3))
    consts = dict(inv_mass=keep(1.0 / params.mass), inertia=inertia,
                  inv_inertia=tuple(keep(1.0 / j) for j in inertia),
                  inv_tau=keep(1.0 / params.motor_time_constant), arm=params.arm,
                  kappa=params.torque_ratio, gravity=params.gravity, force=external_force)
    h = dt / substeps

    def rk4(y):
        k1 = _derivative(y, f_cmd, **consts)
        k2 = _derivative(tuple(a + 0.5 * h * b for a, b in zip(y, k1)), f_cmd, **consts)
        k3 = _derivative(tuple(a + 0.5 * h * b for a, b in zip(y, k2)), f_cmd, **consts)
        k4 = _derivative(tuple(a + h * b for a, b in zip(y, k3)), f_cmd, **consts)
        y = tuple(a + (h / 6) * (b1 + 2 * b2 + 2 * b3 + b4)
                  for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4))
        qw, qx, qy, qz = y[6:10]
        inv_norm = jax.lax.rsqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        return y[:6] + (qw * inv_norm, qx * inv_norm, qy * inv_norm, qz * inv_norm) + y[10:]

    # More than two substeps run as a loop: written out, 32 substeps took minutes to compile.
    if substeps <= 2:
        for _ in range(substeps):
            y = rk4(y)
        return y
    return jax.lax.fori_loop(0, substeps, lambda _, y: rk4(y), y)


def step(state: QuadState, thrust_command: jax.Array, params: QuadParams, dt: float,
         substeps: int = 1, external_force: jax.Array | None = None) -> QuadState:
    """Advance by ``dt`` s: ``substeps`` RK4 steps, ``thrust_command`` (4,) N clipped to ``[0, f_max]``."""
    if not (isinstance(substeps, int) and substeps >= 1):
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
    force = (0.0, 0.0, 0.0) if external_force is None else tuple(
        external_force[..., i] for i in range(3))
    command = tuple(thrust_command[..., i] for i in range(NUM_MOTORS))
    return QuadState.from_components(step_components(state.components(), command, params, dt,
                                                     substeps, force))


def angular_momentum(state: QuadState, params: QuadParams) -> jax.Array:
    """World-frame angular momentum ``R J ω`` (kg m²/s), conserved when no moment acts."""
    r = rotation_matrix(state.quaternion)
    return jnp.einsum("...ij,...j->...i", r, params.inertia * state.body_rate)


__all__ = ["ARM", "COMPONENTS", "GRAVITY", "VECTOR_FIELDS", "INERTIA", "MASS", "MAX_THRUST", "MOTOR_TIME_CONSTANT", "NUM_MOTORS",
           "QuadParams", "QuadState", "STATE_SIZE", "TORQUE_RATIO", "allocation_matrix",
           "angular_momentum", "assemble", "components", "from_components", "mixer_matrix",
           "quaternion_from_rotation", "quaternion_product", "rotation_components", "rotation_matrix",
           "rotation_vector_quaternion", "step",
           "step_components"]
