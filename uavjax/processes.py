"""One training run shared by several processes, on one machine or several: each owns a share of the seeds.

Every process runs the same command (same config, seeds and output directory) with its own
:class:`ProcessShare`; it trains only its contiguous share of the seeds (:func:`share`), in its own
compiled program on its own devices, and writes its seeds' ``seed_<i>/`` outputs exactly as a
one-process run would, with its checkpoints in ``checkpoints/process_<i>_of_<n>/`` (the same command
with the same share resumes it). A seed's result does not depend on the process that trains it, nor on
how many there are (to the float tolerance of another vmapped batch size,
``tests/test_processes.py``).

The processes can be independent, or members of one ``jax.distributed`` cluster
(:func:`join_cluster`: JAX's coordination service, CPU collectives over gloo, the same code across
machines or on GPU nodes). Independent, process 0 learns of the others' results through the file
system (:func:`wait_for_outputs`, a shared output directory); in a cluster it gathers them with one
collective (:func:`gather_outputs`), so the machines need not share a file system, and a process that
is missing makes the others fail at start rather than wait. Either way each process compiles its own
program over its local devices: the seeds need no communication, so a program spanning every
process's devices would have nothing to send. Checkpoints stay one per process, each written by its
own process alone (orbax restricted to that process, :class:`uavjax.checkpoint.Checkpointer`) with its
SHA-256 over the bytes it holds.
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
    """Process ``index``'s contiguous share of ``items`` out of ``count``: the first ``len % count``
    processes take one more. ``share(range(5), 0, 2) == (0, 1, 2)``, ``share(range(5), 1, 2) == (3, 4)``."""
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
    """Every seed's ``run_dir/seed_<i>/metrics.json`` (in the order of ``seeds``), once each has been
    written at or after ``since`` (a ``time.time()``; outputs of an earlier run do not count).

    Raises:
      TimeoutError: naming the seeds still missing after ``timeout`` seconds.
    """
    paths = [Path(run_dir) / f"seed_{s}" / "metrics.json" for s in seeds]
    deadline = time.monotonic() + timeout
    while True:
        # metrics.json is written atomically, last of a seed's outputs; 1 s of slack for file systems
        # that store modification times in whole seconds.
        missing = [s for s, p in zip(seeds, paths) if not (p.is_file() and p.stat().st_mtime >= since - 1)]
        if not missing:
            return [json.loads(p.read_text()) for p in paths]
        if time.monotonic() > deadline:
            raise TimeoutError(f"seeds {missing} have no outputs in {run_dir} after {timeout:g} s: "
                               "is every process of the run running?")
        time.sleep(poll)


def join_cluster(coordinator: str, process: ProcessShare, timeout: int = 300) -> None:
    """Make this process member ``process.index`` of a ``jax.distributed`` cluster of
    ``process.count`` processes whose coordinator (process 0) listens at ``coordinator``
    (``"host:port"``; process 0 binds it, the others connect to it). Call before jax computes anything.

    On CPUs the collectives go over gloo (TCP), so the cluster works across machines as on one.

    Raises:
      ValueError: ``coordinator`` is not ``host:port``.
      RuntimeError: jax has already started its backends, or (after ``timeout`` seconds) not every
        process joined.
    """
    host, _, port = str(coordinator).rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"coordinator = {coordinator!r} is invalid: allowed host:port with a port in "
                         "[1, 65535] (process 0's address, e.g. 10.0.0.1:12355 or localhost:12355)")
    import jax

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=process.count,
                               process_id=process.index, initialization_timeout=timeout)


def gather_outputs(metrics: Sequence[dict]) -> list[dict]:
    """Every process's ``metrics`` (its seeds' ``metrics.json`` contents, in its seeds' order),
    concatenated in process order, which is seed order (:func:`share` is contiguous), on every
    process of the cluster: one all-gather of the JSON bytes. Every process must call it."""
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
