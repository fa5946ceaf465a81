"""Train a hyperparameter grid in one program and rank its points: :func:`run_grid`.

Beside the points' runs (``out_dir/<name>/<run id>/seed_<i>/``) it writes ``grid_ranking.md``/``.json``
(points ranked by the mean over seeds of the final evaluation's overall position MAE, docs/task.md §4)
and ``grid_eval_mae.png`` (that MAE over training, one line per point).
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from uavjax.config import TrainConfig
from uavjax.grid import PLOT, RANKING_JSON, RANKING_MD, Grid, as_grid
from uavjax.io import atomic_text, atomic_write, to_jsonable
from uavjax.runner import TrainingResult, run_training



@dataclasses.dataclass
class GridResult:
    """What :func:`run_grid` did: the training, the ranked rows (best first) and the files written."""

    training: TrainingResult
    ranking: list[dict]
    files: list[Path]


def final_mae(metrics: dict) -> float:
    """The overall position MAE of a run's final evaluation (its ``metrics.json``)."""
    return float(metrics["evaluation"]["position"]["mae"]["overall"])


def ranking(result: TrainingResult) -> list[dict]:
    """One row per grid point, best (lowest mean final MAE over seeds) first."""
    grid, S = result.grid, len(result.seeds)
    rows = []
    for p, (point, run_id) in enumerate(zip(grid.points, grid.run_ids)):
        maes = [final_mae(result.metrics[p * S + i]) for i in range(S)]
        rows.append({"run_id": run_id, "values": point, "position_mae_mean": float(np.mean(maes)),
                     "position_mae_worst": float(np.max(maes)),
                     "position_mae_per_seed": dict(zip((str(s) for s in result.seeds), maes))})
    rows.sort(key=lambda r: (r["position_mae_mean"], r["position_mae_worst"]))
    for rank, row in enumerate(rows, 1):
        row["rank"] = rank
    return rows


def ranking_markdown(rows: list[dict], config: TrainConfig, seeds: Sequence[int]) -> str:
    fields = list(rows[0]["values"])
    head = ["rank", *fields, "position MAE mean", "worst seed", *(f"seed {s}" for s in seeds)]
    lines = [f"# {config.algorithm}: hyperparameter grid, {len(rows)} points × {len(seeds)} seeds",
             "", f"Ranked by the final evaluation's overall position MAE (m; training task, from "
             f"rest, deterministic policy), mean over seeds; {config.episodes} episodes per run.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [str(r["rank"]), *(f"{r['values'][f]:g}" for f in fields), f"{r['position_mae_mean']:.4f}",
                 f"{r['position_mae_worst']:.4f}", *(f"{v:.4f}" for v in r["position_mae_per_seed"].values())]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_eval_curves(result: TrainingResult, path: Path) -> Path:
    """``path`` (PNG): evaluation position MAE over training, mean over seeds, per grid point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    config, grid, S = result.config, result.grid, len(result.seeds)
    maes = np.asarray(result.logs["eval"]["position_mae"], dtype=float)  # [runs, chunks]
    episodes = (np.arange(maes.shape[1]) + 1) * config.rounds_per_chunk * config.num_envs
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for p, run_id in enumerate(grid.run_ids):
        ax.plot(episodes, maes[p * S:(p + 1) * S].mean(axis=0), marker="o", ms=3, label=run_id)
    ax.set_xlabel("training episodes (per run)")
    ax.set_ylabel("evaluation position MAE (m), mean over seeds")
    if np.isfinite(maes).all() and maes.min() > 0 and maes.max() > 10 * maes.min():
        ax.set_yscale("log")  # only where the curves span a decade: else plain ticks read better
    ax.set_title(f"{config.algorithm}: grid of {len(grid)} points × {S} seeds")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110))
    plt.close(fig)
    return path


def run_grid(config: TrainConfig, grid: Grid | Any, seeds: int | Sequence[int], out_dir: str | Path,
             **kwargs) -> GridResult:
    """Train every point of ``grid`` × every seed as one program, then write the ranking and the plot."""
    grid = as_grid(grid)
    result = run_training(config, seeds, out_dir, grid=grid, **kwargs)
    if not result.complete:
        return GridResult(result, [], [])
    rows = ranking(result)
    md, js = result.run_dir / RANKING_MD, result.run_dir / RANKING_JSON
    with atomic_text(md) as f:
        f.write(ranking_markdown(rows, config, result.seeds))
    with atomic_text(js) as f:
        json.dump(to_jsonable({"algorithm": config.algorithm, "seeds": list(result.seeds),
                               "grid": grid.to_json(), "ranked_by": "final evaluation position MAE "
                               "(overall), mean over seeds", "rows": rows}), f, indent=1)
    png = plot_eval_curves(result, result.run_dir / PLOT)
    return GridResult(result, rows, [md, js, png])


__all__ = ["GridResult", "PLOT", "RANKING_JSON", "RANKING_MD", "final_mae", "ranking", "run_grid"]
