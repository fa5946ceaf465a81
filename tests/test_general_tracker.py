"""The general-tracker study's acceptance table on a hand-made matrix result, and ``--evaluate-only``
refusing to run without the saved policies (no training here; the training itself is docs/studies.md's
reproducible command)."""
from __future__ import annotations

from experiments.studies import args_dict, general_tracker
from uavjax import suite
from uavjax.suite.matrix import cell


def _cell(values):
    return {"position_mae": cell(values)}


def test_acceptance_ratios_held_out_flags_and_table():
    refs = suite.references(["spiral/default", "random_smooth/default", "helix/test"])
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


def test_unknown_reference_is_refused_before_anything_runs(tmp_path, capsys):
    assert general_tracker.main(["--out", str(tmp_path), "--references", "spiral/test", "nope/test"]) == 2
    assert "--references: unknown ['nope/test']" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_render_is_the_markdown_of_the_json():
    # The sweep's report section and general_tracker.md are both rendered from general_tracker.json.
    line = {"reference": "helix/test", "family": "helix", "params": {}, "set": "test", "held_out": True,
            "policy_mean": 0.04, "policy_std": 0.001, "policy_per_seed": [0.039, 0.041],
            "pd_observation": 0.035, "pd_oracle": 0.034, "limit": 0.033, "ratio": 0.04 / 0.035,
            "passes": True}
    args = args_dict(general_tracker.Args(seeds=2))
    data = {"args": args, "timing_seconds": {"compile": 35.2, "run": 776.4}, "this_call": "this call 812 s",
            "acceptance_set": "test", "lines": [line], "accepted": True}
    text = general_tracker.render(data)
    assert text == general_tracker.summary(data) + "\n\n" + general_tracker.results(data)
    assert text.startswith("General tracker: TD3-LSTM-BC (LSTM 64, head (128, 128)), 2 seed(s), 60000 BC "
                           "updates (batch 256, lr 0.0003) on 512 PD-expert episodes")
    assert "compile 35 s, run 776 s (this call 812 s)" in text
    assert "| helix/test | yes | 0.04000 ± 0.00100 | 0.03500 | 1.14 | yes | 0.03400 | 0.03300 |" in text
    assert text.endswith("reference): met\n")
