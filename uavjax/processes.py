"""One training run shared by several processes, on one machine or several: each owns a share of the seeds.

Every process runs the same command (same config, seeds and output directory) with its own
:class:`ProcessShare`; it trains only its contiguous share of the seeds (:func:`share`), in its own
compiled program on its own cores, and writes its seeds' ``seed_<i>/`` outputs exactly as a
one-process run would, with its checkpoints in ``checkpoints/process_<i>_of_<n>/`` (the same command
with the same share resumes it). A seed's result does not depend on the process that trains it, nor on
how many there are (to the float tolerance of another vmapped batch size,
``tests/test_processes.py``). Process 0 can wait for every seed's outputs (:func:`wait_for_outputs`,
through the file system) to report them all.

Why not ``jax.distributed`` and one program over every process's devices: the seeds are independent,
so such a program would have nothing to communicate, and orbax, which writes the checkpoints, only
saves arrays that span processes once ``jax.distributed`` is up (a process's own arrays are refused,
and NumPy arrays are written by process 0 alone), so a checkpoint per process, each with its SHA-256
over the bytes it holds, would no longer be possible. Independent processes keep checkpoints, resume
and the integrity check exactly as in one process, and let a failed process be rerun alone.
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


__all__ = ["ProcessShare", "share", "wait_for_outputs"]
