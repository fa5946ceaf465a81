"""TensorBoard event files of a training run: one directory per run of the run axis, written between chunks.

Layout: ``<out>/<name>/tb/[<run id>/]seed_<i>/`` (:func:`events_dir`; ``seed_<i>/`` itself holds the
results only, written at the end), so that ``tensorboard --logdir <out>`` shows every algorithm, grid
point and seed as one run (``td3/tb/seed_0``, ``td3/tb/actor_lr=0.0001/seed_1``). Steps count the
run's training episodes (the CSV's ``episodes`` column). Per run:

* at step 0: ``config`` (the run's resolved config as TOML text; a grid point's values in it), its
  hyperparameters for the HPARAMS tab, and for the BC agents ``eval/*`` of the cloned policy;
* per round: ``train/return_mean``, ``train/return_std``, ``train/critic_loss``,
  ``train/actor_loss``, ``train/q_mean`` (none in a round without updates), ``train/actor_lr`` (the
  ramped rate at the round's last step, :func:`uavjax.trainer.ramped_hyperparams`) and
  ``train/exploration_noise`` (its std; ``train/exploration_noise_min`` too where each env draws one);
* per chunk, at its last round: ``eval/position_mae``, ``eval/position_rmse``, ``eval/velocity_mae``,
  ``eval/return`` and, measured, ``speed/env_steps_per_s`` and ``speed/updates_per_s`` (this run's env
  steps and critic updates over the chunk's compute time; all runs train side by side).

Every step and value but the speeds comes from the logs (:mod:`uavjax.run_logs`; the CSV's values) and
the config, so a resumed run's curves equal an uninterrupted one's; only the wall times and the speeds
are measured. Each session
appends to a new file. A resume first cuts from the earlier files whatever follows the restored
chunk (trained again now) and a torn last write, then writes from the logs the chunks the files
lack (without speeds). The records come from tensorboardX's summaries and record format, written
synchronously rather than by its ``SummaryWriter``'s background thread, so that a failed write (a
full disk) raises here, as an :class:`EventsWriteError` naming the file.
"""
from __future__ import annotations

import dataclasses
import math
import struct
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from uavjax.config import TrainConfig
from uavjax.grid import GRIDDABLE

TB_DIR = "tb"
"""The event files' tree in a run directory ``<out>/<name>/`` (:func:`events_dir`)."""
ROUND_TAGS = {f: f"train/{f}" for f in ("return_mean", "return_std", "critic_loss", "actor_loss", "q_mean")}
EVAL_TAGS = {"position_mae": "eval/position_mae", "position_rmse": "eval/position_rmse",
             "velocity_mae": "eval/velocity_mae", "return_": "eval/return"}
CONFIG_TAG = "config"
_PREFIX = "events.out.tfevents."
# The last record of each group written at once (the start's; a chunk's): files are cut after whole groups.
_START_END, _CHUNK_END = f"{CONFIG_TAG}/text_summary", EVAL_TAGS["position_mae"]


class EventsWriteError(OSError):
    """Writing an event file failed; ``path`` is the file (or directory)."""

    def __init__(self, path: Path, error: OSError):
        super().__init__(f"writing the TensorBoard events {path} failed ({type(error).__name__}: "
                         f"{error.strerror or error})")
        self.path = path


@dataclasses.dataclass(frozen=True)
class Run:
    """One run of the run axis: its event directory, config (a grid point's values in it), seed, run id."""

    directory: Path
    config: TrainConfig
    seed: int
    run_id: str | None = None


class RunEvents:
    """The event files of every run of one training (module doc); ``start`` once, then ``write_chunk``."""

    def __init__(self, runs: Sequence[Run]):
        self.runs = list(runs)
        self._files: list[Path | None] = [None] * len(self.runs)  # this session's, made at its first write
        self._actor_lr = [_actor_lr(run.config) for run in self.runs]

    def start(self, logs: dict, chunks_done: int, *, fresh: bool) -> None:
        """Make every run's files hold exactly what ``logs`` hold after ``chunks_done`` chunks: a
        ``fresh`` run deletes the earlier files and writes its step-0 records, a resumed one cuts
        what follows chunk ``chunks_done`` and writes the chunks its files lack."""
        for i, run in enumerate(self.runs):
            files = event_files(run.directory)
            if fresh:
                for path in files:
                    _guarded(path, path.unlink)
                last = -1
            else:
                boundary = _chunk_end(run.config, chunks_done - 1) if chunks_done else 0
                last = max((_cut(path, boundary) for path in files), default=-1)
            groups = [] if last >= 0 else [self._start_records(i, logs)]
            groups += [self._chunk_records(i, logs, c, None) for c in range(chunks_done)
                       if _chunk_end(run.config, c) > last]
            self._append(i, groups)

    def write_chunk(self, logs: dict, chunk: int, seconds: float | None) -> None:
        """Append chunk ``chunk`` (from 0) of every run from ``logs``; ``seconds``: its compute time."""
        for i in range(len(self.runs)):
            self._append(i, [self._chunk_records(i, logs, chunk, seconds)])

    def _start_records(self, i: int, logs: dict) -> list[tuple[int, object]]:
        from tensorboardX import summary

        from uavjax import presets

        run = self.runs[i]
        records = []
        if logs.get("bc_start"):  # where the online phase starts
            records += _eval_records(0, {f: logs["bc_start"][f][i] for f in EVAL_TAGS})
        _, session_start, _ = summary.hparams(_hparams(run), {})
        records.append((0, session_start))
        records.append((0, summary.text(CONFIG_TAG, f"```toml\n{presets.to_toml(run.config)}```")))
        return records

    def _chunk_records(self, i: int, logs: dict, chunk: int, seconds: float | None) -> list[tuple[int, object]]:
        from tensorboardX import summary

        config = self.runs[i].config
        rounds = range(chunk * config.rounds_per_chunk, (chunk + 1) * config.rounds_per_chunk)
        noise = {"train/exploration_noise": config.exploration_noise}
        if config.per_env_noise:
            noise["train/exploration_noise_min"] = config.exploration_noise_min
        records = []
        for r in rounds:
            step = (r + 1) * config.num_envs
            values = {tag: logs["rounds"][f][i][r] for f, tag in ROUND_TAGS.items()}
            values["train/actor_lr"] = self._actor_lr[i][r]
            values.update((tag, np.float32(v)) for tag, v in noise.items())  # as the program has them
            records += [(step, summary.scalar(tag, v)) for tag, v in values.items() if _finite(v)]
        end = _chunk_end(config, chunk)
        if seconds:
            updates = [logs["rounds"]["critic_updates"][i][r] for r in rounds]
            steps = len(rounds) * config.num_envs * config.env.episode_steps
            records.append((end, summary.scalar("speed/env_steps_per_s", steps / seconds)))
            if None not in updates:
                records.append((end, summary.scalar("speed/updates_per_s", sum(updates) / seconds)))
        return records + _eval_records(end, {f: logs["eval"][f][i][chunk] for f in EVAL_TAGS})

    def _append(self, i: int, groups: list[list[tuple[int, object]]]) -> None:
        """Append the record ``groups`` to run ``i``'s file of this session in one write."""
        from tensorboardX.proto import event_pb2

        if not any(groups):
            return
        now = time.time()
        events = [event_pb2.Event(wall_time=now, step=step, summary=s) for group in groups for step, s in group]
        if self._files[i] is None:
            directory = self.runs[i].directory
            _guarded(directory, lambda: directory.mkdir(parents=True, exist_ok=True))
            self._files[i] = directory / _new_file_name(directory)
            events.insert(0, event_pb2.Event(wall_time=now, file_version="brain.Event:2"))
        data = b"".join(_record(e.SerializeToString()) for e in events)
        path = self._files[i]

        def write():
            with open(path, "ab") as f:
                f.write(data)

        _guarded(path, write)


def events_dir(run_dir: Path, run_id: str | None, seed: int) -> Path:
    """The event directory of one run: ``run_dir/tb/[<run id>/]seed_<seed>``."""
    return run_dir / TB_DIR / (run_id or "") / f"seed_{seed}"


def event_files(directory: Path) -> list[Path]:
    """The event files in ``directory``, in the order they were written (none if it does not exist)."""
    return sorted(directory.glob(_PREFIX + "*")) if directory.is_dir() else []


def read_records(path: Path) -> list[tuple[int, object]]:
    """``(end offset, Event)`` of each intact record of an event file, up to the first torn or damaged one."""
    from tensorboardX.proto import event_pb2
    from tensorboardX.record_writer import masked_crc32c

    data = path.read_bytes()
    out, at = [], 0
    while at + 12 <= len(data):
        header = data[at:at + 8]
        (length,) = struct.unpack("<Q", header)
        end = at + 12 + length + 4
        if (end > len(data) or struct.unpack("<I", data[at + 8:at + 12])[0] != masked_crc32c(header)
                or struct.unpack("<I", data[end - 4:end])[0] != masked_crc32c(data[at + 12:end - 4])):
            break
        try:
            out.append((end, event_pb2.Event.FromString(data[at + 12:end - 4])))
        except Exception:  # noqa: BLE001 - protobuf's DecodeError: a damaged record ends the file
            break
        at = end
    return out


def _cut(path: Path, boundary: int) -> int:
    """Cut ``path`` after its last whole group of records up to step ``boundary`` (delete it if none
    is left); the step of that group, -1 if none."""
    kept, last = 0, -1
    for end, event in _guarded(path, lambda: read_records(path)):
        if event.step > boundary:
            break
        tags = {v.tag for v in event.summary.value}
        if _START_END in tags or (_CHUNK_END in tags and event.step > 0):  # (at 0: the cloned policy's)
            kept, last = end, event.step
    if kept == 0:
        _guarded(path, path.unlink)
    elif kept < _guarded(path, lambda: path.stat().st_size):
        _guarded(path, lambda: _truncate(path, kept))
    return last


def _truncate(path: Path, size: int) -> None:
    with open(path, "r+b") as f:
        f.truncate(size)


def _guarded(path: Path, action):
    """``action()`` on ``path``, its result; an OSError becomes an :class:`EventsWriteError` naming it."""
    try:
        return action()
    except OSError as e:
        raise EventsWriteError(path, e) from e


def _new_file_name(directory: Path) -> str:
    """A file name sorting after every earlier event file of ``directory`` (TensorBoard reads in that order)."""
    stamp = time.time_ns()
    for path in event_files(directory):
        digits = path.name[len(_PREFIX):].split(".")[0]
        if digits.isdigit():
            stamp = max(stamp, int(digits) + 1)
    return f"{_PREFIX}{stamp:020d}.uavjax"


def _record(data: bytes) -> bytes:
    """``data`` framed as a TFRecord (length, masked CRC-32C of it, data, masked CRC-32C of that)."""
    from tensorboardX.record_writer import masked_crc32c

    header = struct.pack("<Q", len(data))
    return header + struct.pack("<I", masked_crc32c(header)) + data + struct.pack("<I", masked_crc32c(data))


def _eval_records(step: int, values: dict) -> list[tuple[int, object]]:
    """The ``eval/*`` scalars of the EvalLog field ``values``, ``eval/position_mae`` last (it ends a chunk)."""
    from tensorboardX import summary

    order = sorted(EVAL_TAGS, key=lambda f: EVAL_TAGS[f] == _CHUNK_END)
    return [(step, summary.scalar(EVAL_TAGS[f], values[f])) for f in order]


def _chunk_end(config: TrainConfig, chunk: int) -> int:
    """The step (training episodes) at the end of chunk ``chunk``."""
    return (chunk + 1) * config.rounds_per_chunk * config.num_envs


def _actor_lr(config: TrainConfig) -> np.ndarray:
    """The ramped actor learning rate at each round's last step, float32 as the program has it."""
    from uavjax.trainer import ramped_hyperparams

    last_steps = (np.arange(config.rounds) + 1) * config.env.episode_steps - 1
    lr = ramped_hyperparams(config, config.hyperparams(), last_steps).actor_lr
    return np.broadcast_to(np.asarray(lr, np.float32), (config.rounds,))


def _hparams(run: Run) -> dict:
    """The HPARAMS tab's columns of ``run``: what tells runs apart, and the Hyperparams fields."""
    config = run.config
    out = {"algorithm": config.algorithm, "task": config.task, "seed": run.seed,
           "run_id": run.run_id or "", "episodes": config.episodes, "num_envs": config.num_envs,
           "window": config.window, "batch_size": config.batch_size,
           "updates_per_step": config.updates_per_step}
    out.update((name, float(getattr(config, name))) for name in GRIDDABLE)
    return out


def _finite(value) -> bool:
    return value is not None and math.isfinite(float(value))


__all__ = ["CONFIG_TAG", "EVAL_TAGS", "EventsWriteError", "ROUND_TAGS", "Run", "RunEvents", "TB_DIR",
           "event_files", "events_dir", "read_records"]
