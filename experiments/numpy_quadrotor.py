"""An independent plain-NumPy implementation of the quadrotor tracking task.

Written from the task's equations (``uavjax/envs/quadrotor_dynamics.py`` docstring, ``docs/quadrotor.md``),
not from the JAX code, in vector-matrix form: the allocation from the rotor positions and spins
(``M = Σ rᵢ × fᵢ e₃ + Σ sᵢ κ fᵢ e₃``), ``R(q) = (w² - |u|²) I + 2 u uᵀ + 2 w [u]×``, ``q̇ = ½ Ω(ω) q``,
``ω̇ = J⁻¹(M - ω × Jω)`` with ``np.cross`` and ``np.linalg.solve``, one flat ``(B, 17)`` RK4. It checks
the JAX environment (``tests/test_quadrotor_env.py``) and is the benchmark's baseline
(``python -m experiments.bench quadrotor``). Vectorised over a leading batch axis; float64 or float32.

Only fixed (nominal) vehicles, no external force; references in the harmonic form
``p_i(t) = c_i + A_i sin(w_i t + φ_i) + d_i t`` (every quadrotor family is one).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Motor positions (x, y) over the arm offset and spin directions (+1 CW seen from above, -1 CCW):
# front right, back right, back left, front left.
ROTOR_XY = np.array([[1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0], [1.0, 1.0]])
ROTOR_SPIN = np.array([-1.0, 1.0, -1.0, 1.0])


@dataclass
class Vehicle:
    """Crazyflie 2.x defaults (see the JAX module's docstring for the sources)."""

    mass: float = 0.030
    inertia: tuple = (16.6e-6, 16.7e-6, 29.3e-6)
    arm: float = 0.0325
    max_thrust: float = 0.15
    torque_ratio: float = 0.006
    motor_time_constant: float = 0.07
    gravity: float = 9.81


_BLEND = np.polynomial.Polynomial([0, 0, 0, 0, 35.0, -84.0, 70.0, -20.0])   # s(τ) on [0, 1]


def ramp(t: np.ndarray, big_t: float):
    """``r(t)``, ``r'(t)``, ``r''(t)`` and ``ρ(t) = ∫₀ᵗ r`` of the ramp ``r = s(t/T)`` (1 after T; T = 0:
    no ramp), from NumPy's polynomial algebra."""
    t = np.asarray(t, np.float64)
    if big_t <= 0:
        return np.ones_like(t), np.zeros_like(t), np.zeros_like(t), t
    tau = np.clip(t / big_t, 0.0, 1.0)
    inside = t < big_t
    r = _BLEND(tau)
    r1 = np.where(inside, _BLEND.deriv(1)(tau) / big_t, 0.0)
    r2 = np.where(inside, _BLEND.deriv(2)(tau) / big_t**2, 0.0)
    rho = np.where(inside, big_t * _BLEND.integ()(tau), big_t * _BLEND.integ()(1.0) + (t - big_t))
    return r, r1, r2, rho


@dataclass
class Harmonic:
    """Reference coefficients, each (3,), and the ramp time (s; 0: none)."""

    center: np.ndarray
    amplitude: np.ndarray
    rate: np.ndarray
    phase: np.ndarray
    drift: np.ndarray = field(default_factory=lambda: np.zeros(3))
    ramp: float = 0.0

    def at(self, t):
        """Position, velocity, acceleration at times ``t`` (shape (B,)): each (B, 3), for
        ``p = c + r(t) A sin(w t + φ) + d ρ(t)``."""
        t = np.asarray(t, np.float64)
        r, r1, r2, rho = (x[:, None] for x in ramp(t, self.ramp))
        arg = self.rate * t[:, None] + self.phase
        sin, cos = np.sin(arg), np.cos(arg)
        a, w = self.amplitude, self.rate
        pos = self.center + r * a * sin + self.drift * rho
        vel = r1 * a * sin + r * a * w * cos + self.drift * r
        acc = r2 * a * sin + 2 * r1 * a * w * cos - r * a * w**2 * sin + self.drift * r1
        return pos, vel, acc


def figure8(scale=1.0, period=4.0, height=1.0, ramp_time=0.0):
    w = 2 * np.pi / period
    return Harmonic(center=np.array([0.0, 0.0, height]), amplitude=np.array([scale, scale / 2, 0.0]),
                    rate=np.array([w, 2 * w, 0.0]), phase=np.zeros(3), ramp=ramp_time)


def rotation(q: np.ndarray) -> np.ndarray:
    """(B, 3, 3) rotations of unit quaternions (B, 4) = (w, x, y, z)."""
    w, u = q[:, 0], q[:, 1:]
    cross = np.zeros((len(q), 3, 3), q.dtype)
    cross[:, 0, 1], cross[:, 0, 2], cross[:, 1, 2] = -u[:, 2], u[:, 1], -u[:, 0]
    cross = cross - cross.transpose(0, 2, 1)
    eye = np.eye(3, dtype=q.dtype)
    return ((w * w - np.sum(u * u, 1))[:, None, None] * eye + 2 * u[:, :, None] * u[:, None, :]
            + 2 * w[:, None, None] * cross)


class NumpyQuadrotor:
    """The task for ``batch`` vehicles; state rows ``[p, v, q, ω, f]`` (17 numbers)."""

    def __init__(self, batch: int, reference: Harmonic, vehicle: Vehicle | None = None, dt=0.01,
                 substeps: int = 1, preview_steps=(5, 10, 20, 30), weights=(1.0, 0.05, 0.02, 0.02, 0.01),
                 termination_penalty=10.0, max_position_error=1.0, ground_height=0.0,
                 episode_steps: int = 1000, dtype=np.float64):
        self.batch, self.ref, self.v = batch, reference, vehicle or Vehicle()
        self.dt, self.substeps, self.dtype = dt, substeps, dtype
        self.preview_steps = tuple(preview_steps)
        self.weights, self.penalty = weights, termination_penalty
        self.max_error, self.ground, self.episode_steps = max_position_error, ground_height, episode_steps
        v = self.v
        self.J = np.diag(v.inertia).astype(dtype)
        self.rotor_r = np.concatenate([v.arm * ROTOR_XY, np.zeros((4, 1))], 1).astype(dtype)

    def moments(self, f: np.ndarray) -> np.ndarray:
        """Body moments (B, 3) of motor thrusts (B, 4): ``Σ rᵢ × (0, 0, fᵢ) + Σ sᵢ κ fᵢ e₃``."""
        e3 = np.array([0.0, 0.0, 1.0], self.dtype)
        arm_moments = np.cross(self.rotor_r[None], f[:, :, None] * e3)   # (B, 4, 3)
        yaw = (self.v.torque_ratio * f * ROTOR_SPIN)[:, :, None] * e3
        return np.sum(arm_moments + yaw, axis=1)

    def derivative(self, x: np.ndarray, f_cmd: np.ndarray) -> np.ndarray:
        v = self.v
        vel, q, w, f = x[:, 3:6], x[:, 6:10], x[:, 10:13], x[:, 13:17]
        rot = rotation(q)
        acc = rot[:, :, 2] * np.sum(f, 1, keepdims=True) / v.mass - np.array([0, 0, v.gravity])
        omega = np.zeros((len(x), 4, 4), x.dtype)
        omega[:, 0, 1:] = -w
        omega[:, 1:, 0] = w
        omega[:, 1, 2], omega[:, 1, 3], omega[:, 2, 3] = w[:, 2], -w[:, 1], w[:, 0]
        omega[:, 2, 1], omega[:, 3, 1], omega[:, 3, 2] = -w[:, 2], w[:, 1], -w[:, 0]
        dq = 0.5 * np.einsum("bij,bj->bi", omega, q)
        jw = w @ self.J.T
        dw = np.linalg.solve(self.J, (self.moments(f) - np.cross(w, jw)).T).T
        df = (f_cmd - f) / v.motor_time_constant
        return np.concatenate([vel, acc, dq, dw, df], axis=1)

    def integrate(self, x: np.ndarray, f_cmd: np.ndarray) -> np.ndarray:
        """One policy step: ``substeps`` RK4 steps, the quaternion normalised after each."""
        h = self.dt / self.substeps
        for _ in range(self.substeps):
            k1 = self.derivative(x, f_cmd)
            k2 = self.derivative(x + h / 2 * k1, f_cmd)
            k3 = self.derivative(x + h / 2 * k2, f_cmd)
            k4 = self.derivative(x + h * k3, f_cmd)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            x[:, 6:10] /= np.linalg.norm(x[:, 6:10], axis=1, keepdims=True)
        return x

    def hover_command(self) -> float:
        return 2 * self.v.mass * self.v.gravity / 4 / self.v.max_thrust - 1

    def observe(self, x, t, last_u):
        """Observation (B, 22 + 3K): e_p, e_v, R row-major, ω, u_{t-1}, preview offsets."""
        pos, vel, _ = self.ref.at(t * self.dt)
        parts = [x[:, 0:3] - pos, x[:, 3:6] - vel, rotation(x[:, 6:10]).reshape(-1, 9), x[:, 10:13],
                 last_u]
        for k in self.preview_steps:
            parts.append(self.ref.at((t + k) * self.dt)[0] - pos)
        return np.concatenate(parts, axis=1).astype(self.dtype)

    def step(self, x, t, last_u, action):
        """One step t → t+1: returns ``(x', t', u, obs', reward, done, crashed)``; no auto-reset."""
        u = np.clip(np.where(np.isfinite(action), action, 0.0), -1, 1).astype(self.dtype)
        f_cmd = (u + 1) / 2 * self.v.max_thrust
        x = self.integrate(x, np.clip(f_cmd, 0.0, self.v.max_thrust))
        t = t + 1
        pos, vel, acc = self.ref.at(t * self.dt)
        e_p, e_v = x[:, 0:3] - pos, x[:, 3:6] - vel
        rot = rotation(x[:, 6:10])
        need = acc + np.array([0.0, 0.0, self.v.gravity])
        tilt = 1 - np.sum(rot[:, :, 2] * need, 1) / np.linalg.norm(need, axis=1)
        yaw = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
        wp, wv, wa, wy, wu = self.weights
        cost = (wp * np.sum(e_p**2, 1) + wv * np.sum(e_v**2, 1) + wa * np.maximum(tilt, 0)
                + wy * (1 - np.cos(yaw)) + wu * np.sum((u - last_u) ** 2, 1))
        crashed = (np.linalg.norm(e_p, axis=1) > self.max_error) | (x[:, 2] < self.ground)
        reward = -cost - self.penalty * crashed
        done = crashed | (t >= self.episode_steps)
        return x, t, u, self.observe(x, t, u), reward, done, crashed

    def start(self, x0: np.ndarray):
        """``(x, t, last_u, obs)`` at step 0 from given states (B, 17)."""
        t = np.zeros(self.batch, np.int64)
        last_u = np.full((self.batch, 4), self.hover_command(), self.dtype)
        x = np.array(x0, self.dtype)
        return x, t, last_u, self.observe(x, t, last_u)


__all__ = ["Harmonic", "NumpyQuadrotor", "Vehicle", "figure8", "rotation"]
