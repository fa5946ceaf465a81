"""Episodes of a policy, compiled as one ``lax.scan``, and their SPEC §4 metrics.

The one key convention of every evaluation in this project: episode ``j`` of a condition runs from
``env.reset(PRNGKey(seeds[j]))`` (:func:`episode_keys`); the key draws the start (for random starts)
and every noise of the episode. :func:`evaluate_episodes` runs one policy on a batch of such keys;
callers ``jax.vmap`` it over policies (stacked parameters) or references.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
from brax.envs.base import Env

from uavjax import metrics as metrics_lib
from uavjax.envs.wrappers import where_leading

# A policy in functional form: ``init(first_obs) -> carry`` and ``apply(carry, obs) -> (action, carry)``,
# both on one observation of shape (15,). Learned policies and classical controllers share this form.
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

    ``hold_after_done``: once a step ends the episode (``done``), every later step keeps that state
    (for tasks whose episodes terminate early, e.g. the quadrotor's crash: the record then repeats
    the state of the crash, so its errors count for the rest of the episode, with reward 0, and a
    vehicle that tumbles after the crash cannot overflow the integration)."""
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
    """SPEC §4 metrics of an :class:`Episode` (see :func:`uavjax.metrics.tracking_metrics`)."""
    out = metrics_lib.tracking_metrics(episode.position, episode.velocity,
                                       episode.target_position, episode.target_velocity)
    out["return"] = jnp.sum(episode.reward, axis=-1)
    return out


def episode_keys(seeds: Sequence[int]) -> jax.Array:
    """``[E, 2]`` keys: ``PRNGKey(s)`` for each noise seed ``s`` (the one key convention)."""
    return jnp.stack([jax.random.PRNGKey(s) for s in seeds])


def evaluate_episodes(env: Env, policy: Callable[[Any], tuple[PolicyInit, PolicyApply]], params: Any,
                      keys: jax.Array) -> tuple[Episode, dict]:
    """One episode of ``policy(params)`` per key ``[E, 2]``: the :class:`Episode` records and their
    :func:`episode_metrics`, each with a leading axis ``E``; pure and jittable (``policy`` maps
    parameters to an ``(init, apply)`` pair, e.g. ``Policy.functional``; ``params`` may be traced)."""

    def one(key):
        init, apply = policy(params)
        episode = rollout(env, init, apply, key)
        return episode, episode_metrics(episode)

    return jax.vmap(one)(keys)
