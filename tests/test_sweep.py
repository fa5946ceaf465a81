"""The paper-reproduction sweep end to end on the smoke preset.

One smoke sweep runs once for the module (a subprocess, as a user runs it) into a temporary directory;
the tests then check its outputs, that report.md carries exactly the numbers of metrics.json, that a
rerun does nothing new, the evaluate CLI, and both notebooks (executed with nbclient against the
sweep directory). The subprocesses inherit ``--xla_backend_optimization_level=0`` from ``conftest.py``: the smoke
programs run for well under a second, so XLA's optimisation passes would only cost compile time.
"""
from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ALGORITHMS = ("ddpg", "td3", "td3_lstm", "td3_bc", "td3_lstm_bc")
CONDITIONS = ("exp2_clean", "exp3_disturbed", "exp4_dt0.05")


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _run(args, timeout=1800) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], cwd=REPO, env=_env(), capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sweep") / "smoke"
    t = time.perf_counter()
    proc = _run(["experiments.sweep", "--preset", "smoke", "--out", str(out), "--no-progress"])
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    print(f"smoke sweep: {time.perf_counter() - t:.0f} s")
    return out


def _snapshot(root: Path) -> dict[str, float]:
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()}


# -- outputs --------------------------------------------------------------------------------------
def test_every_output_exists(sweep_dir):
    from uavjax.report import FIGURES

    config = json.loads((sweep_dir / "config.json").read_text())
    assert config["preset"] == "smoke" and config["algorithms"] == list(
        ("td3_lstm_bc", "td3_bc", "td3_lstm", "td3", "ddpg"))
    for alg in ALGORITHMS:
        assert (sweep_dir / alg / "sweep_done.json").exists()
        assert any((sweep_dir / alg / "checkpoints").iterdir())
        for seed in (0, 1):
            seed_dir = sweep_dir / alg / f"seed_{seed}"
            assert (seed_dir / "policy" / "policy.json").exists()
            lines = (seed_dir / "train_log.csv").read_text().splitlines()
            assert len(lines) == 1 + 2  # header + one row per round (8 episodes / 4 envs)
    from uavjax import experts

    dataset = experts.load(sweep_dir / "expert" / "expert.npz")
    assert dataset.num_episodes == 4
    assert dataset.metadata["starts"] == {"rest": 2, "random_offset": 2}
    assert dataset.metadata["sweep_source"] == "pd"
    for cond in CONDITIONS:
        assert (sweep_dir / "eval" / cond / "metrics.json").exists()
        assert (sweep_dir / "eval" / cond / "episodes.npz").exists()
    for name in FIGURES:
        path = sweep_dir / "figures" / name
        assert path.exists() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name

    metrics = json.loads((sweep_dir / "metrics.json").read_text())
    assert set(metrics["conditions"]) == set(CONDITIONS)
    dt05 = metrics["conditions"]["exp4_dt0.05"]["condition"]["env"]
    assert dt05["dt"] == 0.05 and dt05["episode_steps"] == 400
    noisy = metrics["conditions"]["exp3_disturbed"]["condition"]
    assert noisy["env"]["action_noise_std"] == 0.5 and noisy["noise_seeds"] == [0, 1]
    assert noisy["paper_key"] == "disturbance"
    for cond in metrics["conditions"].values():
        rows = cond["rows"]
        assert set(rows) == set(ALGORITHMS) | {"pd_observation", "pd_oracle", "limit"}
        for alg in ALGORITHMS:
            assert len(rows[alg]["per_seed"]) == 2
            for q in ("position", "velocity", "speed_relative_to_stationary_target"):
                for stat in ("mae", "rmse"):
                    assert math.isfinite(rows[alg]["mean"][q][stat]["overall"])
    # The reference rows reproduce docs/task.md §6 on the paper's condition.
    clean = metrics["conditions"]["exp2_clean"]["rows"]
    assert clean["limit"]["mean"]["position"]["mae"]["overall"] == pytest.approx(0.0387, abs=2e-4)
    assert clean["limit"]["mean"]["position"]["rmse"]["overall"] == pytest.approx(0.1757, abs=2e-4)
    assert clean["pd_observation"]["mean"]["position"]["mae"]["overall"] < 0.05
    # The per-algorithm mean is the mean of the seeds.
    per = [m["position"]["mae"]["overall"] for m in clean["td3"]["per_seed"]]
    assert clean["td3"]["mean"]["position"]["mae"]["overall"] == pytest.approx(sum(per) / len(per))


def _float_leaves(obj, out):
    if isinstance(obj, dict):
        for v in obj.values():
            _float_leaves(v, out)
    elif isinstance(obj, list):
        for v in obj:
            _float_leaves(v, out)
    elif isinstance(obj, float):
        out.add(f"{obj:.4f}")
    return out


def test_report_numbers_are_those_of_metrics_json(sweep_dir):
    from uavjax.report import fmt, render_report

    text = (sweep_dir / "report.md").read_text()
    metrics = json.loads((sweep_dir / "metrics.json").read_text())
    assert render_report(metrics) == text
    for title in ("Table 2.", "Table 3.", "Table 3(b)", "Table 4.", "Table 5.", "Table 6.", "Table 6(b)",
                  "Table 7.", "Table 7(b)", "Table E4(a)", "Table E4(b)"):
        assert title in text, title
    # Every 4-decimal number of the report is a value of metrics.json under the one rounding rule.
    known = _float_leaves(metrics, set())
    numbers = re.findall(r"(?<![\d.])-?\d+\.\d{4}(?![\d])", text)
    assert numbers
    assert not [n for n in numbers if n not in known]
    # Table 2, overall MAE row: our cells, in the paper's column order, then the paper's row.
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("**Table 2.**"))
    row = next(line for line in lines[start:] if line.startswith("| Overall | MAE | ours |"))
    cells = [c.strip() for c in row.strip("|").split("|")][3:]
    rows = metrics["conditions"]["exp2_clean"]["rows"]
    order = ("td3_lstm_bc", "td3_bc", "td3_lstm", "td3", "ddpg")
    expected = [f"{fmt(rows[a]['mean']['position']['mae']['overall'])} ± "
                f"{fmt(rows[a]['std']['position']['mae']['overall'])}" for a in order]
    expected += [fmt(rows[r]["mean"]["position"]["mae"]["overall"])
                 for r in ("pd_observation", "pd_oracle", "limit")]
    assert cells == expected
    paper_row = lines[lines.index(row) + 1]
    assert [c.strip() for c in paper_row.strip("|").split("|")][3:8] == [
        "0.0503", "0.0756", "0.0777", "0.1093", "0.6571"]
    # The paper's velocity figures sit beside the speed relative to a stationary target only.
    t3 = text.split("**Table 3.**")[1].split("**Table 3(b)**")[0]
    t3b = text.split("**Table 3(b)**")[1].split("![")[0]
    assert "| paper |" not in t3 and "0.5216" not in t3
    assert "| paper |" in t3b and "0.5216" in t3b


def test_rerun_does_nothing_new(sweep_dir):
    before = _snapshot(sweep_dir)
    proc = _run(["experiments.sweep", "--preset", "smoke", "--out", str(sweep_dir), "--no-progress"])
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    stage_lines = [line for line in proc.stdout.splitlines() if line.startswith("[sweep ")]
    assert len(stage_lines) == 11  # 5 trainings, the expert, 3 evaluations, metrics + figures, report
    assert all("done already" in line for line in stage_lines if "evaluate:" not in line), stage_lines
    assert proc.stdout.count("evaluated already") == 3
    assert _snapshot(sweep_dir) == before  # not a file written or touched
    assert "compile" not in proc.stderr  # the runner was never called


def test_another_configuration_in_the_same_directory_is_refused(sweep_dir, capsys):
    from experiments import sweep

    code = sweep.main(["--preset", "smoke", "--out", str(sweep_dir), "--seeds", "1", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2
    assert "another configuration" in err and "seeds" in err


def _table_rows(section: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip().strip("|").split("|")]
            for line in section.splitlines() if line.startswith("| ") and not line.startswith("| ---")]


def test_studies_run_after_the_paper_and_become_report_sections(sweep_dir, tmp_path, monkeypatch, capsys):
    """``--studies general_tracker ablation`` on a copy of the smoke sweep (its paper stages are done
    already): each study runs at the smoke preset's tiny size into DIR/<study>/, report.md gains one
    section per study whose numbers are those of the study's JSON, a rerun skips them and touches
    nothing, and other study arguments in the same directory are refused."""
    import dataclasses
    import shutil

    import numpy as np

    from experiments import sweep
    from experiments.studies import ablation, args_from_dict, general_tracker
    from uavjax.report import render_report

    out = tmp_path / "smoke"
    shutil.copytree(sweep_dir, out)
    args = ["experiments.sweep", "--preset", "smoke", "--out", str(out), "--no-progress",
            "--studies", "general_tracker", "ablation"]
    t = time.perf_counter()
    proc = _run(args)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    print(f"studies: {time.perf_counter() - t:.0f} s")
    stage_lines = [line for line in proc.stdout.splitlines() if line.startswith("[sweep ")]
    assert len(stage_lines) == 13
    assert all("done already" in line for line in stage_lines[:10] if "evaluate:" not in line)
    assert "study general_tracker" in stage_lines[10] and "study ablation" in stage_lines[11]

    gt = json.loads((out / "general_tracker" / "general_tracker.json").read_text())
    ab = json.loads((out / "ablation" / "ablation.json").read_text())
    assert (out / "general_tracker" / "general_tracker.md").read_text() == general_tracker.render(gt)
    ab_args = args_from_dict(ablation.Args, ab["args"])
    assert ab_args.seeds == 2 and ab_args.episodes == 8 and ab_args.experts == ("pd",)
    assert (out / "ablation" / "ablation.md").read_text() == ablation.markdown(ab, ab_args) + "\n"
    for name in ("general_tracker", "ablation"):
        marker = json.loads((out / name / "sweep_study.json").read_text())
        assert marker["done"] and marker["args"] == sweep.make_plan(sweep.Options(
            preset="smoke", studies=(name,))).studies[name]

    # report.md: the paper's report unchanged, then one section per study, rendered from their JSON.
    text = (out / "report.md").read_text()
    metrics = json.loads((out / "metrics.json").read_text())
    assert text.startswith(render_report(metrics))
    assert text == render_report(metrics, [general_tracker.section(gt), ablation.section(ab)])
    gt_title = "## Extra study: a general tracker"
    ab_title = "## Extra study: does the online phase improve on its expert?"
    assert text.count(gt_title) == 1 and text.count(ab_title) == 1
    gt_section = text.split(gt_title)[1].split(ab_title)[0]
    ab_section = text.split(ab_title)[1]

    # General tracker: one row per evaluated reference, every cell the JSON's line.
    rows = _table_rows(gt_section)[1:]
    assert [r[0] for r in rows] == ["spiral/test", "spiral/default"]
    assert [r[0] for r in rows] == [line["reference"] for line in gt["lines"]]
    for row, line in zip(rows, gt["lines"]):
        assert len(line["policy_per_seed"]) == 2
        assert row[2] == f"{line['policy_mean']:.5f} ± {line['policy_std']:.5f}"
        assert row[3] == f"{line['pd_observation']:.5f}" and row[4] == f"{line['ratio']:.2f}"
        assert row[5] == ("yes" if line["passes"] else "**no**")
        assert row[6] == f"{line['pd_oracle']:.5f}" and row[7] == f"{line['limit']:.5f}"
        assert line["policy_mean"] == pytest.approx(float(np.mean(line["policy_per_seed"])))
    assert ("met" if gt["accepted"] else "NOT met") in gt_section.split("Acceptance")[1]

    # Ablation: the expert rows, every method's mean ± std over the per-seed figures, the limit.
    rows = {(r[0], r[1]): r[2:] for r in _table_rows(ab_section)[1:]}
    conditions = list(ablation.CONDITIONS)
    for key, label in (("expert", "expert itself (gains for each condition's dt)"),
                       ("expert_as_cloned", "expert as cloned (dt 0.1 gains)")):
        assert rows[("pd", label)][:3] == [f"{ab['pd'][key][c]:.4f}" for c in conditions]
    for method in sweep.PRESETS["smoke"].study_sizes["ablation"]["methods"]:
        per_seed = ab["pd"][method]
        assert rows[("pd", method)][:4] == [f"{np.mean(per_seed[c]):.4f} ± {np.std(per_seed[c]):.4f}"
                                            for c in conditions] + [f"{max(per_seed['clean']):.4f}"]
        assert all(len(per_seed[c]) == 2 for c in conditions)
    assert rows[("—", "optimal-control limit")][0] == f"{ab['limit_clean']:.4f}"

    # Rerun: both studies and the report skipped, not a file written or touched.
    before = _snapshot(out)
    proc = _run(args)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    stage_lines = [line for line in proc.stdout.splitlines() if line.startswith("[sweep ")]
    assert len(stage_lines) == 13
    assert all("done already" in line for line in stage_lines if "evaluate:" not in line), stage_lines
    assert _snapshot(out) == before

    # Other arguments of a study in the same directory: refused before anything runs.
    smoke = sweep.PRESETS["smoke"]
    sizes = {**smoke.study_sizes, "general_tracker": {**smoke.study_sizes["general_tracker"], "seeds": 1}}
    monkeypatch.setitem(sweep.PRESETS, "smoke", dataclasses.replace(smoke, study_sizes=sizes))
    capsys.readouterr()
    assert sweep.main(args[1:]) == 2
    err = capsys.readouterr().err
    assert "another configuration of the general_tracker study" in err and "seeds" in err
    assert _snapshot(out) == before


def test_evaluate_cli_any_condition(sweep_dir):
    proc = _run(["experiments.evaluate", "--run", str(sweep_dir), "--env.dt", "0.05", "--env.action-noise-std",
                 "0.5", "--noise-seeds", "2", "--algorithms", "td3", "--no-figures"])
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    out = sweep_dir / "eval" / "spiral_dt0.05_noise0.5"
    result = json.loads((out / "metrics.json").read_text())
    env = result["condition"]["env"]
    assert env["dt"] == 0.05 and env["episode_steps"] == 400 and env["action_noise_std"] == 0.5
    assert result["condition"]["noise_seeds"] == [0, 1]
    assert set(result["rows"]) == {"td3", "pd_observation", "pd_oracle", "limit"}
    tables = (out / "tables.md").read_text()
    assert "Position error" in tables and tables in proc.stdout


def test_evaluate_cli_bad_arguments(sweep_dir, tmp_path, capsys):
    from experiments import evaluate

    assert evaluate.main(["--run", str(sweep_dir), "--env.action-noise-std", "0.5", "--noise-seeds", "0"]) == 2
    assert "--noise-seeds" in capsys.readouterr().err
    assert evaluate.main(["--run", str(tmp_path)]) == 2
    assert "no trained policies" in capsys.readouterr().err


def _execute(notebook: Path, env: dict[str, str]) -> None:
    import nbclient
    import nbformat

    nb = nbformat.read(notebook, as_version=4)
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        nbclient.NotebookClient(nb, timeout=1800, kernel_name="python3",
                                resources={"metadata": {"path": str(REPO)}}).execute()
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors


def test_paper_figures_notebook(sweep_dir):
    _execute(REPO / "notebooks" / "paper_figures.ipynb",
             {"UAVJAX_SWEEP_DIR": str(sweep_dir), "XLA_FLAGS": _env().get("XLA_FLAGS", "")})


def test_quickstart_notebook(tmp_path):
    _execute(REPO / "notebooks" / "quickstart.ipynb",
             {"UAVJAX_NOTEBOOK_SMOKE": "1", "UAVJAX_QUICKSTART_OUT": str(tmp_path / "quickstart"),
              "XLA_FLAGS": _env().get("XLA_FLAGS", "")})
    assert (tmp_path / "quickstart" / "td3_bc" / "seed_0" / "policy" / "policy.json").exists()


# -- the plan (no training) -----------------------------------------------------------------------
def test_presets_and_overrides():
    from experiments.flags import TrainFlags
    from experiments.sweep import Options, make_plan

    quick = make_plan(Options())
    assert quick.preset == "quick" and quick.out == Path("runs/quick") and len(quick.seeds) == 4
    assert quick.algorithms == ("td3_lstm_bc", "td3_bc", "td3_lstm", "td3", "ddpg")
    assert quick.expert["spec"] == "pd"
    assert quick.studies == {} and make_plan(Options(preset="smoke")).studies == {}
    paper = make_plan(Options(preset="protocol"))
    assert paper.expert["spec"] == "trained"
    assert list(paper.studies) == ["general_tracker", "ablation", "learner", "quadrotor"]  # at the studies' own sizes
    assert paper.studies["ablation"]["seeds"] == 4 and paper.studies["general_tracker"]["bc_steps"] == 60000
    assert make_plan(Options(preset="protocol", studies=())).studies == {}
    assert list(make_plan(Options(studies=("ablation", "general_tracker", "ablation"))).studies) == [
        "ablation", "general_tracker"]
    for config in paper.configs.values():
        assert config.episodes == 1000 and config.rounds * config.num_envs == 1000
        assert config.rounds % config.chunk_rounds == 0
        assert config.env.dt == 0.1 and config.env.episode_steps == 200
    plan = make_plan(Options(algorithms=("td3", "td3_lstm_bc"), seeds=2, episodes=300,
                             out=Path("runs/x"), expert="trained",
                             train=TrainFlags(batch_size=128)))
    assert plan.algorithms == ("td3_lstm_bc", "td3")
    assert plan.trained == ("td3", "td3_lstm", "td3_lstm_bc")  # td3_lstm: the expert's source
    assert any("not a multiple" in n for n in plan.notes)
    for config in plan.configs.values():
        assert config.episodes == 320 and config.batch_size == 128
        assert config.rounds % config.chunk_rounds == 0
    assert plan.seeds == (0, 1) and plan.out == Path("runs/x")


def test_unusable_out_dir_is_refused_before_anything_runs(tmp_path, capsys):
    from experiments import sweep

    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    for out, says in ((a_file, "is not a directory"), (a_file / "run", "is a file")):
        assert sweep.main(["--preset", "smoke", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "--out" in err and says in err, err
    assert not any(p.name != "a_file" for p in tmp_path.iterdir())


def test_cli_help_and_bad_arguments(capsys):
    from experiments import evaluate, sweep

    with pytest.raises(SystemExit) as e:
        sweep.main(["--help"])
    out = capsys.readouterr().out
    assert e.value.code == 0 and "--preset" in out and "--batch-size" in out and "--env.dt" in out
    assert sweep.main(["--preset", "smoke", "--seeds", "0", "--out", "/nonexistent/x"]) == 2
    assert "--seeds" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        evaluate.main(["--help"])
    out = capsys.readouterr().out
    assert e.value.code == 0 and "--env.action-noise-std" in out and "--env.trajectory" in out


def test_trained_expert_policies_best_one_best_all():
    """``--expert-policies``: the one best policy of TD3 and TD3-LSTM (the default), the best of
    each, or every seed, by training-task position MAE."""
    from experiments.sweep import Options
    from experiments.sweep_plan import make_plan
    from experiments.sweep_stages import expert_policies

    plan = make_plan(Options(preset="quick", expert="trained"))
    assert plan.expert["policies"] == "best_one" and plan.seeds == (0, 1, 2, 3)
    markers = {"td3": {"train_task_position_mae": [0.044, 0.043, 0.047, 0.0427]},
               "td3_lstm": {"train_task_position_mae": [0.051, 0.049, 0.054, 0.073]}}
    assert expert_policies(plan, markers, "best_one") == [("td3", 3)]
    assert expert_policies(plan, markers, "best") == [("td3", 3), ("td3_lstm", 1)]
    assert len(expert_policies(plan, markers, "all")) == 8
    markers["td3_lstm"]["train_task_position_mae"][2] = 0.041
    assert expert_policies(plan, markers, "best_one") == [("td3_lstm", 2)]


def test_sweep_grid_trains_every_point_and_reports_the_best(tmp_path):
    """``--grid`` on a one-algorithm smoke sweep: every point's seeds trained, the ranking written, the
    best point (recomputed here from each point's metrics.json) copied to ``td3/seed_<i>`` and used."""
    out = tmp_path / "grid"
    proc = _run(["experiments.sweep", "--preset", "smoke", "--out", str(out), "--no-progress",
                 "--algorithms", "td3", "--grid", "actor_lr=1e-4,3e-3", "--no-figures"])
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    marker = json.loads((out / "td3" / "sweep_done.json").read_text())
    run_ids = sorted(marker["grid"]["ranked_mean_position_mae"])
    assert len(run_ids) == 2 and (out / "td3" / "grid_ranking.md").exists()
    means = {}
    for run_id in run_ids:
        maes = [json.loads((out / "td3" / run_id / f"seed_{s}" / "metrics.json").read_text())
                ["evaluation"]["position"]["mae"]["overall"] for s in (0, 1)]
        means[run_id] = sum(maes) / 2
    best = min(means, key=means.get)
    assert marker["grid"]["best_run_id"] == best
    for s in (0, 1):
        adopted = out / "td3" / f"seed_{s}" / "policy" / "actor.msgpack"
        assert adopted.read_bytes() == (out / "td3" / best / f"seed_{s}" / "policy" / "actor.msgpack").read_bytes()
    assert marker["train_task_position_mae"] == pytest.approx(
        [json.loads((out / "td3" / best / f"seed_{s}" / "metrics.json").read_text())
         ["evaluation"]["position"]["mae"]["overall"] for s in (0, 1)])
    assert (out / "report.md").exists()
    assert json.loads((out / "config.json").read_text())["grid"]
    bad = _run(["experiments.sweep", "--preset", "smoke", "--out", str(tmp_path / "bad"),
                "--algorithms", "td3", "--grid", "num_envs=4,8"])
    assert bad.returncode == 2 and "--grid" in bad.stderr
