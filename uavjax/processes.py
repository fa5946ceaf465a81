"""One training run shared by several processes, on one machine or several: each owns a share of the seeds.

Every process runs the same command with its own :class:`ProcessShare`, trains its contiguous share
(:func:`share`) and writes it as a one-process run would. Independent processes see each other's
results through a shared directory (:func:`wait_for_outputs`); a ``jax.distributed`` cluster
(:func:`join_cluster`) gathers them with one collective (:func:`gather_outputs`).
"""
from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Sequence, TypeVar

from uavjax.validation import is_integer

T = TypeVar("T")


def share(items: Sequence[T], index: int, count: int) -> tuple[T, ...]:
    """Process ``index``'s contiguous share of ``items``; the first ``len % count`` take one more."""
    items = tuple(items)
    if len(items) < count:
        raise ValueError(f"{len(items)} seed(s) cannot be shared by {count} processes: every process "
                         "needs at least one (more seeds, or fewer processes)")
    size, extra = divmod(len(items), count)
    start = index * size + min(index, extra)
    return items[start:start + size + (index < extra)]


@dataclasses.dataclass(frozen=True)
class ProcessShare:
    """This process's place in a run shared by ``count`` processes: ``index`` in ``[0, count)``."""

    index: int
    count: int

    def __post_init__(self):
        if not is_integer(self.count, 1):
            raise ValueError(f"ProcessShare.count = {self.count!r} is invalid: allowed an integer >= 1")
        if not (is_integer(self.index, 0) and self.index < self.count):
            raise ValueError(f"ProcessShare.index = {self.index!r} is invalid: allowed an integer in "
                             f"[0, {self.count - 1}] (count = {self.count})")

    def seeds(self, seeds: Sequence[int]) -> tuple[int, ...]:
        """This process's share of ``seeds``."""
        return share(seeds, self.index, self.count)

    @property
    def checkpoint_subdir(self) -> str:
        return f"process_{self.index}_of_{self.count}"


def wait_for_outputs(run_dir: str | Path, seeds: Sequence[int], since: float, timeout: float = 86400.0,
                     poll: float = 2.0) -> list[dict]:
    """Every seed's ``metrics.json`` once written after ``since``; ``TimeoutError`` after ``timeout`` s."""
    paths = [Path(run_dir) / f"seed_{s}" / "metrics.json" for s in seeds]
    deadline = time.monotonic() + timeout
    while True:
        # metrics.json is written last and atomically; 1 s of slack for whole-second mtimes.
        missing = [s for s, p in zip(seeds, paths) if not (p.is_file() and p.stat().st_mtime >= since - 1)]
        if not missing:
            return [json.loads(p.read_text()) for p in paths]
        if time.monotonic() > deadline:
            raise TimeoutError(f"seeds {missing} have no outputs in {run_dir} after {timeout:g} s: "
                               "is every process of the run running?")
        time.sleep(poll)


def join_cluster(coordinator: str, process: ProcessShare, timeout: int = 300) -> None:
    """Join a ``jax.distributed`` cluster (coordinator ``host:port``) as ``process.index``, before jax runs."""
    host, _, port = str(coordinator).rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"coordinator = {coordinator!r} is invalid: allowed host:port with a port in "
                         "[1, 65535] (process 0's address, e.g. 10.0.0.1:12355 or localhost:12355)")
    import jax

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=process.count,
                               process_id=process.index, initialization_timeout=timeout)


def gather_outputs(metrics: Sequence[dict]) -> list[dict]:
    """Every process's ``metrics`` in process (= seed) order, by one all-gather; every process calls it."""
    import numpy as np
    from jax.experimental import multihost_utils

    from uavjax.io import to_jsonable

    data = np.frombuffer(json.dumps(to_jsonable(list(metrics))).encode(), np.uint8)
    sizes = np.asarray(multihost_utils.process_allgather(np.array([data.size], np.int32))).reshape(-1)
    padded = np.zeros(int(sizes.max()), np.uint8)
    padded[:data.size] = data
    every = np.asarray(multihost_utils.process_allgather(padded))
    return [m for row, n in zip(every, sizes) for m in json.loads(row[:n].tobytes().decode())]


__all__ = ["ProcessShare", "gather_outputs", "join_cluster", "share", "wait_for_outputs"]
