"""The tables of a report, from the metrics dicts of :mod:`uavjax.suite` (as read back from disk):
algorithms as columns in the paper's order, then the reference rows; each ``ours`` row (mean ± sample
std over seeds) above the paper's figure from ``paper_tables.json``; every number through :func:`fmt`.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Sequence

from uavjax import algorithms
from uavjax.suite.rows import AXES, REFERENCE_ROWS, STATS, label

PAPER_TABLES = Path(__file__).with_name("paper_tables.json")
PAPER_QUANTITY = {"position": "position", "speed_relative_to_stationary_target": "velocity"}
"""Our quantity → the paper's table it stands beside (its velocity tables report the speed relative
to a stationary target, docs/task.md §4, so our true velocity error has no paper row)."""


def load_paper_tables() -> dict:
    return json.loads(PAPER_TABLES.read_text())


def fmt(value: float | None) -> str:
    """The one rounding rule of every table: 4 decimals (the paper's), Python's ``format``."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    return f"{value:.4f}"


def row_order(cond: dict) -> list[str]:
    """The rows of a condition's result in column order: algorithms, then the reference rows."""
    rows = cond["rows"]
    return [a for a in algorithms.names() if a in rows] + [r for r in REFERENCE_ROWS if r in rows]


def cell(row: dict, quantity: str, stat: str, axis: str) -> str:
    value = row["mean"][quantity][stat][axis]
    if row.get("kind") == "algorithm":
        return f"{fmt(value)} ± {fmt(row['std'][quantity][stat][axis])}"
    mark = "†" if row.get("kind") == "limit" and quantity != "position" else ""
    return fmt(value) + mark


def paper_cells(paper: dict | None, quantity: str, key: str | None, stat: str, axis: str,
                order: Sequence[str]) -> list[str] | None:
    if paper is None or key is None or quantity not in PAPER_QUANTITY:
        return None
    block = paper[PAPER_QUANTITY[quantity]][key][stat][axis]
    index = {a: i for i, a in enumerate(paper["algorithms"])}
    return [fmt(block[index[a]]) if a in index else "" for a in order]


def _header(order: Sequence[str], first: Sequence[str]) -> list[str]:
    cols = list(first) + [label(r) for r in order]
    return ["| " + " | ".join(cols) + " |", "|" + "|".join(["---"] * len(cols)) + "|"]


def _axis_label(axis: str) -> str:
    return "Overall" if axis == "overall" else axis.upper()


def table_single(cond: dict, quantity: str, paper: dict | None, with_paper: bool = True) -> str:
    """Paper Table 2/3 layout for one condition: per axis, MAE and RMSE rows (ours, then the paper's)."""
    order = row_order(cond)
    key = cond["condition"]["paper_key"] if with_paper else None
    lines = _header(order, ["Axis", "Metric", "Source"])
    for axis in AXES:
        for stat in STATS:
            ours = [cell(cond["rows"][r], quantity, stat, axis) for r in order]
            lines.append(f"| {_axis_label(axis)} | {stat.upper()} | ours | " + " | ".join(ours) + " |")
            p = paper_cells(paper, quantity, key, stat, axis, order)
            if p is not None:
                lines.append("| | | paper | " + " | ".join(p) + " |")
    return "\n".join(lines)


def table_compare(clean: dict, disturbed: dict, quantity: str, stat: str, paper: dict | None,
                  with_paper: bool = True) -> str:
    """Paper Tables 4–7 layout: per axis, w/o and w/ disturbance (ours, then the paper's)."""
    order = [r for r in row_order(clean) if r in disturbed["rows"]]
    lines = _header(order, ["Axis", "Condition", "Source"])
    for axis in AXES:
        for cond, name in ((clean, "w/o Dist."), (disturbed, "w/ Dist.")):
            ours = [cell(cond["rows"][r], quantity, stat, axis) for r in order]
            lines.append(f"| {_axis_label(axis)} | {name} | ours | " + " | ".join(ours) + " |")
            key = cond["condition"]["paper_key"] if with_paper else None
            p = paper_cells(paper, quantity, key, stat, axis, order)
            if p is not None:
                lines.append("| | | paper | " + " | ".join(p) + " |")
    return "\n".join(lines)


def legend_note(cond: dict) -> str:
    env = cond["condition"]["env"]
    return (f"Condition: {cond['condition']['label']} ({env['integrator']} Euler). "
            "ours: mean ± sample standard deviation over the training seeds"
            + (" (each seed's figure is the mean over the noise episodes)" if env["action_noise_std"] else "")
            + "; PD (obs.): observation-only PD + feedforward, PD (oracle): PD that knows v_ref and a_ref "
            f"(both built for dt {env['dt']:g}); Limit: {cond['condition']['limit_note']}. "
            "† velocity of the position-optimal trajectory, not a lower bound. All figures rounded to 4 "
            "decimals.")


def condition_tables(cond: dict, paper: dict | None) -> str:
    """Position, velocity-error and speed tables of one condition (what ``experiments.evaluate`` prints)."""
    key = cond["condition"]["paper_key"]
    parts = [f"## {cond['condition']['name']}", "", legend_note(cond), "",
             "### Position error (MAE / RMSE, m)" + (" — paper rows: its Table 2/4/5" if key else ""), "",
             table_single(cond, "position", paper), "",
             "### True velocity error v − v_ref (MAE / RMSE, m/s)", "",
             table_single(cond, "velocity", paper), "",
             "### Extra: speed relative to a stationary target (mean |v|, m/s)"
             + (" — paper rows: its velocity Table 3/6/7, which report this quantity" if key else ""), "",
             table_single(cond, "speed_relative_to_stationary_target", paper), ""]
    return "\n".join(parts)


def training_table(metrics: dict) -> str:
    """Experiment 1: episodes, seeds, final training return and the runner's evaluation per algorithm."""
    lines = ["| Algorithm | Episodes per seed | Seeds | Final training return (mean ± std) | "
             "Training-task position MAE (runner's evaluation) | Compile s | Run s |",
             "|---|---|---|---|---|---|---|"]
    for alg in algorithms.names():
        t = metrics["training"].get(alg)
        if t is None:
            continue
        lines.append(f"| {label(alg)} | {t['episodes']} | {len(t['seeds'])} | "
                     f"{fmt(t['final_return_mean'])} ± {fmt(t['final_return_std'])} | "
                     f"{fmt(t['train_task_position_mae_mean'])} ± {fmt(t['train_task_position_mae_std'])} | "
                     f"{t['compile_seconds']:.1f} | {t['run_seconds']:.1f} |")
    return "\n".join(lines)


def summary_table(metrics: dict) -> str:
    """The console summary: the overall position MAE/RMSE rows of every condition."""
    lines = []
    for name, cond in metrics["conditions"].items():
        lines.append(f"{name}: overall position MAE / RMSE (mean ± std over seeds)")
        for r in row_order(cond):
            row = cond["rows"][r]
            lines.append(f"  {label(r):<18} {cell(row, 'position', 'mae', 'overall'):>20}   "
                         f"{cell(row, 'position', 'rmse', 'overall'):>20}")
    return "\n".join(lines)


__all__ = ["cell", "condition_tables", "fmt", "legend_note", "load_paper_tables", "paper_cells",
           "row_order", "summary_table", "table_compare", "table_single", "training_table"]
