"""experiments.matrix on a tiny run directory of untrained policies (saved with save_policy): the
Markdown and CSV outputs, mean ± std over seeds, agreement with a direct evaluation of each seed on
the plain reference family, the noise-free limit row, and the CLI's errors."""
from __future__ import annotations

import csv

import jax
import numpy as np
import pytest

from experiments import matrix
from uavjax import control, suite
from uavjax.agents.td3 import make_agent
from uavjax.envs import EnvConfig
from uavjax.limit import optimal_control_limit
from uavjax.policy import load_policy, save_policy
from uavjax import presets

STEPS = 20
REFS = ["spiral/default", "waypoints/test"]
DISTS = ["none", "action_noise"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    config = presets.load(algorithm="td3", env=EnvConfig(episode_steps=STEPS), actor_hidden=(8,),
                         critic_hidden=(8,))
    agent = make_agent(config)
    for seed in (0, 1):
        actor = agent.init(jax.random.PRNGKey(seed)).actor
        save_policy(out / "td3" / f"seed_{seed}" / "policy", config, actor, metadata={"seed": seed})
    return out


@pytest.fixture(scope="module")
def result(run_dir):
    rc = matrix.main(["--run", str(run_dir), "--references", *REFS, "--disturbances", *DISTS,
                      "--noise-seeds", "2", "--pd-modes", "observation"])
    assert rc == 0
    return run_dir / "eval" / "matrix"


def test_outputs_hold_every_cell(result):
    md = (result / "matrix.md").read_text()
    assert "### Position MAE (overall, m)" in md and "### Position RMSE (overall, m)" in md
    assert "noise-free" in md and "action noise σ 0.5" in md
    lines = [l for l in md.splitlines() if l.startswith("| spiral/default") or l.startswith("| waypoints")]
    assert len(lines) == 2 * len(REFS) * 3                      # 2 tables × refs × (TD3, PD, limit)
    td3 = [l for l in lines if "| TD3 |" in l]
    assert all(l.count("±") == len(DISTS) for l in td3)         # two seeds: mean ± std
    rows = list(csv.DictReader(open(result / "matrix.csv")))
    assert len(rows) == 3 * len(REFS) * len(DISTS)
    assert {r["row"] for r in rows} == {"td3", "pd_observation", "limit"}
    td3_rows = [r for r in rows if r["row"] == "td3"]
    for r in td3_rows:
        per_seed = [float(v) for v in r["position_mae_per_seed"].split()]
        assert r["n_seeds"] == "2" and len(per_seed) == 2
        assert float(r["position_mae_mean"]) == pytest.approx(np.mean(per_seed))
        assert float(r["position_mae_std"]) == pytest.approx(np.std(per_seed, ddof=1))
    limit = [r for r in rows if r["row"] == "limit" and r["reference"] == "spiral/default"]
    assert len({r["position_mae_mean"] for r in limit}) == 1    # the same in every column


def test_cells_agree_with_direct_evaluations(run_dir, result):
    import json

    data = json.loads((result / "matrix.json").read_text())
    cells = data["cells"]
    env = EnvConfig(episode_steps=STEPS)
    # Seed 1 of TD3 on the plain spiral, no disturbance (the matrix runs it through the mixture family).
    policy = load_policy(run_dir / "td3" / "seed_1" / "policy")
    direct = control.evaluate_policy(env, *policy.functional())
    got = cells["td3"]["spiral/default"]["none"]["position_mae"]["per_seed"][1]
    assert got == pytest.approx(direct["position"]["mae"]["overall"], rel=1e-5)
    # The limit row is the optimal-control limit of the plain reference.
    held = dict(suite.references(["waypoints/test"])[0][2])
    task = env.replace(trajectory="waypoints", trajectory_params=tuple(held.items()))
    l1 = optimal_control_limit(task, objective="l1").metrics["position"]["mae"]["overall"]
    assert cells["limit"]["waypoints/test"]["action_noise"]["position_mae"]["mean"] == pytest.approx(l1)
    # Under action noise the figures differ from the undisturbed ones; PD beats an untrained actor.
    pd = cells["pd_observation"]["spiral/default"]
    assert pd["action_noise"]["position_mae"]["mean"] != pd["none"]["position_mae"]["mean"]
    assert pd["none"]["position_mae"]["mean"] < cells["td3"]["spiral/default"]["none"]["position_mae"]["mean"]


def test_cli_errors(tmp_path):
    from experiments import evaluate

    assert matrix.main(["--run", str(tmp_path / "missing")]) == 2
    assert evaluate.main(["--matrix", "--run", str(tmp_path / "missing")]) == 2   # the hook
    assert matrix.main(["--run", str(tmp_path)]) == 2                    # no policies
    with pytest.raises(ValueError, match="unknown reference"):
        suite.references(["spiral/nope"])
