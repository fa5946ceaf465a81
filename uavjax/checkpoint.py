"""Checkpoints of a multi-seed training run, written between compiled chunks (orbax).

``directory/<step>/state/`` holds the batched :class:`~uavjax.trainer.TrainState` (flat ``leaf_00000 …``),
``directory/<step>/meta/`` the JSON config, seeds, logs, leaf table and a SHA-256 over it all and the
leaf bytes (orbax neither fsyncs nor notices a flipped byte); ``step`` counts completed chunks (0: after
BC pre-training). A restore must match the target's structure and the run (config, seeds, expert,
grid; :class:`ConfigMismatchError`); a failed write keeps the latest complete step. Saves are
synchronous and leave no numpy view on device buffers (that would turn the next donation into a copy).
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shutil
import threading
import warnings
from pathlib import Path
from typing import Any, Sequence

import jax
import numpy as np

from uavjax.config import TrainConfig
from uavjax.io import array_digest, host_copy, to_jsonable  # host_copy: re-exported
from uavjax.orbax_quiet import failing_quietly, quiet_orbax
from uavjax.validation import is_integer

FORMAT_VERSION = 1

_ITEMS = ("state", "meta")


class CheckpointError(ValueError):
    """A checkpoint is missing, incomplete, damaged or does not fit the target structure."""


class CheckpointWriteError(CheckpointError):
    """Writing a checkpoint failed (``step``); earlier ones stay, ``kept`` the latest complete or ``None``."""

    def __init__(self, message: str, *, step: int, kept: int | None):
        super().__init__(message)
        self.step, self.kept = step, kept


class ConfigMismatchError(CheckpointError):
    """The checkpoint belongs to another run; ``fields`` names what differs (dotted config names, ``seeds``, …)."""

    def __init__(self, message: str, fields: Sequence[str]):
        super().__init__(message)
        self.fields = tuple(fields)


@dataclasses.dataclass(frozen=True)
class Checkpoint:
    """A restored checkpoint: ``state`` has the target's structure, with numpy leaves."""

    step: int
    state: Any
    config: TrainConfig
    seeds: tuple[int, ...]
    logs: Any
    extra: dict
    path: Path


def _canonical(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True).encode()


def _digest(meta: dict, leaves: Sequence[np.ndarray]) -> str:
    return array_digest(leaves, with_dtype=True,
                        head=_canonical({k: v for k, v in meta.items() if k != "sha256"}))


def _flatten_dict(d: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(d, dict):
        return {prefix: d}
    out: dict[str, Any] = {}
    for k, v in d.items():
        name = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict) and v:
            out.update(_flatten_dict(v, name))
        else:
            out[name] = v
    return out


def config_differences(saved: dict, current: dict) -> list[str]:
    """Dotted names of the fields that differ between two config dicts (compared as JSON data)."""
    a = _flatten_dict(json.loads(json.dumps(to_jsonable(saved))))
    b = _flatten_dict(json.loads(json.dumps(to_jsonable(current))))
    return sorted(k for k in set(a) | set(b) if a.get(k, "<missing>") != b.get(k, "<missing>"))


def config_mismatches(saved: dict, config: TrainConfig) -> tuple[list[str], list[str]]:
    """``(mismatching, added)`` dotted names between a checkpoint's config dict and ``config``; a field
    the checkpoint lacks that ``config`` holds at its default is *added*, not a mismatch."""
    saved = type(config).upgrade_dict(saved) if isinstance(saved, dict) else saved
    differ = config_differences(saved, config.to_dict())
    if not differ:
        return [], []
    saved_flat = _flatten_dict(json.loads(json.dumps(to_jsonable(saved))))
    current = _flatten_dict(json.loads(json.dumps(to_jsonable(config.to_dict()))))
    try:
        defaults = _flatten_dict(json.loads(json.dumps(to_jsonable(
            type(config)(algorithm=config.algorithm).to_dict()))))
    except Exception:  # noqa: BLE001 - no usable defaults: every difference counts
        defaults = {}
    added = [f for f in differ if f not in saved_flat and f in defaults and current.get(f) == defaults[f]]
    return [f for f in differ if f not in added], added


def describe_differences(saved: dict, current: dict, names: Sequence[str],
                         label: str = "checkpoint") -> str:
    """``name (checkpoint A, now B), …`` for the dotted field ``names`` of two config dicts."""
    a, b = _flatten_dict(to_jsonable(saved)), _flatten_dict(to_jsonable(current))
    parts = [f"{n} ({label} {a.get(n, '<missing>')!r}, now {b.get(n, '<missing>')!r})" for n in names]
    return ", ".join(parts)


def expert_digest(expert) -> str:
    """SHA-256 of an expert dataset's arrays (shape, dtype and bytes)."""
    return array_digest([host_copy(expert.observations), host_copy(expert.actions)], with_dtype=True)


def _leaf_table(tree) -> tuple[list[str], list[Any], Any]:
    path_leaves, treedef = jax.tree_util.tree_flatten_with_path(tree)
    paths = [jax.tree_util.keystr(p) for p, _ in path_leaves]
    return paths, [leaf for _, leaf in path_leaves], treedef


class Checkpointer:
    """The checkpoints of one run in ``directory``, the latest ``keep`` kept; a context manager."""

    def __init__(self, directory: str | os.PathLike, keep: int = 3):
        if not is_integer(keep, 1):
            raise ValueError(f"keep = {keep!r} is invalid: allowed an integer >= 1")
        import orbax.checkpoint as ocp  # imported here: it takes a second and most users never need it

        self._ocp = ocp
        self.directory = Path(directory).absolute()
        self.keep = keep
        multiprocessing, items = {}, dict(item_names=_ITEMS)
        if jax.process_count() > 1:
            # Each cluster member owns its checkpoints, so orbax acts for this process alone. It still
            # writes NumPy arrays from process 0 only: uavjax.cluster_checkpoint uses a helper process.
            me = jax.process_index()
            alone = ocp.options.MultiprocessingOptions(
                primary_host=me, active_processes={me}, barrier_sync_key_prefix=f"uavjax_process_{me}")
            multiprocessing = dict(multiprocessing_options=alone)
            items = dict(item_handlers={"state": ocp.StandardCheckpointHandler(multiprocessing_options=alone),
                                        "meta": ocp.JsonCheckpointHandler(multiprocessing_options=alone)})
            self.directory.mkdir(parents=True, exist_ok=True)  # orbax cannot create it in this mode
        options = ocp.CheckpointManagerOptions(
            enable_async_checkpointing=False,  # a save is on disk when save() returns (see module doc)
            preservation_policy=ocp.checkpoint_managers.LatestN(n=keep),
            cleanup_tmp_directories=True,  # leftovers of a crashed save
            create=not multiprocessing,
            **multiprocessing,
        )
        with quiet_orbax():
            self._manager = ocp.CheckpointManager(self.directory, options=options, **items)
        _remove_unfinished(self.directory)  # of a crashed or failed save (never listed as steps)

    def __enter__(self) -> "Checkpointer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        with quiet_orbax():
            self._manager.close()

    @property
    def steps(self) -> list[int]:
        """Completed (finalised) steps on disk, ascending."""
        with quiet_orbax():
            self._manager.reload()
            return sorted(self._manager.all_steps())

    @property
    def latest_step(self) -> int | None:
        steps = self.steps
        return steps[-1] if steps else None

    def step_path(self, step: int) -> Path:
        return self.directory / str(step)

    def save(self, step: int, state: Any, *, config: TrainConfig, seeds: Sequence[int], logs: Any = None,
             extra: dict | None = None, expert_sha256: str | None = None) -> Path:
        """Write ``state`` (a pytree of arrays, JSON-able ``logs``/``extra``) as step ``step``; its directory."""
        paths, leaves, _ = _leaf_table(state)
        host = [host_copy(leaf) for leaf in leaves]
        meta = to_jsonable({
            "format_version": FORMAT_VERSION,
            "step": int(step),
            "config": config.to_dict(),
            "seeds": [int(s) for s in seeds],
            "expert_sha256": expert_sha256,
            "logs": logs,
            "extra": extra or {},
            "leaves": [{"path": p, "shape": list(a.shape), "dtype": a.dtype.str}
                       for p, a in zip(paths, host)],
        })
        meta = json.loads(_canonical(meta))  # exactly what the JSON file will give back
        meta["sha256"] = _digest(meta, host)
        flat = {f"leaf_{i:05d}": a for i, a in enumerate(host)}
        return self._write(step, flat, meta)

    def _write(self, step: int, flat: dict, meta: dict) -> Path:
        """Write the arrays ``flat`` and the metadata ``meta`` as step ``step`` (one orbax save)."""
        ocp = self._ocp
        threads_before = set(threading.enumerate())
        with failing_quietly():
            try:
                self._manager.reload()
                if step in self._manager.all_steps():
                    self._manager.delete(step)
                self._manager.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(flat),
                                                                 meta=ocp.args.JsonSave(meta)), force=True)
                self._manager.wait_until_finished()
            except Exception as e:  # noqa: BLE001 - ENOSPC, EACCES, EIO, … all mean "not written"
                # Free the never-listed temporary directory once orbax's background writes have
                # ended (they would recreate parts of it); the next Checkpointer removes any leftover.
                with contextlib.suppress(Exception):
                    self._manager.wait_until_finished()
                for thread in set(threading.enumerate()) - threads_before:
                    if thread is not threading.current_thread():
                        thread.join(timeout=30)
                _remove_unfinished(self.directory, step)
                try:
                    complete = self.steps
                except Exception:  # noqa: BLE001
                    complete = []
                kept = complete[-1] if complete else None
                where = (f"the latest complete checkpoint, step {kept}, is intact: rerun to resume from it"
                         if kept is not None else "no complete checkpoint exists yet")
                raise CheckpointWriteError(
                    f"writing checkpoint step {step} to {self.directory} failed ({type(e).__name__}: "
                    f"{_short(e)}); {where}", step=int(step), kept=kept) from e
        return self.step_path(step)

    def read_meta(self, step: int) -> dict:
        """The JSON metadata of ``step`` (not yet checked against the state's bytes)."""
        ocp = self._ocp
        path = self.step_path(step)
        if step not in self.steps:
            raise CheckpointError(f"no complete checkpoint at step {step} in {self.directory} "
                                  f"(complete steps: {self.steps})")
        try:
            with quiet_orbax():
                meta = self._manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
        except Exception as e:  # noqa: BLE001 - any read/parse failure means the same to a user
            raise CheckpointError(f"checkpoint {path} is damaged: its metadata cannot be read "
                                  f"({type(e).__name__}: {_short(e)})") from None
        if not isinstance(meta, dict) or meta.get("format_version") != FORMAT_VERSION:
            version = meta.get("format_version") if isinstance(meta, dict) else None
            raise CheckpointError(f"checkpoint {path}: unsupported or damaged metadata "
                                  f"(format_version {version!r}, expected {FORMAT_VERSION})")
        return meta

    def restore(self, target: Any, *, config: TrainConfig, seeds: Sequence[int] | None = None,
                step: int | None = None, expert_sha256: str | None = None,
                grid: list | None = None) -> Checkpoint:
        """Restore ``step`` (default: the latest) into ``target``'s structure; the run must match."""
        ocp = self._ocp
        if step is None:
            step = self.latest_step
            if step is None:
                raise CheckpointError(f"no complete checkpoint in {self.directory}")
        path = self.step_path(step)
        meta = self.read_meta(step)
        _check_same_run(meta, path, config, seeds, expert_sha256, warn=True, grid=grid)

        paths, target_leaves, treedef = _leaf_table(target)
        recorded = meta.get("leaves", [])
        expected = [{"path": p, "shape": list(np.shape(t)), "dtype": np.dtype(t.dtype).str}
                    for p, t in zip(paths, target_leaves)]
        if recorded != expected:
            raise CheckpointError(f"checkpoint {path} does not fit the target structure: "
                                  f"{_structure_difference(recorded, expected)}")

        abstract = {f"leaf_{i:05d}": jax.ShapeDtypeStruct(tuple(e["shape"]), np.dtype(e["dtype"]))
                    for i, e in enumerate(expected)}
        try:
            with quiet_orbax():
                restored = self._manager.restore(
                    step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract)))["state"]
            leaves = [np.asarray(restored[f"leaf_{i:05d}"]) for i in range(len(expected))]
        except Exception as e:  # noqa: BLE001
            raise CheckpointError(f"checkpoint {path} is damaged: its arrays cannot be read "
                                  f"({type(e).__name__}: {_short(e)})") from None
        for leaf, e in zip(leaves, expected):
            if list(leaf.shape) != e["shape"] or leaf.dtype.str != e["dtype"]:
                raise CheckpointError(f"checkpoint {path} is damaged: {e['path']} came back as "
                                      f"{leaf.dtype.str}{list(leaf.shape)}, recorded {e['dtype']}{e['shape']}")
        if _digest(meta, leaves) != meta.get("sha256"):
            raise CheckpointError(f"checkpoint {path} is damaged: SHA-256 mismatch (the stored arrays "
                                  "or metadata differ from what was written)")
        return Checkpoint(step=int(step), state=jax.tree_util.tree_unflatten(treedef, leaves),
                          config=config, seeds=tuple(meta["seeds"]), logs=meta.get("logs"),
                          extra=meta.get("extra", {}), path=path)

    def check_same_run(self, step: int, *, config: TrainConfig, seeds: Sequence[int] | None = None,
                       expert_sha256: str | None = None, grid: list | None = None) -> None:
        """Raise :class:`ConfigMismatchError` if ``step`` belongs to another run; reads no arrays."""
        _check_same_run(self.read_meta(step), self.step_path(step), config, seeds, expert_sha256,
                        warn=False, grid=grid)

    def delete_all(self) -> None:
        """Remove every checkpoint of this directory (complete or not)."""
        self.close()
        shutil.rmtree(self.directory, ignore_errors=True)
        self.__init__(self.directory, self.keep)


def _remove_unfinished(directory: Path, step: int | None = None) -> None:
    """Delete orbax's temporary directories of unfinished saves (one writer per directory)."""
    pattern = f"{int(step)}.orbax-checkpoint-tmp*" if step is not None else "*.orbax-checkpoint-tmp*"
    for leftover in directory.glob(pattern):
        if leftover.name.split(".", 1)[0].isdigit():
            shutil.rmtree(leftover, ignore_errors=True)


def _check_same_run(meta: dict, path: Path, config: TrainConfig, seeds, expert_sha256, *,
                    warn: bool, grid: list | None = None) -> None:
    saved_config = meta.get("config", {})
    differ, added = config_mismatches(saved_config, config)
    if added and warn:
        warnings.warn(f"checkpoint {path} predates the config fields {added}; they hold their "
                      "default values, so it is resumed", RuntimeWarning, stacklevel=3)
    if differ:
        raise ConfigMismatchError(
            f"checkpoint {path} was made with a different config; differing fields: "
            f"{describe_differences(saved_config, config.to_dict(), differ)}", differ)
    if seeds is not None and [int(s) for s in seeds] != meta.get("seeds"):
        raise ConfigMismatchError(f"checkpoint {path} holds seeds {meta.get('seeds')}, not "
                                  f"{[int(s) for s in seeds]}", ["seeds"])
    saved_grid = (meta.get("extra") or {}).get("grid")
    if json.loads(json.dumps(to_jsonable(grid))) != saved_grid:  # a hyperparameter grid (uavjax.grid)
        raise ConfigMismatchError(f"checkpoint {path} was made with another grid (checkpoint "
                                  f"{saved_grid}, now {grid})", ["grid"])
    if expert_sha256 is not None and meta.get("expert_sha256") not in (None, expert_sha256):
        raise ConfigMismatchError(f"checkpoint {path} was trained on another expert dataset "
                                  f"(SHA-256 {meta.get('expert_sha256')}, now {expert_sha256})",
                                  ["expert"])


def _structure_difference(recorded: list, expected: list) -> str:
    if len(recorded) != len(expected):
        return f"{len(recorded)} leaves recorded, the target has {len(expected)}"
    for r, e in zip(recorded, expected):
        if r != e:
            return (f"leaf {e.get('path')}: recorded {r.get('path')} {r.get('dtype')}{r.get('shape')}, "
                    f"target {e['dtype']}{e['shape']}")
    return "unknown difference"


def _short(e: Exception, limit: int = 300) -> str:
    s = str(e).replace("\n", " ")
    return s if len(s) <= limit else s[:limit] + " …"
