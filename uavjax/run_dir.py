"""The output directory of a training run: writable, and not holding another run.

:func:`check_output_dir` proves that a file can be written (before anything is compiled);
:func:`check_run_dir` refuses a directory that holds a run of another config or other seeds (what
:func:`uavjax.runner.run_training` refuses without ``overwrite``); :func:`prepare_run_dir` clears it
when asked to.
"""
from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path
from typing import Sequence

from uavjax.checkpoint import (Checkpointer, CheckpointError, ConfigMismatchError, config_mismatches,
                               describe_differences)
from uavjax.config import TrainConfig
from uavjax.validation import is_integer


class OutputError(OSError):
    """The output directory cannot be written (it is under a file, not writable, the disk is full);
    the message names the path and what was (or was not) kept."""



# -- checks -----------------------------------------------------------------------------------
def check_output_dir(path: str | Path) -> Path:
    """Create ``path`` (with its parents) and prove that a file can be written there, or raise
    :class:`OutputError` naming it: called before anything is compiled or trained."""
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


def _foreign_outputs(run_dir: Path, config: TrainConfig) -> ConfigMismatchError | None:
    """The error for the first saved policy under ``run_dir`` trained with another config, if any."""
    for meta_path in sorted(run_dir.glob("seed_*/policy/policy.json")):
        try:
            saved = json.loads(meta_path.read_text())["train_config"]
        except (OSError, ValueError, KeyError, TypeError):
            continue  # unreadable or partial: rewritten at the end, never loaded
        differ, _ = config_mismatches(saved, config)
        if differ:
            return ConfigMismatchError(
                f"{meta_path} was trained with a different config; differing fields: "
                f"{describe_differences(saved, config.to_dict(), differ, 'saved')}", differ)
    return None


def _find_mismatch(ckpt: Checkpointer, run_dir: Path, config: TrainConfig, seeds,
                   expert_sha) -> ConfigMismatchError | None:
    """Why ``run_dir`` holds another run (its latest readable checkpoint or a saved policy), if it does."""
    for step in reversed(ckpt.steps):
        try:
            ckpt.check_same_run(step, config=config, seeds=seeds, expert_sha256=expert_sha)
            break
        except ConfigMismatchError as e:
            return e
        except CheckpointError:
            continue  # damaged: the restore skips it too; look at the one before
    return _foreign_outputs(run_dir, config)


def _refusal(run_dir: Path, mismatch: ConfigMismatchError) -> ConfigMismatchError:
    return ConfigMismatchError(
        f"{run_dir} holds another run, not overwritten: {mismatch}; use another output directory, "
        "or overwrite it (overwrite=True; --overwrite on the command line)", mismatch.fields)


def check_run_dir(out_dir: str | Path, config: TrainConfig, seeds: int | Sequence[int],
                  name: str | None = None) -> None:
    """Raise :class:`~uavjax.checkpoint.ConfigMismatchError` if ``out_dir/<name>/`` (default name:
    the algorithm) holds a run of another config or other seeds (what :func:`run_training` refuses
    without ``overwrite``); for a command line to call before it collects expert data or compiles.
    Creates nothing."""
    run_dir = Path(out_dir) / (name or config.algorithm)
    if (run_dir / "checkpoints").is_dir():
        with Checkpointer(run_dir / "checkpoints") as ckpt:
            mismatch = _find_mismatch(ckpt, run_dir, config, normalise_seeds(seeds), None)
    elif any(run_dir.glob("seed_*")):  # outputs without checkpoints: no Checkpointer (it would create one)
        mismatch = _foreign_outputs(run_dir, config)
    else:
        return
    if mismatch is not None:
        raise _refusal(run_dir, mismatch)


def prepare_run_dir(ckpt: Checkpointer, run_dir: Path, config: TrainConfig, seeds, expert_sha, *,
                     resume: bool, overwrite: bool, progress: bool) -> None:
    """Refuse a run directory that holds another run (config, seeds or expert data) unless
    ``overwrite``, which clears it; ``resume=False`` clears a directory of this same run."""
    mismatch = _find_mismatch(ckpt, run_dir, config, seeds, expert_sha)
    if mismatch is not None:
        if not overwrite:
            raise _refusal(run_dir, mismatch)
        if progress:
            print(f"overwriting the run in {run_dir} (it differs in {', '.join(mismatch.fields)})",
                  file=sys.stderr)
        ckpt.delete_all()
        for seed_dir in run_dir.glob("seed_*"):
            shutil.rmtree(seed_dir)
    elif not resume and ckpt.steps:
        ckpt.delete_all()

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


__all__ = ["OutputError", "check_output_dir", "check_run_dir", "normalise_seeds", "prepare_run_dir"]
