"""The optimal-control limit of the tracking task: the best any controller can do (docs/task.md §6).

The paper's UAV position is linear in the accelerations, axis by axis: ``p = c + M a`` with ``M``
lower-triangular (:func:`position_map`). Over all actions within ±5, ``objective="l1"`` minimises
``Σ_t |p_{t+1} - p_ref|`` (an LP, HiGHS: the MAE bound) and ``"l2"`` ``Σ_t (p_{t+1} - p_ref)²``
(bounded least squares: the RMSE bound); noise-free, float64.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import jax.numpy as jnp
import numpy as np
from scipy import optimize

from uavjax.envs.dynamics import ACTION_BOUND
from uavjax.envs.references import get_reference
from uavjax.envs.uav_env import EnvConfig

AXES = ("x", "y", "z")
OBJECTIVES = ("l1", "l2")


@dataclasses.dataclass(frozen=True)
class LimitResult:
    """One solved limit problem: ``metrics`` (only the objective's position figure is optimal; the last
    explicit-Euler action, which moves nothing, is 0) and the ``(N, 3)`` action, states and targets."""

    objective: str
    metrics: dict
    action: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    target_position: np.ndarray
    target_velocity: np.ndarray
    objective_value: np.ndarray


def position_map(num_steps: int, dt: float, integrator: str = "explicit") -> np.ndarray:
    """``M`` (N, N), float64: post-step position ``p_{t+1} = c_t + Σ_s M[t, s]·a_s`` for one axis."""
    t = np.arange(num_steps)[:, None]
    s = np.arange(num_steps)[None, :]
    if integrator == "explicit":
        return np.where(s < t, (t - s) * dt * dt, 0.0)
    if integrator == "semi_implicit":
        return np.where(s <= t, (t + 1 - s) * dt * dt, 0.0)
    raise ValueError(f"integrator must be 'explicit' or 'semi_implicit', got {integrator!r}")


def velocity_map(num_steps: int, dt: float) -> np.ndarray:
    """``V`` (N, N): post-step velocity ``v_{t+1} = v_0 + Σ_s V[t, s]·a_s`` (both integrators)."""
    return np.tril(np.full((num_steps, num_steps), dt))


def simulate_axes(action: np.ndarray, dt: float, initial_position, initial_velocity,
                  integrator: str = "explicit") -> tuple[np.ndarray, np.ndarray]:
    """Post-step positions and velocities under ``action`` by plain recursion (checks :func:`position_map`)."""
    action = np.clip(np.asarray(action, np.float64), -ACTION_BOUND, ACTION_BOUND)
    p = np.asarray(initial_position, np.float64) * np.ones(3)
    v = np.asarray(initial_velocity, np.float64) * np.ones(3)
    ps, vs = [], []
    for a in action:
        v_new = v + a * dt
        p = p + (v if integrator == "explicit" else v_new) * dt
        v = v_new
        ps.append(p)
        vs.append(v)
    return np.array(ps), np.array(vs)


def _errors(error: np.ndarray) -> dict:
    mae = np.mean(np.abs(error), axis=0)
    rmse = np.sqrt(np.mean(np.square(error), axis=0))
    out = {}
    for name, per_axis in (("mae", mae), ("rmse", rmse)):
        out[name] = {axis: float(per_axis[i]) for i, axis in enumerate(AXES)}
        out[name]["overall"] = float(np.mean(per_axis))
    return out


def metrics_of(position, velocity, target_position, target_velocity) -> dict:
    """float64 numpy twin of :func:`uavjax.metrics.tracking_metrics` (Python floats)."""
    return {
        "position": _errors(position - target_position),
        "velocity": _errors(velocity - target_velocity),
        "speed_relative_to_stationary_target": _errors(velocity),
    }


def reference_samples(config: EnvConfig, reference_params: Mapping[str, Any] | None = None):
    """``(p_ref, v_ref)`` at ``(t+1)·dt``, float64 ``(N, 3)``, computed as the environment does (float32)."""
    family = get_reference(config.trajectory)
    params = family.params({**dict(config.trajectory_params), **dict(reference_params or {})})
    params = {k: jnp.float32(v) for k, v in params.items()}
    times = jnp.arange(1, config.episode_steps + 1, dtype=jnp.float32) * config.dt
    ref = family.fn(times, **params)
    return np.asarray(ref.position, np.float64), np.asarray(ref.velocity, np.float64)


def _solve_l1(m: np.ndarray, b: np.ndarray, bound: float) -> tuple[np.ndarray, float]:
    """``min_a Σ|M a - b|`` with ``|a| ≤ bound`` as an LP in ``(a, s)``; HiGHS."""
    n_t, n_a = m.shape
    eye = np.eye(n_t)
    cost = np.concatenate([np.zeros(n_a), np.ones(n_t)])
    a_ub = np.block([[m, -eye], [-m, -eye]])
    b_ub = np.concatenate([b, -b])
    bounds = [(-bound, bound)] * n_a + [(0.0, None)] * n_t
    res = optimize.linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs")
    if res.status != 0:
        raise RuntimeError(f"HiGHS failed on the L1 limit: {res.message}")
    return res.x[:n_a], float(res.fun)


def _solve_l2(m: np.ndarray, b: np.ndarray, bound: float) -> tuple[np.ndarray, float]:
    """``min_a Σ(M a - b)²`` with ``|a| ≤ bound`` (bounded-variable least squares)."""
    keep = np.any(m != 0, axis=0)  # actions that move no post-step position (explicit: the last one)
    a = np.zeros(m.shape[1])
    res = optimize.lsq_linear(m[:, keep], b, bounds=(-bound, bound), method="trf",
                              lsq_solver="exact", tol=1e-13, max_iter=max(1000, 10 * m.shape[1]))
    if not res.success:
        raise RuntimeError(f"lsq_linear failed on the L2 limit: {res.message}")
    a[keep] = res.x
    return a, float(np.sum(np.square(m @ a - b)))


def optimal_control_limit(
    config: EnvConfig | None = None,
    objective: str = "l1",
    *,
    initial_position=(0.0, 0.0, 0.0),
    initial_velocity=(0.0, 0.0, 0.0),
    reference_params: Mapping[str, Any] | None = None,
    **overrides: Any,
) -> LimitResult:
    """The best achievable tracking of ``config``'s task within ±5 from the given start (default rest)."""
    config = EnvConfig() if config is None else config
    if overrides:
        config = config.replace(**overrides)
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    n, dt = config.episode_steps, config.dt
    p0 = np.broadcast_to(np.asarray(initial_position, np.float64), (3,))
    v0 = np.broadcast_to(np.asarray(initial_velocity, np.float64), (3,))
    target_p, target_v = reference_samples(config, reference_params)
    m = position_map(n, dt, config.integrator)
    steps = np.arange(1, n + 1)[:, None] * dt
    free = p0[None, :] + steps * v0[None, :]                     # c: the position with a = 0
    solve = _solve_l1 if objective == "l1" else _solve_l2
    actions, values = [], []
    for i in range(3):
        a, value = solve(m, target_p[:, i] - free[:, i], ACTION_BOUND)
        actions.append(np.clip(a, -ACTION_BOUND, ACTION_BOUND))  # HiGHS may overshoot a bound by ~1e-9
        values.append(value)
    action = np.stack(actions, axis=-1)
    position = free + m @ action
    velocity = v0[None, :] + velocity_map(n, dt) @ action
    return LimitResult(
        objective=objective,
        metrics=metrics_of(position, velocity, target_p, target_v),
        action=action,
        position=position,
        velocity=velocity,
        target_position=target_p,
        target_velocity=target_v,
        objective_value=np.array(values),
    )
