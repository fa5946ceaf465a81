"""Reproducibility of training runs (uavjax.runner.run_training).

* The same seeds give bit-identical parameters, logs and metrics twice in one process and in a second
  process (which compiles the program afresh).
* Different seeds give different parameters (no dummy key overwrites the seed).
* A seed's result does not depend on its position in the vmapped batch nor on its companions, for
  any batch of >= 2 seeds: bit for bit.
* A single-seed run (a vmapped batch of 1) is *not* bit-identical to the same seed in a batch of 2:
  XLA compiles a different program for a batch axis of size 1 (it is simplified away) and some
  floating-point reductions of the critic update come out in a different order. Measured on this
  configuration: init, behaviour cloning and the first rounds' logs agree exactly; after the first
  chunk about a dozen critic leaves differ by <= 1e-8 (one or two ulp), and the deviation then grows
  as training amplifies it. The test bounds it at rtol 1e-4 / atol 1e-6 for this short run.

The configuration is the one of tests/test_runner.py (so that the suite compiles it once).
"""
from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

from uavjax.runner import run_training

REPO = Path(__file__).resolve().parents[1]

from tiny_run import CONFIG, EPISODE_STEPS, SEEDS, TINY, tiny_expert  # noqa: F401



def digest(result, index: int | None = None) -> str:
    """SHA-256 of the final state (all seeds, or seed ``index``), the logs and the metrics files."""
    h = hashlib.sha256()
    for leaf in jax.tree.leaves(result.state):
        leaf = np.asarray(leaf)
        h.update(np.ascontiguousarray(leaf if index is None else leaf[index]).tobytes())
    h.update(json.dumps(result.logs, sort_keys=True).encode())
    for d in result.seed_dirs:
        metrics = json.loads((d / "metrics.json").read_text())
        metrics.pop("timing_seconds")
        h.update(json.dumps(metrics, sort_keys=True).encode())
        h.update((d / "policy" / "actor.msgpack").read_bytes())
        h.update((d / "train_log.csv").read_bytes())
    return h.hexdigest()


# The second process: started first, so that it compiles while this one does.
CHILD = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    from test_reproducibility import CONFIG, SEEDS, digest, tiny_expert
    from uavjax.runner import run_training
    result = run_training(CONFIG, SEEDS, {out!r}, expert=tiny_expert(), progress=False)
    print("DIGEST", digest(result))
""")


@pytest.fixture(scope="module")
def other_process(tmp_path_factory):
    out = tmp_path_factory.mktemp("child")
    script = CHILD.format(tests=str(Path(__file__).parent), out=str(out))
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    yield proc
    if proc.poll() is None:
        proc.kill()
        proc.wait()


@pytest.fixture(scope="module")
def first(other_process, tmp_path_factory):
    return run_training(CONFIG, SEEDS, tmp_path_factory.mktemp("first"), expert=tiny_expert(),
                        progress=False)


def test_same_seeds_twice_in_one_process(first, tmp_path):
    again = run_training(CONFIG, SEEDS, tmp_path, expert=tiny_expert(), progress=False)
    assert digest(again) == digest(first)
    assert again.metrics[1]["evaluation"] == first.metrics[1]["evaluation"]


def test_same_seeds_in_another_process(first, other_process):
    out, err = other_process.communicate(timeout=600)
    assert other_process.returncode == 0, err[-3000:]
    line = [x for x in out.splitlines() if x.startswith("DIGEST ")]
    assert line and line[-1].split()[1] == digest(first)


def test_different_seeds_differ(first):
    actor = first.state.agent.actor
    critic = first.state.agent.critic
    for tree in (actor, critic):
        assert not all(np.array_equal(x[0], x[1]) for x in jax.tree.leaves(tree))
    assert not np.array_equal(first.state.key[0], first.state.key[1])
    assert first.metrics[0]["evaluation"]["position"] != first.metrics[1]["evaluation"]["position"]
    returns = first.logs["rounds"]["return_mean"]
    assert returns[0] != returns[1]


def test_seed_result_is_independent_of_its_batch_position_and_companions(first, tmp_path):
    """Seed 1 at position 1 of (0, 1) and at position 0 of (1, 7): bit for bit."""
    shifted = run_training(CONFIG, (1, 7), tmp_path, expert=tiny_expert(), progress=False)
    for a, b in zip(jax.tree.leaves(first.state), jax.tree.leaves(shifted.state)):
        assert np.asarray(a)[1].tobytes() == np.asarray(b)[0].tobytes()
    for group in ("rounds", "eval"):
        for field, rows in first.logs[group].items():
            assert json.dumps(rows[1]) == json.dumps(shifted.logs[group][field][0]), field
    assert shifted.metrics[0]["evaluation"] == first.metrics[1]["evaluation"]


def test_single_seed_run_matches_the_vmapped_seed_within_tolerance(first, tmp_path):
    single = run_training(CONFIG, (1,), tmp_path, expert=tiny_expert(), progress=False)
    worst = 0.0
    flat, _ = jax.tree_util.tree_flatten_with_path(first.state)
    for (path, a), b in zip(flat, jax.tree.leaves(single.state)):
        a, b = np.asarray(a)[1], np.asarray(b)[0]
        if np.issubdtype(a.dtype, np.floating):
            np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-6, err_msg=jax.tree_util.keystr(path))
            worst = max(worst, float(np.max(np.abs(a.astype(np.float64) - b), initial=0.0)))
        else:  # keys, counters, replay indices and episode steps are exact
            np.testing.assert_array_equal(b, a, err_msg=jax.tree_util.keystr(path))
    # The start (init + behaviour cloning) agrees to float rounding: exact on some CPUs, on others
    # (this project's 2-core machine, also at the commit that introduced the test) XLA's batch-1
    # program rounds a BC loss in its last digit.
    np.testing.assert_allclose(single.logs["bc_loss"][0], first.logs["bc_loss"][1], rtol=1e-6)
    np.testing.assert_allclose(single.logs["eval"]["position_mae"][0], first.logs["eval"]["position_mae"][1],
                               rtol=1e-5)
    print(f"single-seed vs vmapped max |difference| over float leaves: {worst:.3g}")
