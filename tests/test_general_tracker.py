"""experiments.general_tracker's acceptance table on a hand-made matrix result, and ``--evaluate-only``
refusing to run without the saved policies (no training here; the training itself is the README's
reproducible command)."""
from __future__ import annotations

from experiments import general_tracker, matrix


def _cell(values):
    return {"position_mae": matrix._cell(__import__("numpy").asarray(values))}


def test_acceptance_ratios_held_out_flags_and_table():
    refs = matrix.references(["spiral/default", "random_smooth/default", "helix/test"])
    result = {"references": [{"name": n, "family": f, "params": p} for n, f, p in refs],
              "cells": {"td3_lstm_bc": {}, "pd_observation": {}, "pd_oracle": {}, "limit": {}}}
    policy = {"spiral/default": [0.05, 0.07], "random_smooth/default": [0.08, 0.08],
              "helix/test": [0.04, 0.04]}
    for name, _, _ in refs:
        result["cells"]["td3_lstm_bc"][name] = {"none": _cell(policy[name])}
        result["cells"]["pd_observation"][name] = {"none": _cell([0.04])}
        result["cells"]["pd_oracle"][name] = {"none": _cell([0.039])}
        result["cells"]["limit"][name] = {"none": _cell([0.038])}
    lines = {line["reference"]: line for line in general_tracker.acceptance(result)}
    assert lines["spiral/default"]["held_out"] and lines["helix/test"]["held_out"]
    assert not lines["random_smooth/default"]["held_out"]            # seed 0 is a training seed
    assert lines["helix/test"]["set"] == "test" and lines["spiral/default"]["set"] == "default"
    assert abs(lines["spiral/default"]["ratio"] - 1.5) < 1e-12 and lines["spiral/default"]["passes"]
    assert not lines["random_smooth/default"]["passes"] and lines["helix/test"]["passes"]
    text = general_tracker.table(list(lines.values()), seeds=2)
    assert "| spiral/default | yes | 0.06000 ± 0.01414 | 0.04000 | 1.50 | yes | 0.03900 | 0.03800 |" in text
    assert "**no**" in text


def test_evaluate_only_needs_the_saved_policies(tmp_path, capsys):
    # Nothing saved: it stops before any expert collection, training or evaluation.
    assert general_tracker.main(["--out", str(tmp_path), "--evaluate-only"]) == 2
    assert "expected saved policies ['seed_0', 'seed_1'], found []" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())
