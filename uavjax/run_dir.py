"""The output directory of a training run: writable (:func:`check_output_dir`, before anything is
compiled) and not holding another run (:func:`check_run_dir`; :func:`prepare_run_dir` clears it when
asked to)."""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import sys
from pathlib import Path
from typing import Sequence

from uavjax.checkpoint import (Checkpointer, CheckpointError, ConfigMismatchError, config_mismatches,
                               describe_differences)
from uavjax.config import TrainConfig
from uavjax.grid import REPORT_FILES, Grid, as_grid
from uavjax.processes import ProcessShare
from uavjax.tensorboard_events import TB_DIR
from uavjax.validation import is_integer


class OutputError(OSError):
    """The output directory cannot be written; the message names the path and what was kept."""



def check_output_dir(path: str | Path) -> Path:
    """Create ``path`` and prove a file can be written there, else :class:`OutputError` naming it."""
    path = Path(path)
    probe = path / f".uavjax-write-test-{os.getpid()}"
    try:
        path.mkdir(parents=True, exist_ok=True)
        with open(probe, "wb") as f:
            f.write(b"ok")
            f.flush()
            os.fsync(f.fileno())
        probe.unlink()
    except OSError as e:
        raise OutputError(f"cannot write to the output directory {path} ({type(e).__name__}: "
                          f"{e.strerror or e}{': ' + str(e.filename) if e.filename else ''})") from None
    return path


def _output_dirs(run_dir: Path) -> list[Path]:
    """The ``seed_*`` output directories under ``run_dir``, grid points' (``<run id>/seed_*``) too."""
    points = [d for d in run_dir.glob("*/seed_*") if d.parent.name != TB_DIR]  # tb/seed_*: events only
    return sorted(run_dir.glob("seed_*")) + sorted(points)


def _foreign_outputs(run_dir: Path, config: TrainConfig, grid: list | None = None) -> ConfigMismatchError | None:
    """The error for the first saved policy under ``run_dir`` of another config or grid, if any."""
    points = {None: config} if grid is None else dict(zip(Grid(grid).run_ids, Grid(grid).configs(config)))
    for meta_path in [d / "policy" / "policy.json" for d in _output_dirs(run_dir)]:
        run_id = None if meta_path.parents[2] == run_dir else meta_path.parents[2].name
        if run_id not in points:
            return ConfigMismatchError(f"{meta_path} is not a run of this grid ({grid})", ["grid"])
        try:
            saved = json.loads(meta_path.read_text())["train_config"]
        except (OSError, ValueError, KeyError, TypeError):
            continue  # unreadable or partial: rewritten at the end, never loaded
        expected = points[run_id]
        differ, _ = config_mismatches(saved, expected)
        if differ:
            return ConfigMismatchError(
                f"{meta_path} was trained with a different config; differing fields: "
                f"{describe_differences(saved, expected.to_dict(), differ, 'saved')}", differ)
    return None


def _find_mismatch(ckpt: Checkpointer, run_dir: Path, config: TrainConfig, seeds,
                   expert_sha, grid: list | None = None) -> ConfigMismatchError | None:
    """Why ``run_dir`` holds another run (its latest readable checkpoint or a saved policy), if it does."""
    for step in reversed(ckpt.steps):
        try:
            ckpt.check_same_run(step, config=config, seeds=seeds, expert_sha256=expert_sha, grid=grid)
            break
        except ConfigMismatchError as e:
            return e
        except CheckpointError:
            continue  # damaged: the restore skips it too; look at the one before
    return _foreign_outputs(run_dir, config, grid)


def _refusal(run_dir: Path, mismatch: ConfigMismatchError) -> ConfigMismatchError:
    return ConfigMismatchError(
        f"{run_dir} holds another run, not overwritten: {mismatch}; use another output directory, "
        "or overwrite it (overwrite=True; --overwrite on the command line)", mismatch.fields)


def checkpoint_dir(run_dir: str | Path, process: ProcessShare | None = None) -> Path:
    """``run_dir/checkpoints``, or ``run_dir/checkpoints/process_<i>_of_<n>`` for one process of several."""
    base = Path(run_dir) / "checkpoints"
    return base if process is None or process.count == 1 else base / process.checkpoint_subdir


def check_run_dir(out_dir: str | Path, config: TrainConfig, seeds: int | Sequence[int],
                  name: str | None = None, grid=None, process: ProcessShare | None = None) -> None:
    """Raise :class:`ConfigMismatchError` if ``out_dir/<name>/`` holds another run; creates nothing."""
    grid = as_grid(grid)
    grid = None if grid is None else grid.to_json()
    run_dir = Path(out_dir) / (name or config.algorithm)
    if checkpoint_dir(run_dir, process).is_dir():
        with Checkpointer(checkpoint_dir(run_dir, process)) as ckpt:
            mismatch = _find_mismatch(ckpt, run_dir, config, process_seeds(seeds, process), None, grid)
    elif _output_dirs(run_dir):  # outputs without checkpoints: no Checkpointer (it would create one)
        mismatch = _foreign_outputs(run_dir, config, grid)
    else:
        return
    if mismatch is not None:
        raise _refusal(run_dir, mismatch)


def prepare_run_dir(ckpt: Checkpointer, run_dir: Path, config: TrainConfig, seeds, expert_sha, *,
                     resume: bool, overwrite: bool, progress: bool, grid: list | None = None) -> None:
    """Refuse a directory of another run unless ``overwrite`` (which clears it); ``resume=False`` clears it too."""
    mismatch = _find_mismatch(ckpt, run_dir, config, seeds, expert_sha, grid)
    if mismatch is not None:
        if not overwrite:
            raise _refusal(run_dir, mismatch)
        if progress:
            print(f"overwriting the run in {run_dir} (it differs in {', '.join(mismatch.fields)})",
                  file=sys.stderr)
        ckpt.delete_all()
        for seed_dir in _output_dirs(run_dir):
            # ignore_errors: in a run shared by several processes, another may be removing it too
            shutil.rmtree(seed_dir, ignore_errors=True)
            if seed_dir.parent != run_dir and seed_dir.parent.is_dir() and not any(seed_dir.parent.iterdir()):
                with contextlib.suppress(OSError):
                    seed_dir.parent.rmdir()  # a grid point's directory, now empty
        for name in REPORT_FILES:  # a grid's ranking and plot: rewritten when the new run ends
            (run_dir / name).unlink(missing_ok=True)
        shutil.rmtree(run_dir / TB_DIR, ignore_errors=True)  # the old runs' curves (other grid points too)
    elif not resume and ckpt.steps:
        ckpt.delete_all()

def process_seeds(seeds: int | Sequence[int], process: ProcessShare | None = None) -> tuple[int, ...]:
    """The seeds this process trains: all of them (normalised), or its share (:mod:`uavjax.processes`)."""
    seeds = normalise_seeds(seeds)
    return seeds if process is None else process.seeds(seeds)


def normalise_seeds(seeds: int | Sequence[int]) -> tuple[int, ...]:
    """``4`` → ``(0, 1, 2, 3)``; a sequence of distinct integers in [0, 2³¹) stays as it is."""
    if is_integer(seeds, numpy=True):
        if seeds < 1:
            raise ValueError(f"seeds = {seeds!r} is invalid: allowed a count >= 1 or a list of seeds")
        return tuple(range(int(seeds)))
    out = tuple(int(s) for s in seeds)
    if not out or len(set(out)) != len(out) or any(s < 0 or s >= 2**31 for s in out):
        raise ValueError(f"seeds = {seeds!r} is invalid: allowed distinct integers in [0, 2**31)")
    return out


def run_axis(config: TrainConfig, seeds: Sequence[int], grid: Grid | None) -> list[tuple[str | None, TrainConfig, int]]:
    """``(run id, config, seed)`` of every run of the run axis, points × seeds (point-major)."""
    if grid is None:
        return [(None, config, s) for s in seeds]
    return [(rid, c, s) for rid, c in zip(grid.run_ids, grid.configs(config)) for s in seeds]


def seed_dir_of(run_dir: Path, run_id: str | None, seed: int) -> Path:
    """A run's output directory: ``run_dir/[<run id>/]seed_<seed>``."""
    return run_dir / (run_id or "") / f"seed_{seed}"


__all__ = ["OutputError", "check_output_dir", "checkpoint_dir", "check_run_dir", "normalise_seeds",
           "prepare_run_dir", "process_seeds", "run_axis", "seed_dir_of"]
