"""More reference families (docs/task.md §3): circle, helix, figure-8, waypoints, random smooth curves.

Each is a pure ``fn(t, **params) -> Reference`` (``t`` in s, result ``t.shape + (3,)``; m, s, rad) with
analytic derivatives; parameters may be traced, so a wrapper can draw them per episode.
"""
from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from uavjax.envs.references import Reference, register_reference, sincos, stack


def _helix(t, radius, rate, climb, phase, center_x, center_y, height):
    s, c = sincos(rate * t + phase)
    zero = jnp.zeros_like(t)
    return Reference(
        position=stack(center_x + radius * c, center_y + radius * s, height + climb * t),
        velocity=stack(-radius * rate * s, radius * rate * c, climb + zero),
        acceleration=stack(-radius * rate**2 * c, -radius * rate**2 * s, zero),
    )


@register_reference("circle", radius=2.0, rate=0.5, phase=0.0, center_x=0.0, center_y=0.0,
                    height=1.0)
def circle(t, radius, rate, phase, center_x, center_y, height):
    """Horizontal circle ``(cx + R cos(ωt + φ), cy + R sin(ωt + φ), h)``."""
    return _helix(t, radius, rate, 0.0, phase, center_x, center_y, height)


@register_reference("helix", radius=2.0, rate=0.5, climb=0.2, phase=0.0, center_x=0.0,
                    center_y=0.0, height=0.0)
def helix(t, radius, rate, climb, phase, center_x, center_y, height):
    """Helix ``(cx + R cos(ωt + φ), cy + R sin(ωt + φ), h + c t)``; the paper's spiral: R 3, ω 0.3, c 0.3."""
    return _helix(t, radius, rate, climb, phase, center_x, center_y, height)


@register_reference("figure8", scale=2.0, rate=0.4, height=1.0, climb=0.0)
def figure8(t, scale, rate, height, climb):
    """Lemniscate of Gerono ``(a sin(ωt), (a/2) sin(2ωt), h + c t)``, one figure-8 per ``2π/ω`` s, from
    ``(0, 0, h)``: ``|ẋ|, |ẏ| ≤ a ω``, ``|ẍ| ≤ a ω²``, ``|ÿ| ≤ 2 a ω²``."""
    s1, c1 = sincos(rate * t)
    s2, c2 = sincos(2.0 * rate * t)
    zero = jnp.zeros_like(t)
    return Reference(
        position=stack(scale * s1, 0.5 * scale * s2, height + climb * t),
        velocity=stack(scale * rate * c1, scale * rate * c2, climb + zero),
        acceleration=stack(-scale * rate**2 * s1, -2.0 * scale * rate**2 * s2, zero),
    )


NUM_WAYPOINTS = 4
MIN_JERK_PEAK_SPEED = 15.0 / 8.0
"""max of ``s'(τ)`` for the minimum-jerk blend ``s(τ) = 10τ³ - 15τ⁴ + 6τ⁵`` (at τ = ½)."""
MIN_JERK_PEAK_ACCELERATION = 10.0 / math.sqrt(3.0)
"""max of ``|s''(τ)|`` (at ``τ = ½ ± √3/6``), ≈ 5.774."""

_WAYPOINT_DEFAULTS = {
    "x0": 0.0, "y0": 0.0, "z0": 1.0,
    "x1": 2.0, "y1": 0.0, "z1": 1.0,
    "x2": 2.0, "y2": 2.0, "z2": 2.0,
    "x3": 0.0, "y3": 2.0, "z3": 1.0,
}


def _min_jerk(tau):
    """``s, s', s''`` of ``s(τ) = 10τ³ - 15τ⁴ + 6τ⁵`` at ``τ`` clipped to [0, 1] (0 slope outside)."""
    tau = jnp.clip(tau, 0.0, 1.0)
    t2 = tau * tau
    s = t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
    ds = 30.0 * t2 * (1.0 - tau) ** 2
    dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    return s, ds, dds


@register_reference("waypoints", hold=2.0, move=3.0, **_WAYPOINT_DEFAULTS)
def waypoints(t, hold, move, x0, y0, z0, x1, y1, z1, x2, y2, z2, x3, y3, z3):
    """Waypoints ``P0 … P3`` in turn: hold each ``hold`` s, then move to the next in ``move`` s along
    ``P_j + (P_{j+1} - P_j)·s(τ)``, ``s(τ) = 10τ³ - 15τ⁴ + 6τ⁵``; then hold ``P3`` for ever."""
    points = [stack(x0, y0, z0), stack(x1, y1, z1), stack(x2, y2, z2), stack(x3, y3, z3)]
    t3 = t[..., None]
    position = jnp.zeros(t.shape + (3,), jnp.result_type(t, jnp.float32)) + points[0]
    velocity = jnp.zeros_like(position)
    acceleration = jnp.zeros_like(position)
    for j in range(NUM_WAYPOINTS - 1):
        step = points[j + 1] - points[j]
        s, ds, dds = _min_jerk((t3 - (j * (hold + move) + hold)) / move)
        position = position + step * s
        velocity = velocity + step * (ds / move)
        acceleration = acceleration + step * (dds / (move * move))
    return Reference(position, velocity, acceleration)


RANDOM_SMOOTH_TERMS = 3
"""Sines per axis in :func:`random_smooth`."""


def _hash_uniform(seed, index):
    """Uniform [0, 1) numbers from the lowbias32 hash of ``(seed, index)``: bitwise, so backend-exact."""
    x = jnp.asarray(seed).astype(jnp.int32).astype(jnp.uint32) * jnp.uint32(0x9E3779B9) \
        + jnp.asarray(index, jnp.uint32)
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * jnp.uint32(0x846CA68B)
    x = x ^ (x >> 16)
    return (x >> 8).astype(jnp.float32) * np.float32(2.0**-24)


def random_smooth_coefficients(seed, amplitude, amplitude_z, min_rate, max_rate):
    """The ``(3, K)`` amplitudes, rates and phases of :func:`random_smooth`, from ``hash(seed, index)``."""
    k = RANDOM_SMOOTH_TERMS
    index = jnp.arange(3 * 3 * k, dtype=jnp.uint32).reshape(3, 3, k)
    u = _hash_uniform(seed, index)
    weights = 0.2 + 0.8 * u[0]
    axis_amplitude = stack(amplitude, amplitude, amplitude_z)[:, None]
    amplitudes = axis_amplitude * weights / jnp.sum(weights, axis=-1, keepdims=True)
    rates = min_rate + (max_rate - min_rate) * u[1]
    phases = np.float32(2.0 * np.pi) * u[2]
    return amplitudes, rates, phases


def random_smooth_bounds(amplitude, amplitude_z, max_rate):
    """Per-axis ``(speed, acceleration)`` bounds of :func:`random_smooth`: ``A_i·ω_max``, ``A_i·ω_max²``."""
    a = np.abs(np.array([amplitude, amplitude, amplitude_z], np.float64))
    return a * abs(max_rate), a * max_rate**2


@register_reference("random_smooth", seed=0.0, amplitude=1.5, amplitude_z=0.5, min_rate=0.1,
                    max_rate=0.6, start_x=0.0, start_y=0.0, start_z=0.0)
def random_smooth(t, seed, amplitude, amplitude_z, min_rate, max_rate, start_x, start_y, start_z):
    """Per axis ``start_i + Σ_k A_ik (sin(ω_ik t + φ_ik) - sin φ_ik)``, K = 3 terms drawn from ``seed``."""
    amplitudes, rates, phases = random_smooth_coefficients(seed, amplitude, amplitude_z,
                                                           min_rate, max_rate)
    s, c = sincos(rates * t[..., None, None] + phases)
    s0, _ = sincos(phases)
    start = stack(start_x, start_y, start_z)
    return Reference(
        position=start + jnp.sum(amplitudes * (s - s0), axis=-1),
        velocity=jnp.sum(amplitudes * rates * c, axis=-1),
        acceleration=-jnp.sum(amplitudes * rates**2 * s, axis=-1),
    )


__all__ = [
    "circle", "helix", "figure8", "waypoints", "random_smooth", "random_smooth_coefficients",
    "random_smooth_bounds", "NUM_WAYPOINTS", "RANDOM_SMOOTH_TERMS", "MIN_JERK_PEAK_SPEED",
    "MIN_JERK_PEAK_ACCELERATION",
]
