"""A training killed at any moment resumes from its last complete checkpoint with the same command, and
ends bit for bit where an uninterrupted run ends.

``python -m experiments.train`` (the smallest TD3 run: 2 seeds, 4 chunks of one round) is SIGKILLed
three times in a row, each rerun with the same command and the same output directory:

1. after chunk 2 was computed, before its checkpoint is started (the chunk's work is lost);
2. inside the write of checkpoint 3: every file of it is on disk in orbax's temporary directory, the
   rename that publishes it has not happened;
3. while the final results are written: seed 1's ``actor.msgpack`` is written, its ``policy.json``
   is not.

The fourth run finishes. Its policies, logs, metrics and final checkpoint equal those of an
uninterrupted run byte for byte (metrics apart from the timings).

The kills are deterministic, not timed: every process is started with a ``sitecustomize.py`` (on
``PYTHONPATH``) that does nothing unless ``UAVJAX_TEST_KILL`` names a moment, and then wraps the
function reached at that moment so that it SIGKILLs its own process there. The command line is the
same for every run. The processes share a persistent JAX compilation cache, so that only the first
one compiles (the compiled programs are the same: the uninterrupted run is the one that compiles).
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ALGORITHM = "td3"
SEEDS = 2
FLAGS = ["--algorithm", ALGORITHM, "--seeds", str(SEEDS), "--no-progress", "--env.episode-steps", "10",
         "--episodes", "16", "--num-envs", "4", "--batch-size", "16", "--buffer-steps", "40",
         "--warmup-steps", "4", "--actor-freeze-steps", "0", "--actor-hidden", "16",
         "--critic-hidden", "16", "--chunk-rounds", "1", "--checkpoint-every", "1"]
CHUNKS = 4

HOOK = textwrap.dedent('''
    """Test hook of tests/test_crash_resume.py: SIGKILL this process at the moment UAVJAX_TEST_KILL names.

    It imports nothing heavy at start-up: the function to wrap is patched when its module is first
    imported (a meta-path finder that runs the patch right after the module's own code)."""
    import os

    _SPEC = os.environ.get("UAVJAX_TEST_KILL")
    if _SPEC:
        import importlib.abc
        import importlib.util
        import signal
        import sys

        def _die(where):
            sys.stderr.write(f"KILLED {where}\\n")
            sys.stderr.flush()
            os.kill(os.getpid(), signal.SIGKILL)

        class _PatchAfterImport(importlib.abc.MetaPathFinder):
            def __init__(self, name, patch):
                self.name, self.patch = name, patch

            def find_spec(self, fullname, path, target=None):
                if fullname != self.name:
                    return None
                sys.meta_path.remove(self)
                spec = importlib.util.find_spec(fullname)
                run = spec.loader.exec_module

                def exec_module(module):
                    run(module)
                    self.patch(module)

                spec.loader.exec_module = exec_module
                return spec

        _KIND, _, _ARG = _SPEC.partition(":")

        def _before_checkpoint(module):
            save = module.Checkpointer.save

            def wrapped(self, step, *args, **kwargs):
                if step == int(_ARG):
                    _die(f"before checkpoint {step}")
                return save(self, step, *args, **kwargs)

            module.Checkpointer.save = wrapped

        def _inside_checkpoint(module):
            finalize = module.AtomicRenameTemporaryPath.finalize

            async def wrapped(self, *args, **kwargs):
                if os.path.basename(str(self.get_final())) == _ARG:
                    _die(f"inside the write of checkpoint {_ARG}")
                return await finalize(self, *args, **kwargs)

            module.AtomicRenameTemporaryPath.finalize = wrapped

        def _inside_outputs(module):
            write = module.atomic_write

            def wrapped(path, data):
                written = write(path, data)
                if path.name == "actor.msgpack" and path.parent.parent.name == f"seed_{_ARG}":
                    _die(f"after {path}")
                return written

            module.atomic_write = wrapped

        _HOOKS = {"before_checkpoint": ("uavjax.checkpoint", _before_checkpoint),
                  "inside_checkpoint": ("orbax.checkpoint._src.path.atomicity", _inside_checkpoint),
                  "inside_outputs": ("uavjax.policy", _inside_outputs)}
        if _KIND not in _HOOKS:
            raise SystemExit(f"unknown UAVJAX_TEST_KILL {_SPEC!r}")
        sys.meta_path.insert(0, _PatchAfterImport(*_HOOKS[_KIND]))
''')


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    hook = tmp_path_factory.mktemp("hook")
    (hook / "sitecustomize.py").write_text(HOOK)
    cache = tmp_path_factory.mktemp("jax_cache")
    e = dict(os.environ)
    e.pop("UAVJAX_TEST_KILL", None)
    e.update(PYTHONPATH=os.pathsep.join([str(hook)] + [p for p in [e.get("PYTHONPATH")] if p]),
             JAX_COMPILATION_CACHE_DIR=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
             JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="-1")
    return e


def train(out: Path, env: dict, kill: str | None = None) -> subprocess.CompletedProcess:
    """The same command every time; only the environment says where (if at all) to die."""
    env = dict(env, **({"UAVJAX_TEST_KILL": kill} if kill else {}))
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "experiments.train", "--out", str(out), *FLAGS],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    print(f"{kill or 'no kill'}: {time.perf_counter() - start:.1f} s")  # shown by pytest -s / on failure
    return proc


def steps(run_dir: Path) -> list[int]:
    ckpt = run_dir / "checkpoints"
    return sorted(int(p.name) for p in ckpt.iterdir() if p.is_dir() and p.name.isdigit())


def stamp(run_dir: Path, step: int) -> tuple[int, int]:
    meta = run_dir / "checkpoints" / str(step) / "meta" / "metadata"
    st = meta.stat()
    return st.st_ino, st.st_mtime_ns


def results(run_dir: Path) -> dict[str, bytes]:
    """Every result file that must be identical (metrics without their timings), and the final
    checkpoint's SHA-256 (over its config, logs and every array of the state of all seeds)."""
    out = {}
    for seed in range(SEEDS):
        d = run_dir / f"seed_{seed}"
        out[f"{seed}/actor"] = (d / "policy" / "actor.msgpack").read_bytes()
        out[f"{seed}/policy.json"] = (d / "policy" / "policy.json").read_bytes()
        out[f"{seed}/train_log"] = (d / "train_log.csv").read_bytes()
        metrics = json.loads((d / "metrics.json").read_text())
        metrics.pop("timing_seconds")
        out[f"{seed}/metrics"] = json.dumps(metrics, sort_keys=True).encode()
    meta = json.loads((run_dir / "checkpoints" / str(CHUNKS) / "meta" / "metadata").read_text())
    out["checkpoint_sha256"] = meta["sha256"].encode()
    return out


@pytest.mark.slow
def test_killed_three_times_resumes_to_the_uninterrupted_result(env, tmp_path):
    reference = train(tmp_path / "reference", env)  # compiles, and fills the compilation cache
    assert reference.returncode == 0, reference.stderr[-3000:]
    out = tmp_path / "run"
    run_dir = out / ALGORITHM

    # 1. Killed during training: chunk 2 computed, its checkpoint not started.
    p = train(out, env, kill="before_checkpoint:2")
    assert p.returncode == -signal.SIGKILL and "KILLED before checkpoint 2" in p.stderr, p.stderr[-3000:]
    assert steps(run_dir) == [0, 1] and not list(run_dir.glob("seed_*"))
    kept = {s: stamp(run_dir, s) for s in (0, 1)}

    # 2. Killed inside a checkpoint write: step 3 fully written to its temporary directory, unpublished.
    p = train(out, env, kill="inside_checkpoint:3")
    assert p.returncode == -signal.SIGKILL and "inside the write of checkpoint 3" in p.stderr, p.stderr[-3000:]
    assert steps(run_dir) == [0, 1, 2]
    assert {s: stamp(run_dir, s) for s in (0, 1)} == kept  # resumed from step 1, not started over
    tmp = [q for q in (run_dir / "checkpoints").iterdir() if q.name.startswith("3.")]
    assert tmp and all("tmp" in q.name for q in tmp) and any((q / "state").exists() for q in tmp)
    kept = stamp(run_dir, 2)

    # 3. Killed while the final results are written: seed 0 done, seed 1 half-written.
    p = train(out, env, kill="inside_outputs:1")
    assert p.returncode == -signal.SIGKILL and "KILLED after" in p.stderr, p.stderr[-3000:]
    assert steps(run_dir) == [2, 3, 4] and stamp(run_dir, 2) == kept
    assert not [q for q in (run_dir / "checkpoints").iterdir() if "tmp" in q.name]  # cleaned up
    assert (run_dir / "seed_0" / "metrics.json").is_file()
    assert (run_dir / "seed_1" / "policy" / "actor.msgpack").is_file()
    assert not (run_dir / "seed_1" / "policy" / "policy.json").exists()
    assert not (run_dir / "seed_1" / "metrics.json").exists()

    # 4. The same command once more: resumes at the end, writes the results.
    p = train(out, env)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "seed 1: position MAE" in p.stdout and "compile 0.0 s" in p.stdout  # nothing recomputed
    expected, got = results(tmp_path / "reference" / ALGORITHM), results(run_dir)
    assert [k for k in expected if expected[k] != got[k]] == []
