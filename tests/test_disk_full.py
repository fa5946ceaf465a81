"""A full disk under ``python -m experiments.train``: one line ``error: ...`` naming the file and what
is intact, exit 1, and no traceback on stderr, from the process as a user runs it.

* a real full disk: the run's ``--out`` on a tiny tmpfs mounted in a private mount namespace
  (``unshare``; skipped where that is refused), so orbax's and tensorstore's own failure paths run
  (120 KiB: the first checkpoint fits, a later one does not; before the fix this printed orbax's ERROR
  log with the failed writer thread's traceback and one ``RuntimeError: Event loop is closed``
  traceback per array write still in flight), and so does the event writer's (8 KiB);
* ENOSPC injected into orbax's write of the last checkpoint's metadata (deterministic, any machine).

tests/test_tensorboard.py has a half-written event record (in-process: one line, exit 1, the rerun).
"""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from uavjax import experts

from tiny_run import CONFIG, tiny_expert, tiny_flags

REPO = Path(__file__).resolve().parents[1]
INJECT = f"""
import errno, os, runpy
from orbax.checkpoint._src.handlers import json_checkpoint_handler as jch

real = jch.JsonCheckpointHandler._save_fn

async def save_fn(self, x, directory):
    if f"{{os.sep}}{CONFIG.num_chunks}.orbax-checkpoint-tmp" in str(directory):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(directory / "metadata"))
    return await real(self, x, directory)

jch.JsonCheckpointHandler._save_fn = save_fn
runpy.run_module("experiments.train", run_name="__main__", alter_sys=True)
"""


def _train_flags(tmp_path: Path, out: Path) -> list[str]:
    expert = tmp_path / "expert.npz"
    experts.save(tiny_expert(), expert)
    return ["--out", str(out), "--seeds", "2", "--expert", str(expert), "--no-progress", *tiny_flags()]


def _one_error_line(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr and "Event loop is closed" not in proc.stderr, proc.stderr[-3000:]
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, proc.stderr[-3000:]
    return errors[0]


def _private_tmpfs_works() -> bool:
    if shutil.which("unshare") is None:
        return False
    probe = ["unshare", "--map-root-user", "--mount", "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt"]
    return subprocess.run(probe, capture_output=True).returncode == 0


@pytest.mark.skipif(not _private_tmpfs_works(), reason="no private mount namespace (unshare) here")
@pytest.mark.parametrize("size, flags, writer", [
    ("120k", ["--no-tensorboard"], "checkpoint step "),  # the first checkpoint fits, a later one not
    ("8k", [], "the TensorBoard events "),  # config.toml and one seed's first events fit
], ids=["checkpoint", "events"])
def test_a_real_full_disk_is_one_line_without_a_traceback(tmp_path, size, flags, writer):
    disk = tmp_path / "disk"
    disk.mkdir()
    mount_then_run = f'mount -t tmpfs -o size={size} tmpfs "$0" && exec "$@"'
    command = ["unshare", "--map-root-user", "--mount", "sh", "-c", mount_then_run, str(disk),
               sys.executable, "-m", "experiments.train", *_train_flags(tmp_path, disk / "out"), *flags]
    proc = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=300)
    line = _one_error_line(proc)
    assert line.startswith(f"error: writing {writer}") and f"{disk / 'out'}" in line
    assert "is intact: rerun to resume from it" in line or "no complete checkpoint exists yet" in line


def test_enospc_in_orbax_at_the_last_checkpoint_is_one_line_without_a_traceback(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-c", INJECT, *_train_flags(tmp_path, out)], cwd=REPO,
                          capture_output=True, text=True, timeout=300)
    line = _one_error_line(proc)
    ckpt_dir = out / CONFIG.algorithm / "checkpoints"
    assert line.startswith(f"error: writing checkpoint step {CONFIG.num_chunks} to {ckpt_dir} failed "
                           "(OSError: [Errno 28] No space left on device")
    assert line.endswith("the latest complete checkpoint, step 0, is intact: rerun to resume from it")
