"""The figures of a report (matplotlib PNG), driven by :data:`SWEEP_FIGURES`: per algorithm the seed
with the (lower) median position MAE beside the observation-only PD and the reference (noise episode
0); error axes go symmetric-log above 1 m (or 1 m/s).
"""
from __future__ import annotations

import csv
import dataclasses
from pathlib import Path
from typing import Sequence

import numpy as np

from uavjax import algorithms
from uavjax.report.tables import row_order
from uavjax.suite.rows import label as row_label

COLORS = {"td3_lstm_bc": "tab:red", "td3_bc": "tab:orange", "td3_lstm": "tab:green", "td3": "tab:blue",
          "ddpg": "tab:purple", "pd_observation": "0.45", "pd_oracle": "0.7", "limit": "tab:cyan"}
KINDS = ("training", "track3d", "tracks", "position_errors", "velocity_errors")


@dataclasses.dataclass(frozen=True)
class Figure:
    """One figure of the sweep report: file, caption, what it plots and of which experiment (or ``None``)."""

    file: str
    caption: str
    kind: str
    experiment: str | None = None


SWEEP_FIGURES: tuple[Figure, ...] = (
    Figure("fig01_training_reward.png",
           "Figure 1: training reward (mean, standard deviation and variance over seeds)", "training"),
    Figure("fig02_track3d_exp2.png", "Figure 2: 3-D track, Experiment 2", "track3d", "exp2"),
    Figure("fig03_tracks_exp2.png", "Figure 3: x, y, z tracks, Experiment 2", "tracks", "exp2"),
    Figure("fig04_position_errors_exp2.png", "Figure 4: position errors, Experiment 2", "position_errors", "exp2"),
    Figure("fig05_velocity_errors_exp2.png", "Figure 5: velocity errors, Experiment 2", "velocity_errors", "exp2"),
    Figure("fig06_position_errors_exp3.png", "Figure 6: position errors, Experiment 3 (disturbed)",
           "position_errors", "exp3"),
    Figure("fig07_velocity_errors_exp3.png", "Figure 7: velocity errors, Experiment 3 (disturbed)",
           "velocity_errors", "exp3"),
    Figure("fig08_track3d_exp4.png", "Figure 8: 3-D track, Experiment 4 (dt 0.05)", "track3d", "exp4"),
    Figure("fig09_tracks_exp4.png", "Figure 9: x, y, z tracks, Experiment 4 (dt 0.05)", "tracks", "exp4"),
    Figure("fig10_position_errors_exp4.png", "Figure 10: position errors, Experiment 4 (dt 0.05)",
           "position_errors", "exp4"),
    Figure("fig11_velocity_errors_exp4.png", "Figure 11: velocity errors, Experiment 4 (dt 0.05)",
           "velocity_errors", "exp4"),
)
FIGURES: dict[str, str] = {f.file: f.caption for f in SWEEP_FIGURES}
"""File name → caption of every sweep figure."""


def experiment_condition(metrics: dict, experiment: str) -> str:
    """The condition name of ``exp2``/``exp3``/``exp4`` in a sweep's ``metrics.json``."""
    return {"exp2": "exp2_clean", "exp3": "exp3_disturbed", "exp4": metrics["exp4"]}[experiment]


def experiment_title(metrics: dict, experiment: str) -> str:
    env = metrics["conditions"][experiment_condition(metrics, experiment)]["condition"]["env"]
    return {"exp2": f"Experiment 2 ({env['trajectory']}, dt {env['dt']:g}, no disturbance)",
            "exp3": f"Experiment 3 (action noise σ = {env['action_noise_std']:g}, noise key 0)",
            "exp4": f"Experiment 4 (dt {env['dt']:g}, {env['episode_steps']} steps)"}[experiment]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plotted_rows(cond: dict, episodes: dict) -> list[str]:
    return [r for r in row_order(cond) if r in episodes and (r in algorithms.REGISTRY or r == "pd_observation")]


def _label(cond: dict, row: str) -> str:
    r = cond["rows"][row]
    if r.get("kind") == "algorithm":
        return f"{row_label(row)} (seed {r['plotted_seed']})"
    return row_label(row)


def _style(row: str) -> dict:
    if row == "pd_observation":
        return {"color": COLORS[row], "linestyle": ":", "linewidth": 1.5}
    return {"color": COLORS.get(row, None), "linewidth": 1.3}


def _times(cond: dict, n: int) -> np.ndarray:
    return (np.arange(n) + 1) * cond["condition"]["env"]["dt"]


def _box(ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = ref.min(axis=0), ref.max(axis=0)
    margin = np.maximum(1.0, 0.25 * (hi - lo))
    return lo - margin, hi + margin


def _reference(episodes: dict, rows: list[str]) -> np.ndarray:
    return episodes[rows[0]]["target_position"] if rows else episodes["limit"]["target_position"]


def plot_track3d(cond: dict, episodes: dict, path: Path, title: str) -> None:
    plt = _plt()
    rows = _plotted_rows(cond, episodes)
    ref = _reference(episodes, rows)
    lo, hi = _box(ref)
    fig = plt.figure(figsize=(7.5, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*ref.T, "k--", linewidth=1.2, label="reference")
    for row in rows:
        p = np.array(episodes[row]["position"], np.float64)
        outside = np.any((p < lo) | (p > hi), axis=1)
        p[outside] = np.nan
        ax.plot(*p.T, label=_label(cond, row) + (" (leaves the box)" if outside.any() else ""), **_style(row))
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    _save(fig, path)


def _save(fig, path: Path) -> None:
    from uavjax.io import atomic_write

    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, dpi=110, format="png"))
    _plt().close(fig)


def plot_tracks(cond: dict, episodes: dict, path: Path, title: str) -> None:
    plt = _plt()
    rows = _plotted_rows(cond, episodes)
    ref = _reference(episodes, rows)
    t = _times(cond, ref.shape[0])
    lo, hi = _box(ref)
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for i, ax in enumerate(axes):
        ax.plot(t, ref[:, i], "k--", linewidth=1.2, label="reference")
        for row in rows:
            ax.plot(t, episodes[row]["position"][:, i], label=_label(cond, row), **_style(row))
        ax.set_ylim(lo[i], hi[i])
        ax.set_ylabel(f"({'abc'[i]}) {'xyz'[i]} (m)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=2)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title, fontsize=10)
    _save(fig, path)


def plot_errors(cond: dict, episodes: dict, path: Path, title: str, kind: str) -> None:
    """Per-axis errors over time: ``kind`` "position" (p − p_ref) or "velocity" (v − v_ref)."""
    plt = _plt()
    rows = _plotted_rows(cond, episodes)
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    errors = {row: episodes[row][kind] - episodes[row][f"target_{kind}"] for row in rows}
    big = any(np.nanmax(np.abs(e)) > 1.0 for e in errors.values()) if errors else False
    unit = "m" if kind == "position" else "m/s"
    for i, ax in enumerate(axes):
        for row in rows:
            e = errors[row]
            ax.plot(_times(cond, e.shape[0]), e[:, i], label=_label(cond, row), **_style(row))
        ax.axhline(0.0, color="k", linewidth=0.6)
        if big:
            ax.set_yscale("symlog", linthresh=0.1, linscale=0.5)
        ax.set_ylabel(f"({'abc'[i]}) {'xyz'[i]} error ({unit})")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=2)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title + (" (symmetric-log scale)" if big else ""), fontsize=10)
    _save(fig, path)


_TITLES = {"track3d": "3-D track", "tracks": "Tracks", "position_errors": "Position errors p − p_ref",
           "velocity_errors": "Velocity errors v − v_ref"}


def plot_condition(kind: str, cond: dict, episodes: dict, path: Path, label: str) -> None:
    """One figure of ``kind`` (:data:`KINDS` but ``training``) of a condition's result."""
    title = f"{_TITLES[kind]} — {label}"
    if kind == "track3d":
        plot_track3d(cond, episodes, path, title)
    elif kind == "tracks":
        plot_tracks(cond, episodes, path, title)
    else:
        plot_errors(cond, episodes, path, title, kind.split("_")[0])


def condition_figures(cond: dict, episodes: dict, out: Path, prefix: str = "",
                      label: str | None = None) -> list[Path]:
    """The four figures of one condition, ``out/<prefix><kind>.png``; ``label`` ends every title."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for kind in KINDS[1:]:
        path = out / f"{prefix}{kind}.png"
        plot_condition(kind, cond, episodes, path, label or cond["condition"]["name"])
        written.append(path)
    return written


def read_training_curves(run_dir: Path, algorithm: str, seeds: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """``(episodes [R], return_mean [S, R])`` from the runner's ``train_log.csv`` of each seed."""
    curves, episodes = [], None
    for seed in seeds:
        with open(run_dir / algorithm / f"seed_{seed}" / "train_log.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        episodes = np.array([int(r["episodes"]) for r in rows])
        curves.append([float(r["return_mean"]) for r in rows])
    return episodes, np.array(curves, np.float64)


def plot_training(run_dir: Path, training: dict, path: Path) -> None:
    """Figure 1: mean, std and variance over seeds of the per-round training return, against episodes."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    for alg in algorithms.names():
        if alg not in training:
            continue
        episodes, curves = read_training_curves(run_dir, alg, training[alg]["seeds"])
        std = curves.std(axis=0, ddof=1 if curves.shape[0] > 1 else 0)
        style = {"color": COLORS.get(alg), "label": row_label(alg)}
        axes[0].plot(episodes, curves.mean(axis=0), **style)
        axes[1].plot(episodes, std, **style)
        axes[2].plot(episodes, std**2, **style)
    titles = ("(a) cumulative reward per episode, mean over seeds",
              "(b) standard deviation over seeds", "(c) variance over seeds")
    for ax, title in zip(axes, titles):
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].set_yscale("symlog", linthresh=1.0)
    axes[1].set_yscale("log")
    axes[2].set_yscale("log")
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("training episodes per seed (each point: the mean over one round's episodes)")
    _save(fig, path)


def sweep_figures(run_dir: Path, metrics: dict, episodes: dict[str, dict]) -> list[Path]:
    """Every figure of :data:`SWEEP_FIGURES` into ``run_dir/figures/`` (``episodes`` per condition)."""
    out = Path(run_dir) / "figures"
    out.mkdir(parents=True, exist_ok=True)
    for figure in SWEEP_FIGURES:
        if figure.kind == "training":
            plot_training(Path(run_dir), metrics["training"], out / figure.file)
            continue
        name = experiment_condition(metrics, figure.experiment)
        plot_condition(figure.kind, metrics["conditions"][name], episodes[name], out / figure.file,
                       experiment_title(metrics, figure.experiment))
    return [out / f.file for f in SWEEP_FIGURES]


__all__ = ["FIGURES", "Figure", "SWEEP_FIGURES", "condition_figures", "experiment_condition",
           "plot_condition", "plot_training", "sweep_figures"]
