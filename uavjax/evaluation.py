"""Episodes of a policy, compiled as one ``lax.scan``, and their docs/task.md §4 metrics.

The one key convention of every evaluation: episode ``j`` runs from ``env.reset(PRNGKey(seeds[j]))``
(:func:`episode_keys`), the key drawing its start and every noise.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
from brax.envs.base import Env

from uavjax import metrics as metrics_lib
from uavjax.envs.wrappers import where_leading

# A policy in functional form, on one observation; learned policies and controllers share it.
PolicyInit = Callable[[jax.Array], Any]
PolicyApply = Callable[[Any, jax.Array], tuple[jax.Array, Any]]


class Episode(NamedTuple):
    """One episode's post-step record, each ``(N, ·)`` (leading batch axes when vmapped)."""

    position: jax.Array          # p_{t+1}
    velocity: jax.Array          # v_{t+1}
    target_position: jax.Array   # p_ref((t+1)·dt)
    target_velocity: jax.Array   # v_ref((t+1)·dt)
    action: jax.Array            # a_t as the policy gave it (before noise and clipping)
    reward: jax.Array            # r_t
    nonfinite_action: jax.Array  # 1.0 where a_t had a NaN/inf element


def rollout(env: Env, init: PolicyInit, apply: PolicyApply, key: jax.Array,
            num_steps: int | None = None, hold_after_done: bool = False) -> Episode:
    """Run one episode of ``env`` under the policy from ``env.reset(key)``; pure and jittable.
    ``hold_after_done`` keeps the state once an episode ends (a crash's errors then count for the rest
    of the episode with reward 0, and a tumbling vehicle cannot overflow the integration)."""
    num_steps = env.config.episode_steps if num_steps is None else num_steps
    state = env.reset(key)
    carry = init(state.obs)

    def body(c, _):
        state, carry = c
        action, carry = apply(carry, state.obs)
        over = state.done > 0 if hold_after_done else None
        state = env.step(state, action) if over is None else where_leading(over, state,
                                                                           env.step(state, action))
        record = Episode(
            position=state.pipeline_state.position,
            velocity=state.pipeline_state.velocity,
            target_position=state.info["target_position"],
            target_velocity=state.info["target_velocity"],
            action=action,
            reward=state.reward if over is None else jnp.where(over, 0.0, state.reward),
            nonfinite_action=state.info["nonfinite_action"],
        )
        return (state, carry), record

    _, episode = jax.lax.scan(body, (state, carry), None, length=num_steps)
    return episode


def episode_metrics(episode: Episode) -> dict:
    """docs/task.md §4 metrics of an :class:`Episode` (:func:`uavjax.metrics.tracking_metrics`) and its return."""
    out = metrics_lib.tracking_metrics(episode.position, episode.velocity,
                                       episode.target_position, episode.target_velocity)
    out["return"] = jnp.sum(episode.reward, axis=-1)
    return out


def episode_keys(seeds: Sequence[int]) -> jax.Array:
    """``[E, 2]`` keys: ``PRNGKey(s)`` for each noise seed ``s`` (the one key convention)."""
    return jnp.stack([jax.random.PRNGKey(s) for s in seeds])


def evaluate_episodes(env: Env, policy: Callable[[Any], tuple[PolicyInit, PolicyApply]], params: Any,
                      keys: jax.Array) -> tuple[Episode, dict]:
    """One episode of ``policy(params)`` per key ``[E, 2]``: records and metrics, leading axis ``E``."""

    def one(key):
        init, apply = policy(params)
        episode = rollout(env, init, apply, key)
        return episode, episode_metrics(episode)

    return jax.vmap(one)(keys)
