"""Lee's geometric SE(3) tracking controller for the quadrotor task as a jittable ``(init, apply)`` policy.

The law of Lee, Leok & McClamroch (CDC 2010) in the form of the Crazyflie firmware's ``controller_lee.c``
with its integrals (sums of ``e·dt``), on the observation's errors and the *nominal* ``m``, ``J``::

    F   = m (a + g e₃ - k_p ⊙ e_p - k_v ⊙ e_v - k_ip ⊙ ∫e_p),   T = F · R e₃
    b₃ = F/|F|,  b₂ = b₃ × e₁ / |b₃ × e₁|,  b₁ = b₂ × b₃,  R_d = [b₁ b₂ b₃]   (yaw 0)
    e_R = ½ (R_dᵀ R - Rᵀ R_d)^∨,   h = m/T (j - (b₃·j) b₃),   ω_d = (-h·b₂, h·b₁, 0),   ω_r = Rᵀ R_d ω_d
    M   = -k_R ⊙ e_R - k_ω ⊙ (ω - ω_r) - k_iR ⊙ ∫e_R + ω × J ω
    f   = clip(A⁻¹ [T, M], 0, f_max),   u = 2 f / f_max - 1

It ignores the motor lag and clips saturated motors apart, weaknesses a learned policy can exploit;
``"observation"`` mode fits ``a``, ``j`` to the preview offsets (``Δ(τ) ≈ v τ + a τ²/2 + j τ³/6 + …``).
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from uavjax.envs import quadrotor_dynamics as qd
from uavjax.envs import quadrotor_references as qref
from uavjax.envs.quadrotor import observation_layout
from uavjax.envs.quadrotor_config import QuadrotorConfig

MODES = ("oracle", "observation")


@struct.dataclass
class LeeGains:
    """Gains of :func:`lee_controller`, each ``(3,)`` float32: ``kp`` (1/s²), ``kv`` (1/s), ``kip`` (1/s³),
    all times the nominal mass; ``kr`` (N m/rad), ``kw`` (N m s/rad), ``kir`` (N m/(rad s)). A pytree."""

    kp: jax.Array
    kv: jax.Array
    kr: jax.Array
    kw: jax.Array
    kip: jax.Array
    kir: jax.Array

    @classmethod
    def create(cls, kp, kv, kr, kw, kip=0.0, kir=0.0) -> "LeeGains":
        """Gains from numbers (one per axis or one for all): ``kp, kv, kr, kw`` > 0, integrals >= 0."""
        out = {}
        for name, value in (("kp", kp), ("kv", kv), ("kr", kr), ("kw", kw), ("kip", kip),
                            ("kir", kir)):
            arr = np.broadcast_to(np.asarray(value, np.float64), (3,))
            positive = name not in ("kip", "kir")
            if not (np.all(np.isfinite(arr)) and np.all(arr > 0 if positive else arr >= 0)):
                raise ValueError(f"LeeGains.{name} = {value!r} is invalid: allowed 3 finite numbers "
                                 f"{'> 0' if positive else '>= 0'}")
            out[name] = jnp.asarray(arr, jnp.float32)
        return cls(**out)

    def as_dict(self) -> dict[str, list[float]]:
        return {k: [float(x) for x in np.asarray(getattr(self, k))] for k in GAIN_NAMES}


GAIN_NAMES = ("kp", "kv", "kr", "kw", "kip", "kir")

FIRMWARE_GAINS = LeeGains.create(kp=7.0, kv=4.0, kr=(0.007, 0.007, 0.008), kw=(0.00115, 0.00115, 0.002),
                                 kip=0.0, kir=0.03)
"""The Crazyflie firmware's ``controller_lee`` defaults (bitcraze/crazyflie-firmware, 2024)."""

TUNED_GAINS = LeeGains.create(kp=(31.5279, 31.5279, 63.1107), kv=(15.456, 15.456, 20.6598),
                              kr=(0.00769538, 0.00769538, 0.00162071),
                              kw=(0.00116449, 0.00116449, 0.000467535), kip=0.161225,
                              kir=0.00382266)
"""Lee re-tuned on the task's cost by ``python -m experiments.tune_lee`` (record in
``docs/quadrotor_lee_tuning.json``): a stiffer position loop, a softer yaw loop and small integrals."""


class LeeCarry(NamedTuple):
    """Controller memory: step ``t`` (int32, the oracle's clock), ``Σ e_p·dt`` (m s), ``Σ e_R·dt`` (rad s)."""

    step: jax.Array
    position_integral: jax.Array
    attitude_integral: jax.Array


def preview_fit(times: tuple[float, ...]) -> np.ndarray:
    """``(2, K)`` least-squares map from one axis's preview offsets to the acceleration and jerk."""
    tau = np.asarray(times, np.float64)
    if len(tau) < 3:
        raise ValueError(f"the observation mode needs at least 3 preview times, got {len(tau)}")
    order = min(len(tau), 4)
    basis = np.stack([tau**n / math.factorial(n) for n in range(1, order + 1)], axis=1)
    return np.linalg.pinv(basis)[1:3]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def lee_law(e_p, e_v, rotation, omega, accel, jerk, gains: LeeGains, config: QuadrotorConfig,
            position_integral=(0.0, 0.0, 0.0), attitude_integral=(0.0, 0.0, 0.0)):
    """Lee's law on one observation's quantities (R row-major): motor commands ``u`` (4,) and ``e_R``."""
    m, g = config.mass, config.gravity
    jx, jy, jz = config.inertia
    f = [m * (accel[i] + (g if i == 2 else 0.0) - gains.kp[i] * e_p[i] - gains.kv[i] * e_v[i]
              - gains.kip[i] * position_integral[i]) for i in range(3)]
    r = [rotation[3 * i:3 * i + 3] for i in range(3)]            # rows of R
    b3_body = (r[0][2], r[1][2], r[2][2])                      # R e₃
    thrust = _dot(f, b3_body)
    norm_f = jnp.sqrt(_dot(f, f))
    z = [x / norm_f for x in f]
    y = _cross(z, (1.0, 0.0, 0.0))
    norm_y = jnp.sqrt(_dot(y, y))
    y = [c / norm_y for c in y]
    x = _cross(y, z)
    rd = [[x[i], y[i], z[i]] for i in range(3)]                  # R_d row-major
    e_mat = [[sum(rd[i][a] * r[i][b] for i in range(3)) for b in range(3)] for a in range(3)]  # E = R_dᵀ R
    e_r = (0.5 * (e_mat[2][1] - e_mat[1][2]), 0.5 * (e_mat[0][2] - e_mat[2][0]),  # ½ vee(E - Eᵀ)
           0.5 * (e_mat[1][0] - e_mat[0][1]))
    zj = _dot(z, jerk)
    h = [m / thrust * (jerk[i] - zj * z[i]) for i in range(3)]
    omega_d = (-_dot(h, y), _dot(h, x), 0.0)
    omega_r = [sum(e_mat[a][b] * omega_d[a] for a in range(3)) for b in range(3)]  # Eᵀ ω_d
    jw = (jx * omega[0], jy * omega[1], jz * omega[2])
    gyro = _cross(omega, jw)
    moment = [-gains.kr[i] * e_r[i] - gains.kw[i] * (omega[i] - omega_r[i])
              - gains.kir[i] * attitude_integral[i] + gyro[i] for i in range(3)]
    mixer = qd.mixer_matrix(config.arm, config.torque_ratio)
    wrench = (thrust, moment[0], moment[1], moment[2])
    motor = [sum(float(mixer[i, k]) * wrench[k] for k in range(4)) for i in range(qd.NUM_MOTORS)]
    u = [2.0 * jnp.clip(fi, 0.0, config.max_thrust) / config.max_thrust - 1.0 for fi in motor]
    return jnp.stack(u).astype(jnp.float32), jnp.stack(e_r)


def lee_controller(config: QuadrotorConfig | Any, mode: str = "oracle", gains: LeeGains | None = None,
                   *, reference: qref.Harmonic | None = None):
    """Lee's controller for ``config``'s task as ``(init, apply)``; ``gains`` default to the firmware's."""
    config = getattr(config, "config", config)
    if not isinstance(config, QuadrotorConfig):
        raise TypeError(f"expected a QuadrotorConfig or a quadrotor env, got {type(config).__name__}")
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if reference is not None and mode != "oracle":
        raise ValueError("reference is only used by mode='oracle'")
    if mode == "oracle" and reference is None and config.reference_distribution != "none":
        raise ValueError("the oracle needs the episode's reference when references are drawn per "
                         "episode: pass reference=state.info['reference'] or use mode='observation'")
    gains = FIRMWARE_GAINS if gains is None else gains
    layout = observation_layout(config)
    fit = preview_fit(config.preview_times) if mode == "observation" else None
    ref = config.reference_coefficients() if reference is None else reference
    dt = config.dt

    def init(first_obs: jax.Array) -> LeeCarry:
        del first_obs
        zeros = jnp.zeros(3, jnp.float32)
        return LeeCarry(step=jnp.int32(0), position_integral=zeros, attitude_integral=zeros)

    def apply(carry: LeeCarry, obs: jax.Array) -> tuple[jax.Array, LeeCarry]:
        obs = jnp.asarray(obs, jnp.float32)
        e_p, e_v = obs[layout["position_error"]], obs[layout["velocity_error"]]
        rotation, omega = obs[layout["rotation"]], obs[layout["body_rate"]]
        if mode == "oracle":
            target = qref.evaluate(ref, carry.step.astype(jnp.float32) * dt)
            accel, jerk = target.acceleration, target.jerk
        else:
            offsets = obs[layout["preview"]].reshape(-1, 3)          # (K, 3)
            accel, jerk = jnp.asarray(fit, jnp.float32) @ offsets
        u, e_r = lee_law(e_p, e_v, rotation, omega, accel, jerk, gains, config,
                         carry.position_integral, carry.attitude_integral)
        return u, LeeCarry(step=carry.step + 1,
                           position_integral=carry.position_integral + dt * e_p,
                           attitude_integral=carry.attitude_integral + dt * e_r)

    return init, apply


__all__ = ["FIRMWARE_GAINS", "GAIN_NAMES", "LeeCarry", "LeeGains", "MODES", "TUNED_GAINS", "lee_controller",
           "lee_law", "preview_fit"]
