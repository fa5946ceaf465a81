"""Hyperparameter grids (uavjax.grid, uavjax.grid_report, ``experiments.train --grid``): every point
× seed is one run of the one compiled program, and each equals a single run of its point's config.

Compile budget: the grid is 2 points × 1 seed, a run axis of 2 over tests/tiny_run.py's config, which
is the program test_runner.py compiles (2 seeds): in one session it is compiled once for both files.
The only other compile is the independent single run of the second point's config.
"""
from __future__ import annotations

import contextlib
import io
import json

import jax
import numpy as np
import pytest

from tiny_run import tiny_flags, CONFIG, SEEDS, TINY, tiny_expert
from uavjax import experts, load_policy
from uavjax.checkpoint import ConfigMismatchError
from uavjax.errors import ConfigError
from uavjax.grid import GRIDDABLE, Grid
from uavjax.grid_report import PLOT, RANKING_JSON, RANKING_MD, final_mae, run_grid
from uavjax.runner import run_training

EXPERT = tiny_expert()
LRS = (CONFIG.actor_lr, 3e-4)  # the first point is the base config itself
GRID = {"actor_lr": LRS}
GRID_SEEDS = (0,)


@pytest.fixture(scope="module")
def grid_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("grid")
    return run_grid(CONFIG, GRID, GRID_SEEDS, out, expert=EXPERT, progress=False), out


def test_points_equal_single_runs(grid_run, tmp_path):
    result = grid_run[0].training
    assert result.complete and len(result.metrics) == 2
    assert [d.relative_to(result.run_dir).as_posix() for d in result.seed_dirs] == \
        ["actor_lr=0.0001/seed_0", "actor_lr=0.0003/seed_0"]
    grid_actor = jax.tree.map(np.asarray, result.state.agent.actor)
    for p, lr in enumerate(LRS):
        # independent runs of each point's config (2 seeds: the base config's is test_runner's program)
        single = run_training(CONFIG.replace(actor_lr=lr), SEEDS, tmp_path / f"single{p}",
                              expert=EXPERT, progress=False)
        for a, b in zip(jax.tree.leaves(single.state.agent.actor), jax.tree.leaves(grid_actor)):
            np.testing.assert_allclose(np.asarray(a)[0], b[p], rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(single.logs["eval"]["position_mae"][0],
                                   result.logs["eval"]["position_mae"][p], rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(single.logs["rounds"]["actor_loss"][0],
                                   result.logs["rounds"]["actor_loss"][p], rtol=1e-4, atol=1e-6)
    # and the points did train differently
    assert not all(np.allclose(leaf[0], leaf[1], rtol=1e-4, atol=1e-6) for leaf in jax.tree.leaves(grid_actor))


def test_policies_load_with_their_point(grid_run):
    result = grid_run[0].training
    for lr, seed_dir in zip(LRS, result.seed_dirs):
        policy = load_policy(seed_dir / "policy")
        assert policy.config == CONFIG.replace(actor_lr=lr)
        assert policy.metadata["grid"] == {"actor_lr": lr} and policy.metadata["seed"] == 0
        assert json.loads((seed_dir / "metrics.json").read_text())["grid"] == {"actor_lr": lr}


def test_ranking_table_and_plot(grid_run):
    ranked, _ = grid_run
    run_dir = ranked.training.run_dir
    maes = {d.parent.name: final_mae(json.loads((d / "metrics.json").read_text()))
            for d in ranked.training.seed_dirs}  # read back independently; one seed per point
    table = json.loads((run_dir / RANKING_JSON).read_text())
    assert [r["run_id"] for r in table["rows"]] == sorted(maes, key=maes.get)
    for row in table["rows"]:
        assert row["position_mae_mean"] == pytest.approx(maes[row["run_id"]])
        assert row["position_mae_worst"] == pytest.approx(maes[row["run_id"]])
    md = (run_dir / RANKING_MD).read_text().splitlines()
    first = [line for line in md if line.startswith("| 1 |")]
    assert first and f"{table['rows'][0]['values']['actor_lr']:g}" in first[0]
    assert (run_dir / PLOT).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_resume_needs_the_same_grid(grid_run):
    _, out = grid_run
    with pytest.raises(ConfigMismatchError) as e:  # refused before anything is compiled
        run_training(CONFIG, GRID_SEEDS, out, expert=EXPERT, progress=False,
                     grid={"actor_lr": (1e-4, 2e-4)})
    assert e.value.fields == ("grid",) and "grid" in str(e.value)
    with pytest.raises(ConfigMismatchError):
        run_training(CONFIG, GRID_SEEDS, out, expert=EXPERT, progress=False)  # no grid at all
    # the same grid resumes the finished run: outputs rewritten, nothing trained or compiled
    again = run_training(CONFIG, GRID_SEEDS, out, expert=EXPERT, progress=False, grid=GRID)
    assert again.resumed_from == CONFIG.num_chunks and again.compile_seconds == 0.0
    assert [m["training"]["final_eval"] for m in again.metrics] == \
        [m["training"]["final_eval"] for m in grid_run[0].training.metrics]
    # overwriting with another grid (the same program: 2 runs) leaves no trace of the old points
    other = run_grid(CONFIG, {"actor_lr": (1e-4, 2e-4)}, GRID_SEEDS, out, expert=EXPERT, progress=False,
                     overwrite=True)
    run_dir = other.training.run_dir
    assert sorted(p.name for p in run_dir.iterdir() if p.is_dir()) == \
        ["actor_lr=0.0001", "actor_lr=0.0002", "checkpoints", "tb"]
    assert sorted(p.name for p in (run_dir / "tb").iterdir()) == ["actor_lr=0.0001", "actor_lr=0.0002"]
    assert {r["run_id"] for r in json.loads((run_dir / RANKING_JSON).read_text())["rows"]} == \
        {"actor_lr=0.0001", "actor_lr=0.0002"}


def test_refusals():
    with pytest.raises(ConfigError, match="batch_size.*allowed the Hyperparams fields actor_lr, critic_lr"):
        Grid.parse(["batch_size=16,32"])
    assert set(GRIDDABLE) == {"actor_lr", "critic_lr", "bc_lr", "gamma", "tau", "exploration_noise",
                              "exploration_noise_min", "target_noise", "target_noise_clip",
                              "bc_weight", "td3bc_alpha"}
    for bad in ("actor_lr", "actor_lr=", "actor_lr=1e-4,abc", "=1e-4"):
        with pytest.raises(ConfigError, match="FIELD=V1,V2"):
            Grid.parse([bad])
    with pytest.raises(ConfigError, match="twice"):
        Grid.parse(["gamma=0.9", "gamma=0.99"])
    with pytest.raises(ConfigError, match="repeats"):
        Grid.parse(["gamma=0.9,0.9"])
    with pytest.raises(ConfigError, match=r"TrainConfig\.actor_lr = 2\.0 is invalid"):
        Grid.parse(["actor_lr=1e-4,2"]).configs(CONFIG)
    # the tiny config explores with one constant std; a point with exploration_noise_min <
    # exploration_noise would be another program
    with pytest.raises(ConfigError, match="per-env noise"):
        Grid({"exploration_noise": (CONFIG.exploration_noise, 1.0)}).configs(CONFIG)
    ddpg = CONFIG.replace(algorithm="ddpg")
    with pytest.raises(ConfigError, match="train identically"):  # DDPG has no target smoothing
        Grid({"target_noise": (0.1, 0.2)}).configs(ddpg)
    points = Grid.parse(["actor_lr=1e-4,3e-4", "gamma=0.95,0.99"])
    assert points.run_ids == ["actor_lr=0.0001,gamma=0.95", "actor_lr=0.0001,gamma=0.99",
                              "actor_lr=0.0003,gamma=0.95", "actor_lr=0.0003,gamma=0.99"]


def test_command_line(grid_run, tmp_path):
    from experiments.train import Options, build_config, main

    expert_path = tmp_path / "expert.npz"
    experts.save(EXPERT, expert_path)
    flags = tiny_flags(CONFIG.env.episode_steps)
    argv = ["--out", str(tmp_path / "cli"), "--seeds", "1", "--expert", str(expert_path),
            "--grid", "actor_lr=1e-4,3e-4", "--no-progress", *flags]
    import tyro

    assert build_config(tyro.cli(Options, args=argv)) == CONFIG  # the grid fixture's program
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(argv) == 0
    assert "best of 2 grid points" in out.getvalue()
    run_dir = tmp_path / "cli" / "td3_bc"
    assert sorted(p.parent.name for p in run_dir.glob("*/seed_0")) == ["actor_lr=0.0001", "actor_lr=0.0003"]
    assert (run_dir / RANKING_MD).is_file()
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["--out", str(tmp_path / "bad"), "--grid", "batch_size=8,16", *flags]) == 2
    assert err.getvalue().startswith("error: grid field 'batch_size' cannot be gridded")
