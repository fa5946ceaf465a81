"""Tracking metrics of docs/task.md §4 (the paper's Tables 2–7), on post-step pairs
``position[t] = p_{t+1}``, ``target_position[t] = p_ref((t+1)·dt)``, arrays ``(..., N, 3)``.
"""
from __future__ import annotations

from typing import Mapping

import jax
import jax.numpy as jnp

AXES = ("x", "y", "z")


def axis_errors(error: jax.Array) -> dict[str, dict[str, jax.Array]]:
    """Per-axis ``MAE_i = mean_t |e_i|`` and ``RMSE_i = sqrt(mean_t e_i²)`` of ``(..., N, 3)``; "overall"
    is the mean of the three per-axis figures (as the paper prints it)."""
    error = jnp.asarray(error)
    if error.ndim < 2 or error.shape[-1] != 3:
        raise ValueError(f"error must have shape (..., N, 3), got {error.shape}")
    mae = jnp.mean(jnp.abs(error), axis=-2)
    rmse = jnp.sqrt(jnp.mean(jnp.square(error), axis=-2))
    out = {}
    for name, per_axis in (("mae", mae), ("rmse", rmse)):
        out[name] = {axis: per_axis[..., i] for i, axis in enumerate(AXES)}
        out[name]["overall"] = jnp.mean(per_axis, axis=-1)
    return out


def tracking_metrics(
    position: jax.Array,
    velocity: jax.Array,
    target_position: jax.Array,
    target_velocity: jax.Array,
) -> dict[str, dict[str, dict[str, jax.Array]]]:
    """``{quantity: {"mae"|"rmse": {"x","y","z","overall"}}}`` for ``position`` (``p - p_ref``),
    ``velocity`` (``v - v_ref``, the true error) and ``speed_relative_to_stationary_target`` (``v``
    itself: what the paper's velocity tables report; shown beside the true error, never instead)."""
    shapes = {a.shape for a in (position, velocity, target_position, target_velocity)}
    if len(shapes) != 1:
        raise ValueError(f"position, velocity and targets must share one shape (..., N, 3), got {shapes}")
    return {
        "position": axis_errors(position - target_position),
        "velocity": axis_errors(velocity - target_velocity),
        "speed_relative_to_stationary_target": axis_errors(velocity),
    }


def to_floats(metrics: Mapping) -> dict:
    """The same nested dict with every array turned into a Python float (or nested list of floats)."""
    return jax.tree.map(lambda a: jnp.asarray(a).tolist(), dict(metrics))
