"""The success score of recovery to hover (Learning to Fly's task) on the ``quadrotor_recovery`` preset.

An episode *succeeds* when, by ``t = 3 s``, the vehicle is within 5 cm of the hover point with a
speed under 0.1 m/s, stays within 10 cm of it from that moment to the episode's end (5 s), and the
env never terminated it (below the ground, or beyond ``max_position_error``): its *time to success*
is the first such moment. :func:`recovery_score` rolls a policy out from ``num_starts`` fixed starts
(``env.reset`` on ``jax.random.split(jax.random.PRNGKey(seed), num_starts)``) in one program.
"""
from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from uavjax.evaluation import PolicyApply, PolicyInit
from uavjax.quadrotor_evaluation import rollout

SUCCESS_RADIUS = 0.05
SUCCESS_SPEED = 0.1
SUCCESS_BY = 3.0
HOLD_RADIUS = 0.10


def success_times(distance: jax.Array, speed: jax.Array, height: jax.Array, terminated: jax.Array,
                  dt: float, ground_height: float = 0.0, *, radius: float = SUCCESS_RADIUS,
                  max_speed: float = SUCCESS_SPEED, by: float = SUCCESS_BY,
                  hold_radius: float = HOLD_RADIUS) -> dict[str, jax.Array]:
    """Per episode, from samples ``k = 0 … T`` at ``t = k·dt`` (each ``(..., T+1)``: distance to the
    hover point, m; speed, m/s; height, m) and ``terminated`` (``(...)``, the env ended it early):
    ``success`` (bool), ``crashed`` (terminated or ever below ``ground_height``) and ``time`` (s,
    the first ``t ≤ by`` inside ``radius`` and under ``max_speed`` after which the distance stays
    under ``hold_radius`` to the end; ``inf`` without success) and ``final_distance`` (the last
    sample's, m). Jittable."""
    distance, speed, height = (jnp.asarray(x, jnp.float32) for x in (distance, speed, height))
    # stays[k]: every sample from k on within the hold radius (a reversed running minimum)
    inside = (distance < hold_radius).astype(jnp.int32)
    stays = jnp.flip(jax.lax.cummin(jnp.flip(inside, -1), axis=inside.ndim - 1), -1) > 0
    ok = (distance < radius) & (speed < max_speed) & stays
    last = int(math.floor(by / dt + 1e-6))
    ok = ok[..., :last + 1]
    crashed = (jnp.asarray(terminated) > 0) | jnp.any(height < ground_height, axis=-1)
    success = jnp.any(ok, axis=-1) & ~crashed
    time = jnp.where(success, jnp.argmax(ok, axis=-1).astype(jnp.float32) * dt, jnp.inf)
    return {"success": success, "crashed": crashed, "time": time, "final_distance": distance[..., -1]}


def summary(times: dict[str, Any]) -> dict[str, Any]:
    """``success_rate``, ``successes``, ``crashes``, ``episodes``, the time to success (s) over the
    successful episodes (``mean``, ``median``, ``p95``, ``max``; NaN without any) and the median
    final distance of the episodes that did not crash (m; NaN if all did)."""
    success = np.asarray(times["success"], bool)
    t = np.asarray(times["time"], np.float64)[success]
    stat = (lambda f: float(f(t))) if t.size else (lambda f: float("nan"))
    flown = np.asarray(times["final_distance"], np.float64)[~np.asarray(times["crashed"], bool)]
    return {"success_rate": float(success.mean()), "successes": int(success.sum()),
            "crashes": int(np.asarray(times["crashed"]).sum()), "episodes": int(success.size),
            "time_to_success": {"mean": stat(np.mean), "median": stat(np.median),
                                "p95": stat(lambda x: np.percentile(x, 95)), "max": stat(np.max)},
            "final_distance_median": float(np.median(flown)) if flown.size else float("nan")}


def recovery_score(env, init: PolicyInit, apply: PolicyApply, *, num_starts: int = 1000,
                   seed: int = 0) -> dict[str, Any]:
    """:func:`summary` of ``(init, apply)`` on ``env`` from ``num_starts`` fixed starts of ``seed``."""
    cfg = env.config
    keys = jax.random.split(jax.random.PRNGKey(seed), num_starts)

    @jax.jit
    def run(keys):
        def one(key):
            state = env.reset(key)
            episode = rollout(env, init, apply, key, state=state)
            start = state.pipeline_state
            target = episode.target_position
            position = jnp.concatenate([start.position[None], episode.position])
            velocity = jnp.concatenate([start.velocity[None], episode.velocity])
            distance = jnp.linalg.norm(position - target[:1], axis=-1)
            return distance, jnp.linalg.norm(velocity, axis=-1), position[:, 2], jnp.max(episode.crashed)

        distance, speed, height, terminated = jax.vmap(one)(keys)
        return success_times(distance, speed, height, terminated, cfg.dt, cfg.ground_height)

    return summary(jax.device_get(run(keys)))


__all__ = ["HOLD_RADIUS", "SUCCESS_BY", "SUCCESS_RADIUS", "SUCCESS_SPEED", "recovery_score",
           "success_times", "summary"]
