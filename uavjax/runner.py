"""The Python driver of a multi-seed training run: compile once, run chunk by chunk, checkpoint, resume.

:func:`run_training` runs every seed of one :class:`~uavjax.config.TrainConfig` in one cached, vmapped
program, the state donated to each chunk. Between chunks (``jax.debug.callback`` is unreliable inside
it) it reports progress, stops on a non-finite value before the chunk is written and checkpoints;
``resume=True`` continues bit for bit. Each ``out_dir/<name>/seed_<i>/`` gets ``policy/``, the logs and
``metrics.json`` (docs/task.md §4 metrics of the loaded policy, deterministic, from rest); from the
first chunk on, ``out_dir/<name>/tb/`` the TensorBoard events (:mod:`uavjax.tensorboard_events`).
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import sys
import time
import warnings
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from uavjax import evaluation, experts, presets
from uavjax.cluster_checkpoint import open_checkpointer
from uavjax.checkpoint import Checkpointer, CheckpointError, ConfigMismatchError, expert_digest, host_copy
from uavjax.config import TrainConfig
from uavjax.envs.tasks import task_of
from uavjax.experts import ExpertDataset
from uavjax.grid import Grid, as_grid
from uavjax.io import atomic_text, atomic_write, to_jsonable
from uavjax.nonfinite import NonFiniteError, check_finite, has_nonfinite
from uavjax.policy import load_policy, save_policy
from uavjax.processes import ProcessShare
from uavjax.programs import Programs, clear_cache, program_entry
from uavjax.run_dir import (OutputError, check_output_dir, check_run_dir, checkpoint_dir, normalise_seeds,
                            prepare_run_dir, process_seeds, run_axis, seed_dir_of)
from uavjax.run_logs import (EVAL_FIELDS, append, complete_logs, empty_logs, write_bc_loss_csv,
                             write_round_csv)
from uavjax.tensorboard_events import EventsWriteError, Run, RunEvents, events_dir
from uavjax.validation import is_integer

CONFIG_FILE = "config.toml"
"""The run's resolved config in ``<out>/<name>/`` (:func:`uavjax.presets.read` loads it)."""


@dataclasses.dataclass
class TrainingResult:
    """What :func:`run_training` did: the batched final ``state``, the ``logs`` (``rounds``/``eval`` as
    ``{field: [seed][round or chunk]}``, ``bc_loss``) and per-seed ``metrics`` (if ``complete``)."""

    config: TrainConfig
    seeds: tuple[int, ...]
    run_dir: Path
    state: Any
    logs: dict
    chunks_done: int
    complete: bool
    resumed_from: int | None
    compile_seconds: float
    run_seconds: float
    checkpoint_seconds: float
    seed_dirs: list[Path]
    metrics: list[dict]
    grid: Grid | None = None
    """The hyperparameter grid (:mod:`uavjax.grid`), if any: then ``logs``, ``state``, ``seed_dirs``
    and ``metrics`` run over ``points × seeds`` (point-major), see :meth:`runs`."""

    def runs(self) -> list[tuple[str | None, TrainConfig, int]]:
        """``(run id, config, seed)`` of every run of the run axis (run id ``None`` without a grid)."""
        return run_axis(self.config, self.seeds, self.grid)


def seed_keys(seeds: Sequence[int]) -> jax.Array:
    """Raw uint32 keys ``[S, 2]``, one per seed: ``jax.vmap(jax.random.PRNGKey)(seeds)``."""
    return jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds, jnp.int32))


def prepare_expert(config: TrainConfig, expert) -> ExpertDataset:
    task = task_of(config.env)
    sizes = (task.observation_size(config.env), task.action_size)
    if not config.uses_bc:
        return experts.placeholder(*sizes)
    if expert is None:
        raise ValueError(f"{config.algorithm} clones an expert: pass expert= (an ExpertDataset or the "
                         "path of one saved by uavjax.experts.save)")
    if not isinstance(expert, ExpertDataset):
        expert = experts.load(expert)
    if expert.observations.shape[1] < 1:
        raise ValueError("the expert dataset holds no steps")
    got = (expert.observations.shape[-1], expert.actions.shape[-1])
    if got != sizes:
        raise ValueError(f"the expert dataset holds observations of {got[0]} and actions of {got[1]} "
                         f"numbers; the {task.name} task of this config has {sizes[0]} and {sizes[1]} "
                         "(collected on another task?)")
    for name in ("observations", "actions"):
        if not np.all(np.isfinite(np.asarray(getattr(expert, name)))):
            raise ValueError(f"the expert dataset's {name} hold non-finite values (NaN or inf): "
                             "refusing to clone them")
    # Metadata is a static pytree field: dropped so that experts of the same shapes share one program.
    return ExpertDataset(observations=jnp.asarray(expert.observations, jnp.float32),
                         actions=jnp.asarray(expert.actions, jnp.float32), metadata={})


def _policy_evaluator(programs: Programs, policy):
    """One jitted deterministic evaluation for every policy of this config (parameters as input)."""
    if programs.evaluate_policy is None:
        env = programs.trainer.eval_env
        hold = task_of(policy.config.env).can_terminate  # the end-of-episode rule of the chunk evaluations

        def run(params):
            init, apply = policy.functional(params)
            episode = evaluation.rollout(env, init, apply, jax.random.PRNGKey(0), hold_after_done=hold)
            return evaluation.episode_metrics(episode)

        programs.evaluate_policy = jax.jit(run)
    return programs.evaluate_policy


def run_training(config: TrainConfig, seeds: int | Sequence[int], out_dir: str | Path,
                 expert: ExpertDataset | str | Path | None = None, resume: bool = True,
                 progress: bool = True, *, keep_checkpoints: int = 3, checkpoint_every: int | None = 1,
                 checkpoint_interval: float | None = None, stop_after_chunks: int | None = None, overwrite: bool = False,
                 name: str | None = None, grid: Grid | dict | Sequence[str] | None = None,
                 process: ProcessShare | tuple[int, int] | None = None,
                 tensorboard: bool = True) -> TrainingResult:
    """Train ``config`` for every seed; returns a :class:`TrainingResult`.

    ``seeds`` is a count or the seeds (with ``process``: all of the run's); results go to
    ``out_dir/<name>/`` (default ``config.algorithm``). ``expert`` (an :class:`ExpertDataset` or its
    file) is required by the BC agents. ``resume=False`` deletes this run's checkpoints; another run in
    the directory is a :class:`ConfigMismatchError` unless ``overwrite``. A checkpoint is written every
    ``checkpoint_every`` chunks or ``checkpoint_interval`` seconds, after the last chunk and at
    ``stop_after_chunks`` (a later call resumes). ``grid`` trains every point × seed in one program
    (:func:`uavjax.grid.as_grid`); ``process`` is this process's share of a multi-process run.
    ``tensorboard`` writes each run's TensorBoard events to ``tb/[<run id>/]seed_<i>/`` after every
    chunk (:mod:`uavjax.tensorboard_events`; ``False``: none, the CSV logs stay).
    Raises ``OutputError``, ``CheckpointWriteError`` and ``NonFiniteError`` with the last good
    checkpoint kept.
    """
    if checkpoint_every is not None and not is_integer(checkpoint_every, 1):
        raise ValueError(f"checkpoint_every = {checkpoint_every!r} is invalid: allowed an integer >= 1 "
                         "or None")
    if checkpoint_interval is not None and not (isinstance(checkpoint_interval, (int, float))
                                                and checkpoint_interval >= 0):
        raise ValueError(f"checkpoint_interval = {checkpoint_interval!r} is invalid: allowed a number "
                         ">= 0 or None")
    if process is not None and not isinstance(process, ProcessShare):
        process = ProcessShare(*process)
    if jax.process_count() > 1 and (process is None or (process.index, process.count)
                                    != (jax.process_index(), jax.process_count())):
        # every process of the cluster would otherwise train the same seeds into the same files
        raise ValueError(f"process = {process} is invalid in a jax.distributed cluster of "
                         f"{jax.process_count()} processes: allowed ProcessShare("
                         f"{jax.process_index()}, {jax.process_count()}), this process's place in it")
    seeds = process_seeds(seeds, process)  # all of them, or this process's share
    grid = as_grid(grid)
    run_hp = None if grid is None else grid.run_hyperparams(config, len(seeds))  # validates the points
    grid_json = None if grid is None else grid.to_json()
    expert = prepare_expert(config, expert)
    expert_sha = expert_digest(expert) if config.uses_bc else None
    run_dir = check_output_dir(Path(out_dir) / (name or config.algorithm))
    ckpt_dir = checkpoint_dir(run_dir, process)
    S = len(seeds) * (1 if grid is None else len(grid))  # the run axis: points × seeds
    run_seeds = [s for _ in range(S // len(seeds)) for s in seeds]
    labels = None if grid is None else [f"{rid} seed {s}" for rid in grid.run_ids for s in seeds]
    events = RunEvents([Run(events_dir(run_dir, rid, s), c, s, rid)
                        for rid, c, s in run_axis(config, seeds, grid)] if tensorboard else [])

    with open_checkpointer(ckpt_dir, keep=keep_checkpoints) as ckpt:
        prepare_run_dir(ckpt, run_dir, config, seeds, expert_sha, resume=resume, overwrite=overwrite,
                         progress=progress, grid=grid_json)
        try:
            atomic_write(run_dir / CONFIG_FILE, presets.to_toml(config))
        except OSError as e:
            raise OutputError(f"writing {run_dir / CONFIG_FILE} failed ({type(e).__name__}: {e}); "
                              "nothing was trained") from None
        programs = program_entry(config, S, expert)
        # Find the checkpoint to resume from first: a config mismatch fails before any compile.
        restored = None
        if resume and ckpt.steps:
            restored = _restore_latest(ckpt, programs.state_shape(), config, seeds, expert_sha, grid_json)

        # A finished run (resumed at its end) only rewrites its outputs: nothing to compile for it.
        needs_programs = restored is None or restored.step < config.num_chunks
        compile_seconds = programs.compile() if needs_programs else 0.0
        cached = needs_programs and compile_seconds == 0.0
        run_seconds = checkpoint_seconds = 0.0

        if restored is not None:
            state = programs.place(restored.state)
            logs, start_chunk, resumed_from = complete_logs(restored.logs), restored.step, restored.step
            del restored
            with _events_failure(ckpt):
                events.start(logs, start_chunk, fresh=False)
        else:
            t = time.perf_counter()
            state = programs.init(seed_keys(run_seeds), expert)
            if run_hp is not None:  # each run its point's values; the same program for all
                state = state.replace(hp=programs.place(run_hp))
            state, bc_losses = programs.pretrain(state)
            host = jax.tree.map(host_copy, state)
            run_seconds += time.perf_counter() - t
            logs = empty_logs(S)
            logs["bc_loss"] = np.asarray(bc_losses).tolist()
            if programs.evaluate_actors is not None:  # the cloned policy: where the online phase starts
                start = jax.device_get(programs.evaluate_actors(state.agent.actor))
                logs["bc_start"] = {f: np.asarray(getattr(start, f)).tolist() for f in EVAL_FIELDS}
            check_finite(host, None, None, config=config, seeds=run_seeds, chunk=-1, last_good_step=None,
                          checkpoint_dir=ckpt_dir, labels=labels)
            with _events_failure(ckpt):
                events.start(logs, 0, fresh=True)
            t = time.perf_counter()
            ckpt.save(0, host, config=config, seeds=seeds, logs=logs, expert_sha256=expert_sha,
                      extra=None if grid is None else {"grid": grid_json})
            checkpoint_seconds += time.perf_counter() - t
            del host
            start_chunk = 0
            resumed_from = None

        label = run_dir.name
        if process is not None and process.count > 1:
            label += f" [process {process.index}/{process.count}]"
        bar = _progress_bar(config, S, start_chunk, progress, label, "seeds" if grid is None else "runs")
        if start_chunk:
            _set_postfix(bar, config, logs, start_chunk)
        chunk = start_chunk
        last_save = time.perf_counter()
        try:
            while chunk < config.num_chunks:
                if stop_after_chunks is not None and chunk - start_chunk >= stop_after_chunks:
                    break
                t = time.perf_counter()
                state, (round_logs, eval_log) = programs.chunk(state, jnp.int32(chunk))
                round_logs, eval_log = jax.device_get((round_logs, eval_log))  # waits for the chunk
                chunk_seconds = time.perf_counter() - t
                run_seconds += chunk_seconds
                flagged = has_nonfinite(round_logs, eval_log)
                stopping = stop_after_chunks is not None and chunk + 1 - start_chunk >= stop_after_chunks
                due = ((checkpoint_every is not None and (chunk + 1) % checkpoint_every == 0)
                       or (checkpoint_interval is not None
                           and time.perf_counter() - last_save >= checkpoint_interval))
                host = None
                if flagged or due or chunk + 1 == config.num_chunks or stopping:
                    # Copied (and scanned) only where written or flagged: no view of donated buffers stays.
                    t = time.perf_counter()
                    host = jax.tree.map(host_copy, state)
                    run_seconds += time.perf_counter() - t
                check_finite(host, round_logs, eval_log, config=config, seeds=run_seeds, chunk=chunk,
                              last_good_step=ckpt.latest_step, checkpoint_dir=ckpt_dir, labels=labels)
                append(logs, round_logs, eval_log)
                # Before its checkpoint: a resume cuts events the checkpoints do not reach, never lacks any.
                with _events_failure(ckpt):
                    events.write_chunk(logs, chunk, chunk_seconds)
                chunk += 1
                if host is not None:
                    t = time.perf_counter()
                    ckpt.save(chunk, host, config=config, seeds=seeds, logs=logs,
                              expert_sha256=expert_sha, extra=None if grid is None else {"grid": grid_json})
                    checkpoint_seconds += time.perf_counter() - t
                    last_save = time.perf_counter()
                    del host
                if bar is not None:
                    bar.update(config.rounds_per_chunk * config.num_envs)
                    _set_postfix(bar, config, logs, chunk)
        finally:
            if bar is not None:
                bar.close()

    complete = chunk == config.num_chunks
    result = TrainingResult(config=config, seeds=seeds, run_dir=run_dir, state=state, logs=logs,
                            chunks_done=chunk, complete=complete, resumed_from=resumed_from,
                            compile_seconds=compile_seconds, run_seconds=run_seconds,
                            checkpoint_seconds=checkpoint_seconds, seed_dirs=[], metrics=[], grid=grid)
    if complete:
        try:
            _write_outputs(result, programs, expert_sha)
        except OSError as e:
            raise OutputError(
                f"writing the results to {run_dir} failed ({type(e).__name__}: {e}); the finished "
                f"training is kept in checkpoint step {chunk} in {ckpt_dir}: rerun the same command "
                "to write them") from e
    if progress:
        print(f"{run_dir.name}: {S} {'seed' if grid is None else 'run'}(s), compile {compile_seconds:.1f} s"
              f"{' (cached)' if cached else ''}, run {run_seconds:.1f} s, checkpoints "
              f"{checkpoint_seconds:.1f} s" + (f"; results in {run_dir}" if complete else
                                               f"; stopped after chunk {chunk}/{config.num_chunks}"),
              file=sys.stderr)
    return result


@contextlib.contextmanager
def _events_failure(ckpt: Checkpointer):
    """A failed event write in the block becomes an :class:`OutputError` naming the file and the
    checkpoint a rerun resumes from."""
    try:
        yield
    except EventsWriteError as e:
        kept = ckpt.latest_step
        where = ("no complete checkpoint exists yet" if kept is None else
                 f"the latest complete checkpoint, step {kept}, is intact: rerun to resume from it")
        raise OutputError(f"{e}; {where} (--no-tensorboard, tensorboard=False: train without "
                          "events)") from e


def _restore_latest(ckpt: Checkpointer, target, config, seeds, expert_sha, grid):
    """The latest intact checkpoint; damaged ones are skipped with a warning, a mismatch raises."""
    for step in reversed(ckpt.steps):
        try:
            return ckpt.restore(target, config=config, seeds=seeds, step=step, expert_sha256=expert_sha,
                                grid=grid)
        except ConfigMismatchError:
            raise
        except CheckpointError as e:
            warnings.warn(f"skipping checkpoint step {step}: {e}", RuntimeWarning, stacklevel=3)
    return None


def _progress_bar(config: TrainConfig, num_seeds: int, start_chunk: int, progress: bool, label: str,
                  unit: str = "seeds"):
    if not progress:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=config.episodes, initial=start_chunk * config.rounds_per_chunk * config.num_envs,
                unit="ep", desc=f"{label} x{num_seeds} {unit}", dynamic_ncols=True,
                file=sys.stderr)


def _set_postfix(bar, config: TrainConfig, logs: dict, chunks: int) -> None:
    if bar is None:
        return
    ret = np.mean([row[-1] for row in logs["rounds"]["return_mean"]])
    mae = np.mean([row[-1] for row in logs["eval"]["position_mae"]])
    bar.set_postfix(episode=chunks * config.rounds_per_chunk * config.num_envs,
                    ret=f"{ret:.3f}", eval_mae=f"{mae:.4f}", refresh=True)


def _evaluation_task(config: TrainConfig) -> dict:
    """What the deterministic evaluation of ``metrics.json`` flew (``config.env.evaluation_config()``)."""
    env = config.env.evaluation_config()
    if config.task == "paper":
        return {"task": "training task, from rest, no action noise, deterministic policy (docs/task.md §4)",
                "integrator": env.integrator, "dt": env.dt, "episode_steps": env.episode_steps,
                "trajectory": env.trajectory}
    return {"task": f"{config.task}: the nominal vehicle on the reference, started on it, deterministic policy",
            "dt": env.dt, "episode_steps": env.episode_steps, "trajectory": env.trajectory,
            "trajectory_params": dict(env.trajectory_params)}


def _write_outputs(result: TrainingResult, programs: Programs, expert_sha: str | None) -> None:
    logs = result.logs
    actor = jax.tree.map(host_copy, result.state.agent.actor)
    points = [None] * len(result.seeds) if result.grid is None else [
        p for p in result.grid.points for _ in result.seeds]
    for i, ((run_id, config, seed), point) in enumerate(zip(result.runs(), points)):
        seed_dir = seed_dir_of(result.run_dir, run_id, seed)
        seed_dir.mkdir(parents=True, exist_ok=True)
        params = jax.tree.map(lambda x: x[i], actor)
        grid_meta = {} if point is None else {"grid": point, "run_id": run_id}
        save_policy(seed_dir / "policy", config, params,
                    metadata={"seed": seed, "episodes": config.episodes, "expert_sha256": expert_sha,
                              **grid_meta})
        write_round_csv(seed_dir / "train_log.csv", config, logs, i)
        if logs["bc_loss"] and logs["bc_loss"][i]:
            write_bc_loss_csv(seed_dir / "bc_loss.csv", logs["bc_loss"][i])
        policy = load_policy(seed_dir / "policy")
        m = jax.device_get(_policy_evaluator(programs, policy)(policy.params))
        metrics = {
            "algorithm": config.algorithm,
            "seed": seed,
            **grid_meta,
            "episodes": config.episodes,
            "evaluation": {**_evaluation_task(config), **to_jsonable(m)},
            "training": {
                "final_return_mean": logs["rounds"]["return_mean"][i][-1],
                "final_eval": {f: logs["eval"][f][i][-1] for f in EVAL_FIELDS},
                "bc_loss_final": logs["bc_loss"][i][-1] if logs["bc_loss"] and logs["bc_loss"][i] else None,
                "bc_start_eval": ({f: logs["bc_start"][f][i] for f in EVAL_FIELDS}
                                  if logs.get("bc_start") else None),
            },
            "timing_seconds": {"compile": result.compile_seconds, "run": result.run_seconds,
                               "checkpoints": result.checkpoint_seconds},
        }
        with atomic_text(seed_dir / "metrics.json") as f:
            json.dump(to_jsonable(metrics), f, indent=1)
        result.seed_dirs.append(seed_dir)
        result.metrics.append(metrics)


__all__ = ["NonFiniteError", "OutputError", "TrainingResult", "check_output_dir", "check_run_dir",
           "clear_cache", "normalise_seeds", "run_training", "seed_keys", "write_round_csv"]
