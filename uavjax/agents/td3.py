"""DDPG, TD3 and their LSTM / behaviour-cloning variants as pure update functions.

A static :class:`Agent` acts on an :class:`AgentState`; the sweepable numbers arrive as a
:class:`~uavjax.config.Hyperparams` pytree at every call, so they may differ per vmapped seed.
Updates (Fujimoto et al. 2018; paper Algorithm 1)::

    a' = clip(π'(s') + clip(N(0, σ̃), -c, c), -5, 5)
    y  = r + γ · m · min_i Q'_i(s', a'),   m = 1 - terminal (docs/task.md §2) or 1 - d (the paper's)
    L_Q = Σ_i mean (Q_i(s, a) - y)²,   L_π = -mean Q_1(s, π(s)) every policy_delay-th update
    θ' ← τ θ + (1 - τ) θ'

DDPG: one critic, ``σ̃ = 0``, ``policy_delay = 1``. ``value_scale = c > 0`` makes the critics fit
``h(Q / c)`` (:func:`squash`), target ``h((r + γ c h⁻¹(min_i z'_i)) / c)``.
"""
from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from uavjax.config import Hyperparams, TrainConfig
from uavjax.envs.tasks import task_of
from uavjax.networks import Critic, LSTMActor, MLPActor, window_inputs
from uavjax.replay import Batch


@struct.dataclass
class AgentState:
    actor: Any
    actor_target: Any
    critic: Any          # parameters of all critics, stacked on a leading axis
    critic_target: Any
    actor_opt: Any       # optax.scale_by_adam state (the learning rate is applied from Hyperparams)
    critic_opt: Any


Transitions = Batch
"""A minibatch of windows as :func:`uavjax.replay.sample` draws it (:class:`uavjax.replay.Batch`):
``obs_window``/``next_obs_window`` ``[B, k, obs]``, ``action [B, act]``, ``reward [B]``, ``done [B]``,
optional ``horizon`` (n-step samples) and ``terminal``."""


class Demonstrations(NamedTuple):
    """Expert windows ``[B, k, 15]`` and the expert's actions ``[B, 6]``."""

    obs_window: jax.Array
    action: jax.Array


_ADAM = optax.scale_by_adam()


def _apply_adam(params, grads, opt_state, lr):
    updates, opt_state = _ADAM.update(grads, opt_state, params)
    params = jax.tree.map(lambda p, u: p - lr * u, params, updates)
    return params, opt_state


def _soft_update(target, online, tau):
    return jax.tree.map(lambda t, o: tau * o + (1.0 - tau) * t, target, online)


# R2D2's value transform (Pohlen et al. 2018): h compresses large |Q| like a square root, stays
# linear near zero, and eps keeps its inverse Lipschitz.
VALUE_TRANSFORM_EPS = 1e-3


def squash(x: jax.Array, scale: float) -> jax.Array:
    """``h(x / c) = sign(y)(sqrt(|y| + 1) - 1) + ε y`` with ``y = x / c`` (``c = scale``), written as
    ``sign(y)|y| / (sqrt(|y| + 1) + 1) + ε y`` so that small values keep their float32 precision."""
    y = x / scale
    return y / (jnp.sqrt(jnp.abs(y) + 1.0) + 1.0) + VALUE_TRANSFORM_EPS * y


def unsquash(z: jax.Array, scale: float) -> jax.Array:
    """The inverse of :func:`squash`, without cancellation: ``s = sqrt((1 + 2ε)² + 4ε|z|)``,
    ``r = 2|z|(1 - 2ε / (1 + 2ε + s)) / (s + 1)``, ``x = c · sign(z) r (r + 2)``."""
    eps = VALUE_TRANSFORM_EPS
    a = jnp.abs(z)
    s = jnp.sqrt((1.0 + 2.0 * eps) ** 2 + 4.0 * eps * a)
    r = 2.0 * a * (1.0 - 2.0 * eps / (1.0 + 2.0 * eps + s)) / (s + 1.0)
    return scale * jnp.sign(z) * r * (r + 2.0)


@dataclasses.dataclass(frozen=True)
class Agent:
    """Static part of an agent: which networks and which update variant."""

    actor: nn.Module
    critic: nn.Module
    num_critics: int
    policy_delay: int
    critic_input: str          # "own" | "actor_features" (LSTM actors only)
    bc_regularisation: str     # "none" | "weighted" | "td3bc" | "qfilter"
    bootstrap_truncation: bool
    window: int
    target_update: str = "with_actor"   # "with_actor" | "every_update"
    value_scale: float = 0.0            # c of the value transform; 0: the critics fit Q itself
    critic_history: str = "full"        # "full" | "target" (uavjax.networks.window_inputs)
    observation_size: int = 15          # the task's (uavjax.envs.tasks.Task): the paper's by default
    action_size: int = 6
    action_bound: float = 5.0

    def at_dt(self, dt: float) -> "Agent":
        """The same agent with networks that run at sample time ``dt`` (parameters unchanged)."""
        return dataclasses.replace(self, actor=self.actor.clone(dt=float(dt)))

    def init(self, key: jax.Array) -> AgentState:
        actor_key, critic_key = jax.random.split(key)
        window = jnp.zeros((1, self.window, self.observation_size), jnp.float32)
        actor = self.actor.init(actor_key, window)
        inputs = self.critic_inputs(actor, window)
        action = jnp.zeros((1, self.action_size), jnp.float32)
        critic = jax.vmap(lambda k: self.critic.init(k, inputs, action))(
            jax.random.split(critic_key, self.num_critics))
        # Targets are copies, not the same buffers (buffer donation would break otherwise).
        copy = lambda tree: jax.tree.map(jnp.array, tree)  # noqa: E731
        return AgentState(actor=actor, actor_target=copy(actor), critic=critic,
                          critic_target=copy(critic), actor_opt=_ADAM.init(actor),
                          critic_opt=_ADAM.init(critic))

    def act(self, actor_params, obs_window: jax.Array) -> jax.Array:
        """Deterministic action ``π(window)`` in ``[-bound, bound]^A`` for windows ``(..., k, obs)``."""
        return self.actor.apply(actor_params, obs_window)

    def explore(self, actor_params, obs_window, key, noise_std) -> jax.Array:
        """``clip(π(window) + N(0, σ²), -bound, bound)``: the behaviour policy."""
        action = self.act(actor_params, obs_window)
        noise = noise_std * jax.random.normal(key, action.shape)
        return jnp.clip(action + noise, -self.action_bound, self.action_bound)

    def _critic_features(self, actor_params, obs_window):
        """The critic's input: the actor's LSTM state (``actor_features``, differentiable) or its own encoding."""
        if self.critic_input == "actor_features":
            return self.actor.apply(actor_params, obs_window, method="encode")
        return window_inputs(obs_window, self.actor.dt, self.actor.input_scale, self.critic_history)

    def critic_inputs(self, actor_params, obs_window):
        """The critic's input as the critic's own loss sees it (no gradient into the actor)."""
        return jax.lax.stop_gradient(self._critic_features(actor_params, obs_window))

    def q_values(self, critic_params, inputs, action) -> jax.Array:
        """``[num_critics, B]`` values of all critics."""
        return jax.vmap(self.critic.apply, in_axes=(0, None, None))(critic_params, inputs, action)

    def target_action(self, actor_target_params, next_obs_window, hp: Hyperparams, key) -> jax.Array:
        """``clip(π'(s') + clip(N(0, σ̃²), -c, c), -5, 5)``: target policy smoothing."""
        next_action = self.act(actor_target_params, next_obs_window)
        noise = jnp.clip(hp.target_noise * jax.random.normal(key, next_action.shape),
                         -hp.target_noise_clip, hp.target_noise_clip)
        return jnp.clip(next_action + noise, -self.action_bound, self.action_bound)

    def td_target(self, state: AgentState, batch: Transitions, hp: Hyperparams, key) -> jax.Array:
        """``y = r + γ · m · min_i Q'_i(s', a')`` (``m = 1`` or ``1 - d``, see the module docstring);
        for n-step samples ``r`` is the discounted n-step reward and ``γ`` becomes ``γ^horizon``."""
        next_action = self.target_action(state.actor_target, batch.next_obs_window, hp, key)
        next_inputs = self.critic_inputs(state.actor, batch.next_obs_window)
        next_q = jnp.min(self.q_values(state.critic_target, next_inputs, next_action), axis=0)
        if self.value_scale:
            next_q = unsquash(next_q, self.value_scale)
        if not self.bootstrap_truncation:
            mask = 1.0 - batch.done
        else:  # bootstrap through time limits, never past a termination
            mask = 1.0 if getattr(batch, "terminal", None) is None else 1.0 - batch.terminal
        discount = hp.gamma if batch.horizon is None else jnp.power(hp.gamma, batch.horizon)
        target = batch.reward + discount * mask * next_q
        if self.value_scale:
            target = squash(target, self.value_scale)
        return jax.lax.stop_gradient(target)

    def critic_loss(self, critic_params, state, batch, target):
        inputs = self.critic_inputs(state.actor, batch.obs_window)
        q = self.q_values(critic_params, inputs, batch.action)
        loss = jnp.sum(jnp.mean(jnp.square(q - target[None]), axis=-1))
        if self.value_scale:  # report Q itself, not h(Q / c)
            q = unsquash(q, self.value_scale)
        return loss, jnp.mean(q)

    def actor_loss(self, actor_params, critic_params, batch: Transitions,
                   demos: Demonstrations | None, hp: Hyperparams):
        """``-mean Q_1`` (Algorithm 1); ``weighted``: ``λ_bc·L_BC - (1-λ_bc)·mean Q_1``; ``td3bc``:
        ``L_BC - α·mean Q_1 / mean|Q_1|`` (Fujimoto & Gu 2021, normaliser fixed); ``qfilter``: ``td3bc``
        with L_BC kept only where ``Q_1(s_j, a*_j) > Q_1(s_j, π(s_j))`` (Nair et al. 2018)."""
        action = self.act(actor_params, batch.obs_window)
        inputs = self._critic_features(actor_params, batch.obs_window)
        q = self.q_values(critic_params, inputs, action)[0]
        if self.bc_regularisation == "none":
            return -jnp.mean(q)
        demo_action = self.act(actor_params, demos.obs_window)  # once, for the filter and L_BC
        errors = bc_errors(demo_action, demos.action)
        if self.bc_regularisation == "qfilter":
            errors = q_filter(self, actor_params, critic_params, demos, demo_action) * errors
        bc = jnp.mean(errors)
        if self.bc_regularisation == "weighted":
            return hp.bc_weight * bc - (1.0 - hp.bc_weight) * jnp.mean(q)
        scale = hp.td3bc_alpha / jax.lax.stop_gradient(jnp.mean(jnp.abs(q)) + 1e-6)
        return bc - scale * jnp.mean(q)

    def update_critic(self, state: AgentState, batch: Transitions, hp: Hyperparams, key):
        target = self.td_target(state, batch, hp, key)
        (loss, q_mean), grads = jax.value_and_grad(self.critic_loss, has_aux=True)(
            state.critic, state, batch, target)
        critic, critic_opt = _apply_adam(state.critic, grads, state.critic_opt, hp.critic_lr)
        state = state.replace(critic=critic, critic_opt=critic_opt)
        if self.target_update == "every_update":
            state = state.replace(critic_target=_soft_update(state.critic_target, critic, hp.tau))
        return state, {"critic_loss": loss, "q_mean": q_mean}

    def update_actor(self, state: AgentState, batch: Transitions, demos, hp: Hyperparams):
        loss, grads = jax.value_and_grad(self.actor_loss)(state.actor, state.critic, batch, demos, hp)
        actor, actor_opt = _apply_adam(state.actor, grads, state.actor_opt, hp.actor_lr)
        state = state.replace(actor=actor, actor_opt=actor_opt,
                              actor_target=_soft_update(state.actor_target, actor, hp.tau))
        if self.target_update == "with_actor":
            state = state.replace(critic_target=_soft_update(state.critic_target, state.critic, hp.tau))
        return state, loss

    def update(self, state: AgentState, batch: Transitions, demos: Demonstrations | None,
               hp: Hyperparams, key, update_index, actor_on=True):
        """Update ``update_index``: the critics, then every ``policy_delay``-th (and if ``actor_on``) the
        actor and targets; returns the state and ``(critic_loss, actor_loss or NaN, mean Q, actor_updated)``."""
        state, stats = self.update_critic(state, batch, hp, key)
        do_actor = ((update_index + 1) % self.policy_delay == 0) & actor_on
        state, actor_loss, actor_updated = jax.lax.cond(
            do_actor, lambda s: (*self.update_actor(s, batch, demos, hp), jnp.int32(1)),
            lambda s: (s, jnp.float32(jnp.nan), jnp.int32(0)), state)
        return state, (stats["critic_loss"], actor_loss, stats["q_mean"], actor_updated)

    def update_bc(self, state: AgentState, demos: Demonstrations, hp: Hyperparams):
        """One Phase-1 step: ``θ ← θ - α_BC ∇ mean ||π(window) - a*||²``; targets follow the actor."""
        loss, grads = jax.value_and_grad(lambda p: bc_loss(self, p, demos))(state.actor)
        actor, actor_opt = _apply_adam(state.actor, grads, state.actor_opt, hp.bc_lr)
        return state.replace(actor=actor, actor_opt=actor_opt,
                             actor_target=jax.tree.map(jnp.array, actor)), loss


def bc_errors(action: jax.Array, expert_action: jax.Array) -> jax.Array:
    """``[B]`` squared distances ``||a_j - a*_j||²`` (summed over the 6 action elements)."""
    return jnp.sum(jnp.square(action - expert_action), -1)


def bc_loss(agent: Agent, actor_params, demos: Demonstrations) -> jax.Array:
    """``L_BC = mean_j ||π(window_j) - a*_j||²`` (sum over the 6 action elements, mean over the batch)."""
    return jnp.mean(bc_errors(agent.act(actor_params, demos.obs_window), demos.action))


def q_filter(agent: Agent, actor_params, critic_params, demos: Demonstrations,
             demo_action: jax.Array) -> jax.Array:
    """``[B]`` 1.0 where the critic prefers the expert's action, ``Q_1(s_j, a*_j) > Q_1(s_j, π(s_j))``."""
    inputs = agent.critic_inputs(actor_params, demos.obs_window)
    actions = jnp.stack([demos.action, demo_action])
    q = jax.vmap(lambda a: agent.q_values(critic_params, inputs, a)[0])(actions)
    return jax.lax.stop_gradient((q[0] > q[1]).astype(jnp.float32))


def make_agent(config: TrainConfig) -> Agent:
    """The agent that ``config.algorithm`` names, with the config's network sizes."""
    scale = config.actor_init_scale
    task = task_of(config.env)
    io = dict(action_size=task.action_size, action_bound=task.action_bound,
              input_scale=task.input_scale(config.env), init_damping=config.actor_init_damping)
    if config.uses_lstm:
        actor = LSTMActor(lstm_size=config.lstm_size, hidden=config.actor_hidden, dt=config.env.dt,
                          last_layer_scale=scale, **io)
    else:
        actor = MLPActor(hidden=config.actor_hidden, dt=config.env.dt, last_layer_scale=scale, **io)
    return Agent(
        actor=actor,
        critic=Critic(hidden=config.critic_hidden, action_bound=task.action_bound),
        num_critics=config.num_critics,
        policy_delay=config.effective_policy_delay,
        critic_input=config.critic_input if config.uses_lstm else "own",
        bc_regularisation=config.bc_regularisation,
        bootstrap_truncation=config.bootstrap_truncation,
        window=config.window,
        target_update=config.target_update,
        value_scale=float(config.critic_value_scale),
        critic_history=config.critic_history,
        observation_size=task.observation_size(config.env),
        action_size=task.action_size,
        action_bound=task.action_bound,
    )
