"""Wrappers of a uavjax environment: a batched, auto-resetting form, and the base of a wrapper that
changes the executed action (a disturbance the evaluation suite applies, docs/extending.md).

brax's own ``AutoResetWrapper`` swaps in the state cached at the first reset, so random starts and
noise keys would repeat every episode. :class:`VectorEnv` instead calls ``reset`` again with a fresh
key derived from each finished environment's own key stream.
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper


class VectorEnv(Wrapper):
    """``num_envs`` copies of ``env`` stepped together; finished episodes restart at once.

    ``step`` returns, for an environment whose episode just ended, the *new* episode's first
    ``obs`` and ``pipeline_state`` together with the old episode's last ``reward`` and ``done`` = 1;
    the old episode's last observation is kept in ``info["final_obs"]`` (equal to ``obs`` otherwise),
    which is what a time-limit bootstrap needs.
    """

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
    """``new`` where ``mask`` else ``old``, leaf by leaf over two pytrees of the same structure;
    ``mask`` (bool, shape ``(B,)`` or ``()``) selects along the leaves' leading axes (whole
    environments of a batch, or a whole unbatched state)."""
    return jax.tree.map(lambda n, o: jnp.where(mask.reshape(mask.shape + (1,) * (o.ndim - mask.ndim)), n, o),
                        new, old)


class ActionWrapper(Wrapper):
    """``env`` whose ``step`` executes ``self.action(state, action)`` instead of ``action``.

    Everything else (``reset``, ``reset_to``, ``initial_state``, ``config``, the reference) passes
    through to the wrapped environment, so the evaluation programs of :mod:`uavjax.suite` run a
    wrapped environment unchanged. Subclass and define :meth:`action` (pure and jittable; ``state``
    is the pre-step state, e.g. ``state.info["step"]`` its index).
    """

    def action(self, state: State, action: jax.Array) -> jax.Array:
        raise NotImplementedError

    def step(self, state: State, action: jax.Array) -> State:
        return self.env.step(state, self.action(state, action))
