"""The evaluation matrix (:func:`uavjax.suite.evaluate_matrix`) as Markdown tables and as CSV."""
from __future__ import annotations

import csv
import io
import math
from typing import Sequence

from uavjax.suite.matrix import FIGURES

TITLES = {"position_mae": "Position MAE (overall, m)", "position_rmse": "Position RMSE (overall, m)",
          "velocity_mae": "Velocity-error MAE (overall, m/s)",
          "velocity_rmse": "Velocity-error RMSE (overall, m/s)"}


def _fmt(cell: dict, n: int) -> str:
    if cell is None or not math.isfinite(cell["mean"]):
        return "—"
    return f"{cell['mean']:.4f} ± {cell['std']:.4f}" if n > 1 else f"{cell['mean']:.4f}"


def matrix_markdown(result: dict, figures: Sequence[str] = ("position_mae", "position_rmse")) -> str:
    """One table per figure: rows (reference, controller), columns the disturbances."""
    dists = result["disturbances"]
    task = result["task"]
    parts = [f"Evaluation matrix: dt {task['dt']:g}, {task['episode_steps']} steps, {task['integrator']} "
             f"Euler, from rest; mean ± sample std over seeds (random disturbances: each seed "
             f"averaged over {task['noise_seeds']} noise episodes). Limit: the noise-free "
             "optimal-control limit for the reference (no disturbance), repeated in every column."]
    for fig in figures:
        parts += ["", f"### {TITLES[fig]}", "",
                  "| reference | controller | " + " | ".join(d["label"] for d in dists) + " |",
                  "|---|---|" + "---:|" * len(dists)]
        for ref in result["references"]:
            for row, info in result["rows"].items():
                n = len(info.get("seeds", [0]))
                cells = result["cells"][row][ref["name"]]
                parts.append(f"| {ref['name']} | {info['label']} | "
                             + " | ".join(_fmt(cells[d["name"]][fig], n) for d in dists) + " |")
    return "\n".join(parts) + "\n"


def matrix_csv(result: dict) -> str:
    """One line per row × reference × disturbance: every figure's mean and std, seeds, per-seed MAEs."""
    out = io.StringIO()
    w = csv.writer(out)
    header = ["row", "label", "reference", "family", "disturbance", "n_seeds"]
    for f in FIGURES:
        header += [f"{f}_mean", f"{f}_std"]
    w.writerow(header + ["position_mae_per_seed"])
    families = {r["name"]: r["family"] for r in result["references"]}
    for row, info in result["rows"].items():
        for ref in result["references"]:
            for d in result["disturbances"]:
                cell = result["cells"][row][ref["name"]][d["name"]]
                line = [row, info["label"], ref["name"], families[ref["name"]], d["name"],
                        len(cell["position_mae"]["per_seed"])]
                for f in FIGURES:
                    line += [repr(cell[f]["mean"]), repr(cell[f]["std"])]
                w.writerow(line + [" ".join(repr(v) for v in cell["position_mae"]["per_seed"])])
    return out.getvalue()


__all__ = ["matrix_csv", "matrix_markdown"]
