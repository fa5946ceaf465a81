"""A run shared by two processes (``experiments.train --num-processes 2``) gives the one-process run's
seeds: each process trains its share, the outputs land where one process would put them, process 0
reports every seed (gathered through a jax.distributed cluster, or through the files), and the same
commands resume from each process's own checkpoints."""
import os
import socket
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from uavjax import load_policy
from uavjax.envs.uav_env import EnvConfig
from uavjax.processes import ProcessShare, share
from uavjax.runner import run_training
from uavjax import presets

REPO = Path(__file__).resolve().parents[1]
SIZES = dict(algorithm="td3", window=1, episodes=16, num_envs=4, updates_per_step=1, batch_size=16,
             buffer_steps=40, warmup_steps=4, policy_delay=2, actor_freeze_steps=0, actor_hidden=(16,),
             critic_hidden=(16,), chunk_rounds=2)
CONFIG = presets.load(env=EnvConfig(episode_steps=10), overlays=("published",), **SIZES)


def _flags() -> list[str]:
    flags = ["--env.episode-steps", "10", "--overlay", "published"]
    for name, value in SIZES.items():
        flags += [f"--{name.replace('_', '-')}", *(map(str, value) if isinstance(value, tuple) else [str(value)])]
    return flags


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _run_two(out: Path, cluster: bool) -> list[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    coordinator = ["--coordinator", f"localhost:{_free_port()}"] if cluster else []
    procs = [subprocess.Popen([sys.executable, "-m", "experiments.train", *_flags(), "--seeds", "3",
                               "--out", str(out), "--devices", "1", "--no-progress",
                               "--num-processes", "2", "--process-id", str(i), *coordinator],
                              cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    outputs = []
    for p in procs:
        stdout, stderr = p.communicate(timeout=600)
        assert p.returncode == 0, stderr[-3000:]
        outputs.append(stdout)
    return outputs


def test_two_processes_give_the_one_process_run(tmp_path):
    first = _run_two(tmp_path / "two", cluster=True)  # one jax.distributed cluster of 2 processes
    one = run_training(CONFIG, 3, tmp_path / "one", progress=False)
    run_dir = tmp_path / "two" / "td3"
    # Seeds 0, 1 in process 0 and seed 2 in process 1: each process compiles the program for its own
    # batch of seeds, so float rounding may differ from the batch of three (the tolerance of
    # tests/test_reproducibility.py).
    for seed in range(3):
        policy = load_policy(run_dir / f"seed_{seed}")
        for a, b in zip(jax.tree.leaves(one.state.agent.actor), jax.tree.leaves(policy.params)):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a)[seed], rtol=1e-4, atol=1e-6)
    maes = [m["evaluation"]["position"]["mae"]["overall"] for m in one.metrics]
    assert "seed 0:" in first[0] and "seed 1:" in first[0] and "seed 2:" in first[1]
    # process 0 gathers the other's seeds through the cluster and prints every seed
    expected = "all 2 processes: " + ", ".join(f"seed {s} {m:.4f}" for s, m in enumerate(maes))
    assert [line for line in first[0].splitlines() if line.startswith("all 2 processes")] == [expected]
    assert not any(line.startswith("all 2 processes") for line in first[1].splitlines())
    # each process wrote its own checkpoints (in a cluster orbax would by default write from process 0)
    ckpts = run_dir / "checkpoints"
    assert sorted(p.name for p in ckpts.iterdir()) == ["process_0_of_2", "process_1_of_2"]
    assert all(any((ckpts / name).glob("*/state")) for name in ("process_0_of_2", "process_1_of_2"))
    # The same commands again, as independent processes, resume each from its own last checkpoint
    # (nothing compiled), and process 0 reads the other's seeds from the files.
    again = _run_two(tmp_path / "two", cluster=False)
    assert all("compile 0.0 s" in out for out in again)
    assert [line for line in again[0].splitlines() if line.startswith("all 2 processes")] == [expected]


def test_share_is_contiguous_and_complete():
    assert share(range(5), 0, 2) == (0, 1, 2)
    assert share(range(5), 1, 2) == (3, 4)
    assert [x for i in range(3) for x in share(range(7), i, 3)] == list(range(7))
    with pytest.raises(ValueError, match="2 seed"):
        share(range(2), 0, 3)


@pytest.mark.parametrize("index, count, match", [(0, 0, "count"), (2, 2, "index"), (-1, 2, "index")])
def test_bad_shares_are_refused(index, count, match):
    with pytest.raises(ValueError, match=match):
        ProcessShare(index, count)


@pytest.mark.parametrize("flags, message", [
    (["--num-processes", "2", "--process-id", "2"], "--process-id = 2 is invalid: allowed an integer in [0, 1]"),
    (["--num-processes", "0"], "--num-processes = 0 is invalid"),
    (["--num-processes", "3", "--seeds", "2"], "--seeds = 2 cannot be shared by --num-processes = 3"),
    (["--num-processes", "2", "--grid", "actor_lr=1e-4,3e-4"], "--grid with --num-processes > 1"),
    (["--coordinator", "localhost:12355"], "--coordinator needs --num-processes > 1"),
    (["--num-processes", "2", "--coordinator", "localhost"], "--coordinator = 'localhost' is invalid")])
def test_the_command_line_refuses_a_bad_share(flags, message, tmp_path, capsys):
    from experiments import train

    assert train.main(["--algorithm", "td3", "--out", str(tmp_path / "x"), *flags]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err, err
