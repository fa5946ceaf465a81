"""The core measurement of the training benchmark: one compiled chunk of every algorithm, timed.

See :mod:`experiments.bench.train` for what is measured and how; :func:`bench_chunks` is the
measurement, :func:`bench_config` the benchmark's schedule and :func:`chunk_counts` the number of
updates a chunk of that schedule does.
"""
from __future__ import annotations

import math
import statistics
import time
from typing import Any, Sequence

import numpy as np

DEFAULT_ALGORITHMS = ("ddpg", "td3", "td3_lstm", "td3_bc", "td3_lstm_bc")


# -- configuration and schedule -------------------------------------------------------------------
def bench_config(algorithm: str, chunk_rounds: int = 1, **overrides: Any):
    """The default config of ``algorithm`` with the benchmark's schedule (see the module docstring)."""
    from uavjax import presets

    base = presets.load(algorithm)
    config = base.replace(chunk_rounds=chunk_rounds, **overrides)
    schedule: dict[str, Any] = {}
    if "warmup_steps" not in overrides:
        schedule["warmup_steps"] = math.ceil(config.batch_size / config.num_envs)
    if "actor_freeze_steps" not in overrides:
        schedule["actor_freeze_steps"] = 0
    return config.replace(**schedule) if schedule else config


def chunk_counts(config, chunk: int) -> dict[str, int]:
    """Per seed in chunk ``chunk``: lockstep steps, env-steps, critic and actor updates (the trainer's
    schedule, recomputed here: updates start at ``warmup_steps``; the actor updates after every
    ``effective_policy_delay``-th update once ``warmup_steps + actor_freeze_steps`` have passed)."""
    steps = config.rounds_per_chunk * config.env.episode_steps
    first = chunk * steps
    freeze = config.actor_freeze_steps
    ups, delay = config.updates_per_step, config.effective_policy_delay
    critic = actor = 0
    for g in range(first, first + steps):
        if g < config.warmup_steps:
            continue
        critic += ups
        if g >= config.warmup_steps + freeze:
            u0 = (g - config.warmup_steps) * ups
            actor += sum((u0 + j + 1) % delay == 0 for j in range(ups))
    return {"lockstep_steps": steps, "env_steps": steps * config.num_envs,
            "critic_updates": critic, "actor_updates": actor}


def expert_for(config, num_episodes: int = 16, seed: int = 0):
    """A small expert dataset for BC agents (:func:`uavjax.experts.build` of the observation-only PD
    controller), else the placeholder."""
    from uavjax import experts

    if not config.uses_bc:
        return experts.placeholder()
    return experts.build(config.env, [experts.pd_expert(config.env)], num_episodes, seed=seed,
                         metadata={"source": "pd_observation"})


# -- the measurements -----------------------------------------------------------------------------
def _keys(num_seeds: int):
    from uavjax.runner import seed_keys

    return seed_keys(range(num_seeds))


class InitialStates:
    """``vmap(trainer.init)`` states of one config for any seed count, from one compiled program.

    ``jax.jit(jax.vmap(trainer.init))`` compiles once per seed count, and that compile (threefry
    parameter initialisation) costs about as much as a chunk's; so the benchmark compiles the
    single-seed ``jax.jit(trainer.init)`` once per config and stacks its per-seed states, which is the
    same pytree as the vmapped init (every leaf gets a leading seed axis, the expert included).
    ``compile_s`` is that one compile's time.
    """

    def __init__(self, trainer, expert):
        import jax

        self.expert = expert
        keys = _keys(1)
        t0 = time.perf_counter()
        self._init = jax.jit(trainer.init).lower(keys[0], expert).compile()
        self.compile_s = time.perf_counter() - t0

    def __call__(self, num_seeds: int):
        import jax
        import jax.numpy as jnp

        keys = _keys(num_seeds)
        states = [jax.device_get(self._init(keys[i], self.expert)) for i in range(num_seeds)]
        return jax.tree.map(lambda *xs: jnp.asarray(np.stack(xs)), *states)


def _placed(state):
    """``(state, jit kwargs)``: the seeds' state split over the local devices as the runner splits it
    (:func:`uavjax.programs.seed_sharding`; whole on one device otherwise), and the ``out_shardings``
    that keep every output split the same way."""
    import jax

    from uavjax.programs import seed_sharding

    sharding = seed_sharding(jax.tree.leaves(state)[0].shape[0])
    if sharding is None:
        return jax.block_until_ready(jax.device_put(state)), {}
    return jax.block_until_ready(jax.device_put(state, sharding)), {"out_shardings": sharding}


def _device_count(sharded: dict) -> int:
    return len(sharded["out_shardings"].mesh.devices) if sharded else 1


def executed_counts(round_logs) -> dict[str, list[int]]:
    """Per seed, the critic and actor updates a chunk ran, as its ``RoundLog`` counted them
    (``[seeds, rounds]`` fields summed over the rounds)."""
    return {name: np.asarray(getattr(round_logs, name)).sum(axis=-1).astype(int).tolist()
            for name in ("critic_updates", "actor_updates")}


class ChunkProgram:
    """One config at one seed count: compiled chunk, its state and the chunk counter."""

    def __init__(self, config, num_seeds: int, trainer, init: InitialStates):
        import jax
        import jax.numpy as jnp

        self.config, self.num_seeds = config, num_seeds
        self.state, sharded = _placed(init(num_seeds))
        self.num_devices = _device_count(sharded)
        self._int = lambda c: jnp.asarray(c, jnp.int32)  # noqa: E731
        t0 = time.perf_counter()
        self.compiled = (jax.jit(jax.vmap(trainer.run_chunk, in_axes=(0, None)), donate_argnums=0,
                                 **sharded).lower(self.state, self._int(0)).compile())
        self.compile_s = time.perf_counter() - t0
        self.next_chunk = 0
        self.times: list[float] = []
        self.timed_chunks: list[int] = []
        self.collect_times: list[float] = []
        self.executed: list[dict[str, list[int]]] = []

    def step(self, timed: bool, collect_only: bool = False) -> None:
        """Run the next chunk (timed or not); ``collect_only``: chunk index -1 instead, whose global
        steps are all negative, i.e. before the warm-up ends: the same compiled program with every
        update branch skipped (collection + evaluation only), which leaves the chunk counter alone."""
        import jax

        chunk = -1 if collect_only else self.next_chunk
        t0 = time.perf_counter()
        self.state, logs = self.compiled(self.state, self._int(chunk))
        jax.block_until_ready((self.state, logs))
        elapsed = time.perf_counter() - t0
        if collect_only:
            if np.any(np.asarray(logs[0].critic_updates)) or np.any(np.asarray(logs[0].actor_updates)):
                raise RuntimeError("chunk -1 ran updates: the trainer's schedule changed")
            if timed:
                self.collect_times.append(elapsed)
            return
        self.last_logs = logs
        if timed:
            self.times.append(elapsed)
            self.timed_chunks.append(chunk)
            self.executed.append(executed_counts(logs[0]))
        self.next_chunk += 1

    def result(self) -> dict:
        counts = [chunk_counts(self.config, c) for c in self.timed_chunks]
        c = counts[0]
        if any(x != c for x in counts):
            raise RuntimeError(f"timed chunks differ in their schedule: {counts}")
        for chunk, count, executed in zip(self.timed_chunks, counts, self.executed):
            expected = {k: [count[k]] * self.num_seeds for k in executed}
            if executed != expected:
                raise RuntimeError(f"chunk {chunk} ran {executed} updates per seed (RoundLog), the "
                                   f"benchmark's rates assume {expected}")
        best, median = min(self.times), statistics.median(self.times)
        s = self.num_seeds
        nonfinite = float(np.max(np.asarray(self.last_logs[0].nonfinite)))
        return {
            "algorithm": self.config.algorithm, "critic_input": self.config.critic_input,
            "seeds": s, "devices": self.num_devices, "compile_s": self.compile_s, "times": list(self.times),
            "chunk_s": best, "chunk_s_median": median, **c, "executed": self.executed[-1],
            # per seed / all seeds together, from the best and the median chunk
            "critic_ups": c["critic_updates"] / best, "critic_ups_median": c["critic_updates"] / median,
            "actor_ups": c["actor_updates"] / best,
            "env_sps": c["env_steps"] / best, "env_sps_median": c["env_steps"] / median,
            "total_critic_ups": s * c["critic_updates"] / best,
            "total_env_sps": s * c["env_steps"] / best,
            "nonfinite": nonfinite,
            "collect_s": min(self.collect_times) if self.collect_times else math.nan,
        }


def run_group(programs: Sequence[ChunkProgram], timed_chunks: int, warmup_chunks: int = 1,
              collect_only: bool = False) -> list[dict]:
    """Warm every program up, then time ``timed_chunks`` chunks of each, interleaved (with
    ``collect_only``, each timed chunk is followed by a timed collection-only chunk).

    The warm-up is one collection-only call (it runs the compiled program once and fills the buffer
    with a chunk of data) followed by ``warmup_chunks`` - 1 untimed ordinary chunks; the chunk counter
    starts at 1, so with ``warmup_steps`` shorter than a chunk every timed step updates."""
    for p in programs:
        p.step(timed=False, collect_only=True)
        p.next_chunk = 1
        for _ in range(warmup_chunks - 1):
            p.step(timed=False)
    for _ in range(timed_chunks):
        for p in programs:
            p.step(timed=True)
            if collect_only:
                p.step(timed=True, collect_only=True)
    return [p.result() for p in programs]


def bench_chunks(config, seeds: Sequence[int] = (1,), timed_chunks: int = 2, expert=None,
                 warmup_chunks: int = 1, collect_only: bool = False) -> list[dict]:
    """The core measurement: ``config``'s chunk at each seed count in ``seeds`` (interleaved).

    Returns one dict per seed count with ``compile_s``, the best chunk time ``chunk_s`` (and its
    median), the per-seed schedule counts and the rates: ``critic_ups`` (critic updates/s per seed),
    ``actor_ups``, ``env_sps`` (env-steps/s per seed) and their totals over the seeds; with
    ``collect_only`` also ``collect_s``, the best time of the same chunk with no updates.
    """
    if expert is None:
        expert = expert_for(config)
    from uavjax.trainer import make_train

    trainer = make_train(config)
    init = InitialStates(trainer, expert)
    programs = [ChunkProgram(config, s, trainer, init) for s in seeds]
    return run_group(programs, timed_chunks, warmup_chunks, collect_only)


class PretrainProgram:
    """Phase-1 BC of one config at one seed count: compiled ``pretrain`` and its state."""

    def __init__(self, config, num_seeds: int, trainer, init: InitialStates):
        import jax

        self.config, self.num_seeds = config, num_seeds
        self.state, sharded = _placed(init(num_seeds))
        self.num_devices = _device_count(sharded)
        t0 = time.perf_counter()
        self.compiled = (jax.jit(jax.vmap(trainer.pretrain), donate_argnums=0, **sharded)
                         .lower(self.state).compile())
        self.compile_s = time.perf_counter() - t0
        self.times: list[float] = []

    def step(self, timed: bool) -> None:
        import jax

        t0 = time.perf_counter()
        self.state, losses = jax.block_until_ready(self.compiled(self.state))
        if timed:
            self.times.append(time.perf_counter() - t0)
        self.final_loss = float(np.mean(np.asarray(losses)[:, -1]))

    def result(self) -> dict:
        best, median, n = min(self.times), statistics.median(self.times), self.config.bc_steps
        return {"algorithm": self.config.algorithm, "seeds": self.num_seeds, "devices": self.num_devices,
                "compile_s": self.compile_s,
                "bc_steps": n, "times": list(self.times), "call_s": best, "call_s_median": median,
                "bc_ups": n / best, "bc_ups_median": n / median,
                "total_bc_ups": self.num_seeds * n / best, "final_loss": self.final_loss}
