"""An independent plain-NumPy implementation of the tracking task (docs/task.md §1–2).

Written from docs/task.md, not from the JAX code, so that it can check the JAX environment and serve as the
benchmark's baseline. Everything is vectorised over a leading batch axis (no Python loop over
environments) and runs in float64 or float32.

State arrays have shape ``(B, 3)``; an action has shape ``(B, 6)``; an observation ``(B, 15)`` is
``[p, v, Θ, ω, p_ref(t·dt)]``. Only the paper's spiral reference is implemented
(``x = r cos(ωt)``, ``y = r sin(ωt)``, ``z = c t``, defaults ``r = 3``, ``ω = 0.3``, ``c = 0.3``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BOUND = 5.0            # action clip, every element (docs/task.md §1)
HALF_PI = np.pi / 2    # roll/pitch clip
TWO_PI = 2 * np.pi


def spiral(t, radius=3.0, rate=0.3, climb=0.3):
    """Spiral position and velocity at times ``t`` (any shape): two arrays ``t.shape + (3,)``."""
    t = np.asarray(t)
    s, c = np.sin(rate * t), np.cos(rate * t)
    pos = np.stack([radius * c, radius * s, climb * t], axis=-1)
    vel = np.stack([-radius * rate * s, radius * rate * c, np.full_like(t, climb)], axis=-1)
    return pos, vel


@dataclass
class NumpyState:
    """Batched state ``p, v, Θ, ω`` (each ``(B, 3)``) and the step index ``t`` (``(B,)`` int)."""

    p: np.ndarray
    v: np.ndarray
    att: np.ndarray
    omega: np.ndarray
    t: np.ndarray


class NumpyTrackingEnv:
    """The tracking task for ``batch`` vehicles.

    Args:
      batch: number of environments B.
      dt: step length in s.
      episode_steps: N (the episode ends after N steps).
      reward_scale: λ.
      integrator: ``"explicit"`` (p' = p + v dt, Θ' = Θ + ω dt, with the old velocities) or
        ``"semi_implicit"`` (with the new ones).
      dtype: ``np.float64`` or ``np.float32``.
      spiral_params: ``radius``, ``rate``, ``climb`` overrides.
    """

    def __init__(self, batch: int, dt: float = 0.1, episode_steps: int = 200,
                 reward_scale: float = 0.1, integrator: str = "explicit",
                 dtype=np.float64, **spiral_params: float):
        if integrator not in ("explicit", "semi_implicit"):
            raise ValueError(f"unknown integrator {integrator!r}")
        self.batch, self.dt, self.episode_steps = batch, dtype(dt), episode_steps
        self.reward_scale, self.integrator, self.dtype = dtype(reward_scale), integrator, dtype
        self.spiral_params = {k: dtype(v) for k, v in spiral_params.items()}

    def target(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Target position and velocity at step indices ``t``."""
        return spiral(t.astype(self.dtype) * self.dt, **self.spiral_params)

    def observe(self, s: NumpyState) -> np.ndarray:
        p_ref, _ = self.target(s.t)
        return np.concatenate([s.p, s.v, s.att, s.omega, p_ref], axis=-1)

    def reset(self, p0: np.ndarray | None = None, v0: np.ndarray | None = None
              ) -> tuple[NumpyState, np.ndarray]:
        """Start every environment at step 0, at rest at the origin with zero attitude, or at the given
        positions/velocities (``(B, 3)``; attitude and angular velocity zero). Returns (state, obs)."""
        zeros = np.zeros((self.batch, 3), self.dtype)
        s = NumpyState(
            p=zeros.copy() if p0 is None else np.asarray(p0, self.dtype).copy(),
            v=zeros.copy() if v0 is None else np.asarray(v0, self.dtype).copy(),
            att=zeros.copy(), omega=zeros.copy(), t=np.zeros(self.batch, np.int64))
        return s, self.observe(s)

    def step(self, s: NumpyState, action: np.ndarray, noise: np.ndarray | None = None):
        """One step t → t+1 for every environment. ``noise`` (``(B, 6)``), if given, is added to the
        action before clipping (docs/task.md §5). Returns ``(state, obs, reward, done)``; no auto-reset."""
        a = np.asarray(action, self.dtype)
        if noise is not None:
            a = a + noise
        a = np.clip(a, -BOUND, BOUND)
        dt = self.dt
        v_new = s.v + a[:, :3] * dt
        w_new = s.omega + a[:, 3:] * dt
        if self.integrator == "explicit":
            p_new = s.p + s.v * dt
            att = s.att + s.omega * dt
        else:
            p_new = s.p + v_new * dt
            att = s.att + w_new * dt
        roll_pitch = np.clip(att[:, :2], -HALF_PI, HALF_PI)
        yaw = (att[:, 2:] + np.pi) % TWO_PI - np.pi
        att_new = np.concatenate([roll_pitch, yaw], axis=-1).astype(self.dtype)
        t_new = s.t + 1
        new = NumpyState(p_new, v_new, att_new, w_new, t_new)
        p_ref, _ = self.target(t_new)
        reward = -self.reward_scale * np.mean(np.abs(p_new - p_ref), axis=-1)
        obs = np.concatenate([p_new, v_new, att_new, w_new, p_ref], axis=-1)
        done = (t_new >= self.episode_steps).astype(self.dtype)
        return new, obs, reward, done
