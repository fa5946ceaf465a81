"""The seeds split over two XLA CPU devices give the one-device run's numbers (BC pre-training and
online chunks), in a subprocess that has two devices (``--xla_force_host_platform_device_count``)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np

from tiny_run import CONFIG, SEEDS, tiny_expert
from uavjax.runner import run_training

REPO = Path(__file__).resolve().parents[1]
SCRIPT = """
import json, sys
import jax, numpy as np
sys.path.insert(0, {tests!r})
from tiny_run import CONFIG, SEEDS, tiny_expert
from uavjax.runner import run_training, program_entry
assert jax.local_device_count() == 2
r = run_training(CONFIG, SEEDS, {out!r}, expert=tiny_expert(), progress=False)
assert program_entry(CONFIG, len(SEEDS), r.state.expert).num_devices == 2
leaves = [np.asarray(x).tolist() for x in jax.tree.leaves(r.state.agent.actor)]
print(json.dumps({{"actor": leaves, "eval": r.logs["eval"]["position_mae"]}}))
"""


def test_two_devices_match_one(tmp_path):
    env = dict(os.environ, XLA_FLAGS=(os.environ.get("XLA_FLAGS", "")
                                      + " --xla_force_host_platform_device_count=2").strip())
    code = SCRIPT.format(tests=str(REPO / "tests"), out=str(tmp_path / "two"))
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    two = json.loads(proc.stdout.strip().splitlines()[-1])
    one = run_training(CONFIG, SEEDS, tmp_path / "one", expert=tiny_expert(), progress=False)
    # Each device compiles the program for its share of the seeds, so float rounding may differ
    # (as for a vmapped batch of 1, tests/test_reproducibility.py): equal to that tolerance.
    for a, b in zip(jax.tree.leaves(one.state.agent.actor), two["actor"]):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(one.logs["eval"]["position_mae"], two["eval"], rtol=1e-4, atol=1e-6)


def test_devices_flag_is_read_before_parsing():
    from experiments.cli import host_devices_flag

    cores = os.cpu_count() or 1
    assert host_devices_flag(["--algorithm", "td3", "--devices", "3"]) == \
        "--xla_force_host_platform_device_count=3"
    assert host_devices_flag(["--devices=5"]).endswith("=5")
    # not a count: left to the command line's own check (an error naming --devices)
    assert host_devices_flag(["--devices", "0"]).endswith(f"={cores}")
    assert host_devices_flag([]).endswith(f"={cores}")
