"""Scores of a policy on the quadrotor task: episodes as one ``lax.scan``, crashes counted.

Errors are the docs/task.md §4 post-step pairs (per-axis MAE and RMSE, "overall" the axis mean). A
crashed episode (terminated by the env, which then keeps falling) has meaningless errors, so
:func:`evaluate` averages them over the episodes that did not crash and reports the crashes beside.
"""
from __future__ import annotations

from typing import Any, Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env

from uavjax import metrics as metrics_lib
from uavjax.evaluation import PolicyApply, PolicyInit


class QuadEpisode(NamedTuple):
    """One episode's post-step record, each ``(N, ·)`` (leading batch axes when vmapped)."""

    position: jax.Array
    velocity: jax.Array
    target_position: jax.Array
    target_velocity: jax.Array
    action: jax.Array
    reward: jax.Array
    crashed: jax.Array           # 1.0 at the step that terminated the episode
    nonfinite_action: jax.Array


def rollout(env: Env, init: PolicyInit, apply: PolicyApply, key: jax.Array,
            num_steps: int | None = None, state=None) -> QuadEpisode:
    """One episode of ``env`` under the policy from ``env.reset(key)`` (or ``state``); jittable."""
    num_steps = env.config.episode_steps if num_steps is None else num_steps
    state = env.reset(key) if state is None else state
    carry = init(state.obs)

    def body(c, _):
        state, carry = c
        action, carry = apply(carry, state.obs)
        state = env.step(state, action)
        return (state, carry), QuadEpisode(
            position=state.pipeline_state.position, velocity=state.pipeline_state.velocity,
            target_position=state.info["target_position"],
            target_velocity=state.info["target_velocity"], action=action, reward=state.reward,
            crashed=state.metrics["crashed"], nonfinite_action=state.info["nonfinite_action"])

    return jax.lax.scan(body, (state, carry), None, length=num_steps)[1]


def episode_scores(episode: QuadEpisode) -> dict:
    """Per episode: docs/task.md §4 metrics, ``crashed``, ``crash_step`` (N if none), ``return`` to it."""
    out = metrics_lib.tracking_metrics(episode.position, episode.velocity,
                                       episode.target_position, episode.target_velocity)
    crashed = jnp.max(episode.crashed, axis=-1)
    n = episode.crashed.shape[-1]
    crash_step = jnp.where(crashed > 0, jnp.argmax(episode.crashed, axis=-1), n)
    alive = jnp.arange(n) <= crash_step[..., None]
    out["crashed"] = crashed
    out["crash_step"] = crash_step
    out["return"] = jnp.sum(jnp.where(alive, episode.reward, 0.0), axis=-1)
    return out


def evaluate(env: Env, init: PolicyInit, apply: PolicyApply, *, num_episodes: int = 1, seed: int = 0,
             num_steps: int | None = None) -> dict[str, Any]:
    """Scores of ``(init, apply)`` on ``env`` over ``num_episodes`` (keys split from ``seed``) in one
    program: ``{"position", "velocity"}`` errors averaged over the episodes that did not crash (NaN if
    none), ``return`` over all, ``crashes``, ``episodes`` and ``crash_steps``."""
    keys = jax.random.split(jax.random.key(seed), num_episodes)

    @jax.jit
    def run(keys):
        return episode_scores(jax.vmap(lambda k: rollout(env, init, apply, k, num_steps))(keys))

    return _summary(jax.device_get(run(keys)), num_episodes)


def _summary(scores, num_episodes: int) -> dict[str, Any]:
    ok = np.asarray(scores["crashed"]) == 0

    def mean_ok(x):
        x = np.asarray(x, np.float64)
        return float(np.mean(x[ok])) if ok.any() else float("nan")

    out = {q: jax.tree.map(mean_ok, scores[q]) for q in ("position", "velocity")}
    out["return"] = float(np.mean(scores["return"]))
    out["crashes"] = int(np.sum(~ok))
    out["episodes"] = int(num_episodes)
    out["crash_steps"] = [int(s) for s in np.asarray(scores["crash_step"])[~ok]]
    return out


def evaluate_references(env, policy, references: Mapping[str, Any], *, num_episodes: int = 1,
                        seed: int = 0, num_steps: int | None = None) -> dict[str, dict[str, Any]]:
    """:func:`evaluate` on each of ``references`` (name → ``Harmonic``) in one program, with the same
    keys for each; ``env`` must read its reference from the state (``reference_distribution="train"``)
    and ``policy(reference) -> (init, apply)`` (an oracle uses it). Returns name → summary."""
    if env.config.reference_distribution != "train":
        raise ValueError("evaluate_references needs an env that reads the reference from its state "
                         "(reference_distribution='train')")
    names = list(references)
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *[references[n] for n in names])
    keys = jax.random.split(jax.random.key(seed), num_episodes)

    def episode(reference, key):
        param_key, init_key, noise_key = jax.random.split(key, 3)
        params = env.sample_params(param_key)
        state = env.reset_to(env.initial_state(init_key, reference, params), reference, params,
                             noise_key)
        init, apply = policy(reference)
        return rollout(env, init, apply, key, num_steps, state=state)

    @jax.jit
    def run(stacked, keys):
        per_reference = jax.vmap(lambda ref: jax.vmap(lambda k: episode(ref, k))(keys))
        return episode_scores(per_reference(stacked))

    scores = jax.device_get(run(stacked, keys))
    return {name: _summary(jax.tree.map(lambda x, i=i: np.asarray(x)[i], scores), num_episodes)
            for i, name in enumerate(names)}


__all__ = ["QuadEpisode", "episode_scores", "evaluate", "evaluate_references", "rollout"]
