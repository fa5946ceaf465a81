"""Wrappers of a uavjax environment: a batched auto-resetting :class:`VectorEnv` (brax's
``AutoResetWrapper`` would repeat the first reset's start and noise keys every episode; this one resets
with a fresh key from each env's own stream) and the base of an action-changing disturbance.
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper


class VectorEnv(Wrapper):
    """``num_envs`` copies of ``env`` stepped together; finished episodes restart at once, ``step``
    returning the new episode's ``obs`` with the old one's last ``reward`` and ``done`` = 1, and the
    old last observation in ``info["final_obs"]`` (for a time-limit bootstrap)."""

    def __init__(self, env: Env, num_envs: int):
        super().__init__(env)
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs = {num_envs!r} is invalid: allowed an integer >= 1")
        self.num_envs = num_envs

    def reset(self, rng: jax.Array) -> State:
        state = jax.vmap(self.env.reset)(jax.random.split(rng, self.num_envs))
        state.info["final_obs"] = state.obs
        return state

    def step(self, state: State, action: jax.Array) -> State:
        expected = (self.num_envs, self.env.action_size)
        if action.shape != expected:
            raise ValueError(f"action must have shape {expected} for {self.num_envs} environments, "
                             f"got shape {action.shape}")
        info = {k: v for k, v in state.info.items() if k != "final_obs"}
        stepped = jax.vmap(self.env.step)(state.replace(info=info), action)
        done = stepped.done.astype(bool)

        def restart(s: State) -> State:
            keys = jax.vmap(lambda k: jax.random.split(k))(s.info["rng"])
            fresh = jax.vmap(self.env.reset)(keys[:, 0])
            fresh.info["rng"] = keys[:, 1]

            pick = lambda new, old: where_leading(done, new, old)  # noqa: E731

            return s.replace(
                pipeline_state=jax.tree.map(pick, fresh.pipeline_state, s.pipeline_state),
                obs=pick(fresh.obs, s.obs),
                info={**s.info, **jax.tree.map(pick, {k: fresh.info[k] for k in s.info}, s.info),
                      # The finished episode's flags stay visible for this step.
                      "truncation": s.info["truncation"],
                      "nonfinite_action": s.info["nonfinite_action"]},
            )

        # Episodes of a batch usually end together: skip the reset draws on the other steps.
        restarted = jax.lax.cond(jnp.any(done), restart, lambda s: s, stepped)
        restarted.info["final_obs"] = stepped.obs
        return restarted


def where_leading(mask: jax.Array, new: Any, old: Any) -> Any:
    """``new`` where ``mask`` (bool ``(B,)`` or ``()``) else ``old``, along the leaves' leading axes."""
    return jax.tree.map(lambda n, o: jnp.where(mask.reshape(mask.shape + (1,) * (o.ndim - mask.ndim)), n, o),
                        new, old)


class ActionWrapper(Wrapper):
    """``env`` whose ``step`` executes ``self.action(state, action)`` (pure); the rest passes through."""

    def action(self, state: State, action: jax.Array) -> jax.Array:
        raise NotImplementedError

    def step(self, state: State, action: jax.Array) -> State:
        return self.env.step(state, self.action(state, action))
