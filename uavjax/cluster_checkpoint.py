"""Checkpoints of one process of a ``jax.distributed`` cluster, written by a helper process outside it.

orbax writes NumPy arrays from a cluster's process 0 only and refuses host-local ``jax.Array``s, so a
member hands each save to its own ``spawn``ed helper outside the cluster, which writes it with a plain
:class:`~uavjax.checkpoint.Checkpointer` (same format: resumable by independent processes too). Reads
stay in the member; arrays reach the helper through a pipe (the files hold no pickle).
"""
from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
from pathlib import Path

import jax

from uavjax.checkpoint import Checkpointer, CheckpointWriteError


class ClusterCheckpointer(Checkpointer):
    """A :class:`~uavjax.checkpoint.Checkpointer` whose saves a helper process writes (module doc)."""

    def __init__(self, directory: str | os.PathLike, keep: int = 3):
        super().__init__(directory, keep)
        self._writer = concurrent.futures.ProcessPoolExecutor(
            max_workers=1, mp_context=multiprocessing.get_context("spawn"),
            initializer=_open_writer, initargs=(str(self.directory), keep))
        self._writer.submit(int)  # start the helper now (its imports take seconds), beside the compile

    def _write(self, step: int, flat: dict, meta: dict) -> Path:
        failed = self._writer.submit(_write, step, flat, meta).result()
        if failed is not None:  # re-raised here: the exception's keyword fields do not pickle
            message, kept = failed
            raise CheckpointWriteError(message, step=int(step), kept=kept)
        return self.step_path(step)

    def close(self) -> None:
        self._writer.shutdown(wait=True)
        super().close()


def open_checkpointer(directory: str | os.PathLike, keep: int = 3) -> Checkpointer:
    """A :class:`ClusterCheckpointer` in a multi-process ``jax.distributed`` cluster, else a plain one."""
    return (ClusterCheckpointer if jax.process_count() > 1 else Checkpointer)(directory, keep)


# The helper process's one checkpointer (each helper serves one member's directory).
_helper: dict[str, Checkpointer] = {}


def _open_writer(directory: str, keep: int) -> None:
    _helper["checkpointer"] = Checkpointer(directory, keep)


def _write(step: int, flat: dict, meta: dict) -> tuple[str, int | None] | None:
    try:
        _helper["checkpointer"]._write(step, flat, meta)
    except CheckpointWriteError as e:
        return str(e), e.kept
    return None


__all__ = ["ClusterCheckpointer", "open_checkpointer"]
