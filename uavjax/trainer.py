"""The training program: warm-up, behaviour cloning and online TD3 as nested ``lax.scan``s.

``make_train(config)`` returns a :class:`Trainer` of pure functions (BC ``pretrain``, then chunks of
rounds of ``num_envs`` parallel episodes with updates after each step); the schedule counters are the
same for every vmapped seed, so the warm-up and policy-delay branches stay real conditionals.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from uavjax import evaluation, replay
from uavjax.agents.td3 import Agent, AgentState, Demonstrations, make_agent
from uavjax.config import Hyperparams, TrainConfig
from uavjax.envs.tasks import task_of
from uavjax.envs.wrappers import where_leading
from uavjax.experts import ExpertDataset, sample_demonstrations


@struct.dataclass
class TrainState:
    """Everything a run needs to continue: a checkpoint saves exactly this."""

    agent: AgentState
    replay: replay.ReplayState
    expert: ExpertDataset
    hp: Hyperparams
    key: jax.Array  # raw uint32[2] key (checkpoints store it as plain data)


class RoundLog(NamedTuple):
    """Per round (``num_envs`` episodes): returns and update statistics, counted inside the branches."""

    return_mean: jax.Array
    return_std: jax.Array
    critic_loss: jax.Array
    actor_loss: jax.Array
    q_mean: jax.Array
    nonfinite: jax.Array  # 1.0 if any action, loss or parameter was non-finite in the round
    critic_updates: jax.Array  # int32
    actor_updates: jax.Array   # int32
    random_steps: jax.Array    # int32


class EvalLog(NamedTuple):
    """Deterministic evaluation at a chunk's end (training task, from rest, no noise)."""

    position_mae: jax.Array       # overall (mean of axes)
    position_rmse: jax.Array
    velocity_mae: jax.Array
    return_: jax.Array


def window_policy(agent: Agent, actor_params, dt: float | None = None) -> tuple[Callable, Callable]:
    """The actor as ``(init, apply)`` on single observations, the window of the last k observations as
    the carry (k copies of the first at reset, docs/task.md §2); ``dt``: a sample time to run at."""
    if dt is not None:
        agent = agent.at_dt(dt)

    def init(first_obs):
        return jnp.repeat(first_obs[..., None, :], agent.window, axis=-2)

    def apply(window, obs):
        window = jnp.concatenate([window[..., 1:, :], obs[..., None, :]], axis=-2)
        return agent.act(actor_params, window), window

    return init, apply


def ramped_hyperparams(config: TrainConfig, hp: Hyperparams, global_step) -> Hyperparams:
    """``hp`` with ``actor_lr`` at lockstep step ``g`` times the ramp ``clip((g - g0 + 1) / ramp, 0, 1)``
    (``g0 = warmup_steps + actor_freeze_steps``: a critic that has just learned Q's action dependence is
    steep, so the actor starts slowly) and the decay ``1 - (1 - f) · clip((g - g1) / (T - g1), 0, 1)``
    (``f = actor_lr_final_fraction``, ``g1 = g0 + ramp``, ``T`` the last step)."""
    if config.actor_lr_ramp_steps == 0 and config.actor_lr_final_fraction == 1.0:
        return hp
    g = jnp.asarray(global_step, jnp.float32)
    g0 = config.warmup_steps + config.actor_freeze_steps
    scale = jnp.float32(1.0)
    if config.actor_lr_ramp_steps:
        scale = jnp.clip((g - g0 + 1) / config.actor_lr_ramp_steps, 0.0, 1.0)
    if config.actor_lr_final_fraction != 1.0:
        g1 = g0 + config.actor_lr_ramp_steps
        span = max(config.total_steps - 1 - g1, 1)
        scale = scale * (1.0 - (1.0 - config.actor_lr_final_fraction) * jnp.clip((g - g1) / span, 0.0, 1.0))
    return hp.replace(actor_lr=hp.actor_lr * scale.astype(jnp.float32))


def exploration_scales(key: jax.Array, num_envs: int, low, high) -> jax.Array:
    """``[num_envs, 1]`` exploration stds uniform in ``[low, high]`` (FastTD3's mixed scales)."""
    return low + jax.random.uniform(key, (num_envs, 1)) * (high - low)


def _finite(tree) -> jax.Array:
    leaves = jax.tree.leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


@dataclasses.dataclass(frozen=True)
class Trainer:
    config: TrainConfig
    agent: Agent
    env: Any        # the task's brax Env (uavjax.envs.tasks)
    eval_env: Any
    init: Callable[[jax.Array, ExpertDataset], TrainState]
    pretrain: Callable[[TrainState], tuple[TrainState, jax.Array]]
    run_chunk: Callable[[TrainState, jax.Array], tuple[TrainState, tuple[RoundLog, EvalLog]]]
    evaluate: Callable[[Any], EvalLog]
    train: Callable[[jax.Array, ExpertDataset], tuple[TrainState, Any]]


def make_train(config: TrainConfig) -> Trainer:
    """The pure functions of one run of ``config``; see the module docstring for their nesting."""
    agent = make_agent(config)
    task = task_of(config.env)
    env = task.make_env(config.training_env())
    eval_env = task.make_env(config.env.evaluation_config())
    n_envs, k, steps = config.num_envs, config.window, config.env.episode_steps

    def init(key: jax.Array, expert: ExpertDataset) -> TrainState:
        agent_key, key = jax.random.split(key)
        return TrainState(
            agent=agent.init(agent_key),
            replay=replay.init(config.buffer_steps, n_envs, agent.observation_size, agent.action_size),
            expert=expert, hp=config.hyperparams(), key=key)

    def pretrain(state: TrainState):
        if not config.uses_bc or config.bc_steps == 0:
            return state, jnp.zeros((0,), jnp.float32)

        def bc_step(agent_state, key):
            demos = sample_demonstrations(state.expert, key, config.bc_batch_size, k)
            return agent.update_bc(agent_state, demos, state.hp)

        key, bc_key = jax.random.split(state.key)
        agent_state, losses = jax.lax.scan(bc_step, state.agent,
                                           jax.random.split(bc_key, config.bc_steps))
        # The online phase starts with fresh Adam moments: the BC gradients' scale is not the RL one.
        agent_state = agent_state.replace(actor_opt=jax.tree.map(jnp.zeros_like, agent_state.actor_opt))
        return state.replace(agent=agent_state, key=key), losses

    def evaluate(actor_params) -> EvalLog:
        init_fn, apply_fn = window_policy(agent, actor_params)
        episode = evaluation.rollout(eval_env, init_fn, apply_fn, jax.random.PRNGKey(0),
                                     hold_after_done=task.can_terminate)
        m = evaluation.episode_metrics(episode)
        return EvalLog(position_mae=m["position"]["mae"]["overall"],
                       position_rmse=m["position"]["rmse"]["overall"],
                       velocity_mae=m["velocity"]["mae"]["overall"],
                       return_=m["return"])

    def updates(agent_state: AgentState, state: TrainState, key, first_update, actor_on, hp):
        """``updates_per_step`` critic updates, with an actor update after every ``delay``-th."""

        def one(agent_state, x):
            j, key = x
            sample_key, target_key, demo_key = jax.random.split(key, 3)
            batch = replay.sample(state.replay, sample_key, config.batch_size, k, config.n_step,
                                  state.hp.gamma)
            if config.bc_regularisation != "none":
                demos = sample_demonstrations(state.expert, demo_key, config.batch_size, k)
            else:
                demos = None
            agent_state, stats = agent.update(agent_state, batch, demos, hp, target_key,
                                              first_update + j, actor_on)
            return agent_state, (*stats, jnp.int32(1))  # + the critic update that ran

        js = jnp.arange(config.updates_per_step)
        return jax.lax.scan(one, agent_state, (js, jax.random.split(key, config.updates_per_step)))

    def run_round(state: TrainState, round_index):
        key, reset_key, loop_key = jax.random.split(state.key, 3)
        if config.per_env_noise:  # a further split only here: the constant-noise keys stay as they were
            key, noise_key = jax.random.split(key)
            noise_std = exploration_scales(noise_key, n_envs, state.hp.exploration_noise_min,
                                           state.hp.exploration_noise)
        else:
            noise_std = state.hp.exploration_noise
        env_state = jax.vmap(env.reset)(jax.random.split(reset_key, n_envs))
        window = jnp.repeat(env_state.obs[:, None, :], k, axis=1)

        def env_step(carry, x):
            state, env_state, window, ret = carry
            t, key = x
            act_key, update_key = jax.random.split(key)
            global_step = round_index * steps + t
            action = agent.explore(state.agent.actor, window, act_key, noise_std)
            random_step = jnp.int32(0)
            if config.random_warmup:
                uniform = jax.random.uniform(act_key, action.shape, minval=-agent.action_bound,
                                             maxval=agent.action_bound)
                random_step = (global_step < config.warmup_steps).astype(jnp.int32)
                action = jnp.where(random_step > 0, uniform, action)
            next_state = jax.vmap(env.step)(env_state, action)
            reward, terminal = next_state.reward, None
            if task.can_terminate:
                terminal = next_state.done * (1.0 - next_state.info["truncation"])
            buffer = replay.add(state.replay, obs=env_state.obs, action=action,
                                reward=next_state.reward, next_obs=next_state.obs,
                                done=next_state.done, step=env_state.info["step"], terminal=terminal)
            state = state.replace(replay=buffer)
            first_update = (global_step - config.warmup_steps) * config.updates_per_step
            skipped = ((jnp.full((config.updates_per_step,), jnp.nan),) * 3
                       + (jnp.zeros((config.updates_per_step,), jnp.int32),) * 2)

            agent_state, (critic_loss, actor_loss, q_mean, actor_updated, critic_updated) = (
                jax.lax.cond(
                    global_step >= config.warmup_steps,
                    lambda s: updates(s, state, update_key, first_update,
                                      global_step >= config.warmup_steps + config.actor_freeze_steps,
                                      ramped_hyperparams(config, state.hp, global_step)),
                    lambda s: (s, skipped), state.agent))
            state = state.replace(agent=agent_state)
            window = jnp.concatenate([window[:, 1:], next_state.obs[:, None]], axis=1)
            if task.can_terminate:
                # A terminated env restarts at once, so every lockstep step is experience; the replay's
                # step index keeps windows and n-step sums inside each episode.
                restart = terminal > 0

                def restarted(carry):
                    next_state, window = carry
                    fresh = jax.vmap(env.reset)(jax.random.split(jax.random.fold_in(act_key, 1), n_envs))
                    return (where_leading(restart, fresh, next_state),
                            where_leading(restart, jnp.repeat(fresh.obs[:, None], k, axis=1), window))

                # Crashes are rare once a policy flies: skip the reset draws on the other steps.
                next_state, window = jax.lax.cond(jnp.any(restart), restarted, lambda c: c,
                                                  (next_state, window))
            bad = jnp.any(next_state.info["nonfinite_action"] > 0) | ~jnp.all(jnp.isfinite(action))
            stats = (critic_loss, actor_loss, q_mean, bad, jnp.sum(critic_updated),
                     jnp.sum(actor_updated), random_step)
            return (state, next_state, window, ret + reward), stats

        xs = (jnp.arange(steps), jax.random.split(loop_key, steps))
        init_carry = (state.replace(key=key), env_state, window, jnp.zeros(n_envs))
        (state, _, _, returns), (critic_loss, actor_loss, q_mean, bad, critic_updates,
                                 actor_updates, random_steps) = jax.lax.scan(env_step, init_carry, xs)
        nanmean = lambda x: jnp.nanmean(x) if x.size else jnp.float32(jnp.nan)  # noqa: E731
        finite = _finite(state.agent.actor) & _finite(state.agent.critic)
        finite &= ~jnp.any(jnp.isinf(critic_loss)) & ~jnp.any(jnp.isinf(actor_loss))
        log = RoundLog(return_mean=jnp.mean(returns), return_std=jnp.std(returns),
                       critic_loss=nanmean(critic_loss), actor_loss=nanmean(actor_loss),
                       q_mean=nanmean(q_mean),
                       nonfinite=(jnp.any(bad) | ~finite).astype(jnp.float32),
                       critic_updates=jnp.sum(critic_updates), actor_updates=jnp.sum(actor_updates),
                       random_steps=jnp.sum(random_steps))
        return state, log

    def run_chunk(state: TrainState, chunk) -> tuple[TrainState, tuple[RoundLog, EvalLog]]:
        rounds = chunk * config.rounds_per_chunk + jnp.arange(config.rounds_per_chunk)
        state, logs = jax.lax.scan(run_round, state, rounds)
        return state, (logs, evaluate(state.agent.actor))

    def train(key: jax.Array, expert: ExpertDataset):
        state, bc_losses = pretrain(init(key, expert))

        def chunk_body(state, chunk):
            return run_chunk(state, chunk)

        state, (round_logs, eval_logs) = jax.lax.scan(chunk_body, state, jnp.arange(config.num_chunks))
        return state, {"bc_loss": bc_losses, "rounds": round_logs, "eval": eval_logs}

    return Trainer(config=config, agent=agent, env=env, eval_env=eval_env, init=init,
                   pretrain=pretrain, run_chunk=run_chunk, evaluate=evaluate, train=train)
