"""The paper's Tables 2–7 and Figures 1–11 from a sweep's ``metrics.json`` (SPEC §4–5).

Every number of ``report.md`` is rendered by :func:`render_report` from the ``metrics.json`` it is
written beside (read back from disk), through the one rounding rule :func:`experiments.evaluate.fmt`
(4 decimals), so that the report and the JSON never disagree. Layout follows the paper: algorithms as
columns in its order (TD3-LSTM-BC, TD3-BC, TD3-LSTM, TD3, DDPG), rows per axis and statistic, each of
our rows ("ours", mean ± sample standard deviation over seeds) followed by the paper's figure from
``paper_tables.json`` (a copy of the paper's Tables 2–7); the reference columns (observation-only
PD, oracle PD, optimal-control limit) follow the algorithms.

The paper's velocity tables measure the speed relative to a stationary target (their figures are the
mean |v| of a good tracker, SPEC §4): our main velocity tables give the true velocity error
``v - v_ref``, and the paper's numbers appear only beside our *speed relative to a stationary target*
figure, in the tables marked "(b)".

The extra studies of ``experiments.sweep --studies`` (general tracker, ablation) follow as sections of
their own (:func:`study_sections`), each rendered from the study's JSON (``DIR/<study>/<study>.json``)
by the study's own table function.
"""
from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Sequence

import numpy as np

from experiments.evaluate import (ALGORITHM_ORDER, AXES, LABELS, REFERENCE_ROWS, STATS, fmt)

PAPER_TABLES = Path(__file__).with_name("paper_tables.json")
COLORS = {"td3_lstm_bc": "tab:red", "td3_bc": "tab:orange", "td3_lstm": "tab:green", "td3": "tab:blue",
          "ddpg": "tab:purple", "pd_observation": "0.45", "pd_oracle": "0.7", "limit": "tab:cyan"}
QUANTITY_TITLES = {
    "position": "position error",
    "velocity": "true velocity error v − v_ref",
    "speed_relative_to_stationary_target": "speed relative to a stationary target (mean |v|, the "
                                           "quantity the paper's velocity tables report)",
}
PAPER_QUANTITY = {"position": "position", "speed_relative_to_stationary_target": "velocity"}
FIGURES = {
    "fig01_training_reward.png": "Figure 1: training reward (mean, standard deviation and variance over seeds)",
    "fig02_track3d_exp2.png": "Figure 2: 3-D track, Experiment 2",
    "fig03_tracks_exp2.png": "Figure 3: x, y, z tracks, Experiment 2",
    "fig04_position_errors_exp2.png": "Figure 4: position errors, Experiment 2",
    "fig05_velocity_errors_exp2.png": "Figure 5: velocity errors, Experiment 2",
    "fig06_position_errors_exp3.png": "Figure 6: position errors, Experiment 3 (disturbed)",
    "fig07_velocity_errors_exp3.png": "Figure 7: velocity errors, Experiment 3 (disturbed)",
    "fig08_track3d_exp4.png": "Figure 8: 3-D track, Experiment 4 (dt 0.05)",
    "fig09_tracks_exp4.png": "Figure 9: x, y, z tracks, Experiment 4 (dt 0.05)",
    "fig10_position_errors_exp4.png": "Figure 10: position errors, Experiment 4 (dt 0.05)",
    "fig11_velocity_errors_exp4.png": "Figure 11: velocity errors, Experiment 4 (dt 0.05)",
}


def load_paper_tables() -> dict:
    return json.loads(PAPER_TABLES.read_text())


# -- tables ---------------------------------------------------------------------------------------
def row_order(cond: dict) -> list[str]:
    rows = cond["rows"]
    return [a for a in ALGORITHM_ORDER if a in rows] + [r for r in REFERENCE_ROWS if r in rows]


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
    cols = list(first) + [LABELS[r] for r in order]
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
    """Position, true velocity error and speed-relative-to-a-stationary-target tables of one condition
    (what ``experiments.evaluate`` prints and saves)."""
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


# -- the report -----------------------------------------------------------------------------------
def training_table(metrics: dict) -> str:
    lines = ["| Algorithm | Episodes per seed | Seeds | Final training return (mean ± std) | "
             "Training-task position MAE (runner's evaluation) | Compile s | Run s |",
             "|---|---|---|---|---|---|---|"]
    for alg in ALGORITHM_ORDER:
        t = metrics["training"].get(alg)
        if t is None:
            continue
        lines.append(f"| {LABELS[alg]} | {t['episodes']} | {len(t['seeds'])} | "
                     f"{fmt(t['final_return_mean'])} ± {fmt(t['final_return_std'])} | "
                     f"{fmt(t['train_task_position_mae_mean'])} ± {fmt(t['train_task_position_mae_std'])} | "
                     f"{t['compile_seconds']:.1f} | {t['run_seconds']:.1f} |")
    return "\n".join(lines)


def _fig(name: str) -> str:
    return f"![{FIGURES[name]}](figures/{name})\n\n*{FIGURES[name]}.*"


def general_tracker_section(data: dict) -> str:
    """The report section of the general-tracker study, from its ``general_tracker.json``."""
    from experiments import general_tracker

    return "\n".join([
        "## Extra study: a general tracker (issue 5)",
        "",
        "One TD3-LSTM-BC policy trained on a distribution of references and random starts (the "
        "`mixture` family, held-out parameter intervals left out) instead of the paper's single "
        "spiral, then scored on references it never saw: each family's `test` reference (fixed "
        "before any evaluation, never tuned on; the acceptance is judged there), its `validation` "
        "one (the training settings were tuned on these) and its default. The ratio is the policy's "
        "overall position MAE over the observation-only PD controller's (its expert), accepted at ≤ "
        f"{data['args']['tolerance']:g}×; the oracle PD and the optimal-control limit are beside it. "
        "Rendered from `general_tracker/general_tracker.json` (the study's arguments are under "
        "`args` there). "
        + general_tracker.summary(data),
        "",
        general_tracker.results(data),
    ])


def ablation_section(data: dict) -> str:
    """The report section of the ablation study, from its ``ablation.json``."""
    from experiments import ablation

    args = ablation.args_from_dict(data["args"]) if "args" in data else ablation.Args()
    config = data.get("train_config", {})
    episodes = config.get("episodes", args.episodes)
    noise_episodes = data.get("args", {}).get("noise_episodes", ablation.NOISE_EPISODES)
    return "\n".join([
        "## Extra study: does the online phase improve on its expert? (issue 7 ablation)",
        "",
        f"For each expert ({'; '.join(f'`{e}`, {ablation.EXPERTS.get(e, e)}' for e in args.experts)}), "
        f"{args.expert_episodes} DAgger-style expert episodes (half from random starts, half from rest) "
        f"are cloned into {LABELS.get(args.algorithm, args.algorithm)} on {args.seeds} seed(s) "
        f"({config.get('bc_steps', '?')} behaviour-cloning updates), then trained as "
        + ", ".join(f"`{m}` ({ablation.METHOD_DESCRIPTIONS.get(m, m).format(episodes=episodes)})" for m in args.methods)
        + ". Every policy is scored deterministically on the spiral (dt 0.1, 200 steps), under "
        f"the paper's action noise σ = 0.5 (mean over {noise_episodes} noise episodes) and at dt 0.05 "
        "(400 steps), beside the expert (with the gains for each condition's dt, and as cloned, with "
        "the dt 0.1 gains) and the optimal-control limit. Overall position MAE (m), mean ± standard "
        "deviation over seeds (ddof 0); the last columns give the worst seed and how many seeds ended "
        "better than their own BC start (same seed, dataset and pre-training). Rendered from "
        "`ablation/ablation.json`.",
        "",
        ablation.markdown(data, args),
        "",
    ])


STUDY_SECTIONS = {"general_tracker": general_tracker_section, "ablation": ablation_section}


def study_sections(studies: dict[str, dict]) -> str:
    """The sections of the sweep's extra studies, in the order given (``{name: loaded JSON}``)."""
    return "".join("\n" + STUDY_SECTIONS[name](data) for name, data in studies.items())


def render_report(metrics: dict, studies: dict[str, dict] | None = None) -> str:
    """``report.md`` of a sweep, from its ``metrics.json`` (as loaded from disk), followed by the
    sections of the extra ``studies`` (``{name: the study's loaded JSON}``, see :func:`study_sections`)."""
    paper = metrics["paper"]
    run = metrics["run"]
    conds = metrics["conditions"]
    exp2, exp3, exp4 = conds["exp2_clean"], conds["exp3_disturbed"], conds[metrics["exp4"]]
    expert = metrics["expert"]
    out = [
        f"# Reproduction of Qi et al. 2025, Tables 2–7 and Figures 1–11 — run `{run['name']}`",
        "",
        f"Preset `{run['preset']}`; command `{run['command']}`. Algorithms: "
        + ", ".join(LABELS[a] for a in ALGORITHM_ORDER if a in run["algorithms"])
        + f"; seeds {run['seeds']}; integrator {run['integrator']} Euler; training task "
        f"{run['train_env']['trajectory']}, dt {run['train_env']['dt']:g}, "
        f"{run['train_env']['episode_steps']} steps.",
        "",
        f"Expert for the BC agents: {expert['description']}",
        "",
        "How to read the tables: columns are the paper's (its order), then the reference controllers. "
        "Each `ours` row is mean ± sample standard deviation over the training seeds; the `paper` row "
        "beneath it is the paper's figure (`paper_tables.json`). Every number is rounded to 4 decimals "
        "from `metrics.json` (the same values). The paper's velocity tables report the speed "
        "relative to a stationary target, not the velocity error (SPEC §4): our main velocity tables "
        "give the true error v − v_ref without a paper row, and the paper's velocity figures stand "
        "beside our *speed relative to a stationary target* in the tables marked (b).",
        "",
        "## Experiment 1: training performance",
        "",
        training_table(metrics),
        "",
        "Training returns are the cumulative rewards of the training episodes (with exploration noise); "
        "the BC agents' episodes count the online phase only, after behaviour-cloning pre-training.",
        "",
        _fig("fig01_training_reward.png"),
        "",
        "## Experiment 2: tracking (no disturbance)",
        "",
        legend_note(exp2),
        "",
        "**Table 2.** MAE and RMSE of the tracking position errors (m).",
        "",
        table_single(exp2, "position", paper),
        "",
        "**Table 3.** MAE and RMSE of the true velocity errors v − v_ref (m/s); the paper's Table 3 "
        "measures another quantity: see Table 3(b).",
        "",
        table_single(exp2, "velocity", paper),
        "",
        "**Table 3(b)** (labelled extra). Speed relative to a stationary target, mean |v| (m/s), beside "
        "the paper's Table 3 (which reports this quantity).",
        "",
        table_single(exp2, "speed_relative_to_stationary_target", paper),
        "",
        _fig("fig02_track3d_exp2.png"), "", _fig("fig03_tracks_exp2.png"), "",
        _fig("fig04_position_errors_exp2.png"), "", _fig("fig05_velocity_errors_exp2.png"),
        "",
        "## Experiment 3: disturbance",
        "",
        legend_note(exp3),
        "",
        "**Table 4.** MAE of the position error without and with disturbance (m).",
        "",
        table_compare(exp2, exp3, "position", "mae", paper),
        "",
        "**Table 5.** RMSE of the position error without and with disturbance (m).",
        "",
        table_compare(exp2, exp3, "position", "rmse", paper),
        "",
        "**Table 6.** MAE of the true velocity error without and with disturbance (m/s); the paper's "
        "Table 6 is beside Table 6(b).",
        "",
        table_compare(exp2, exp3, "velocity", "mae", paper),
        "",
        "**Table 6(b)** (labelled extra). MAE of the speed relative to a stationary target, beside the "
        "paper's Table 6.",
        "",
        table_compare(exp2, exp3, "speed_relative_to_stationary_target", "mae", paper),
        "",
        "**Table 7.** RMSE of the true velocity error without and with disturbance (m/s); the paper's "
        "Table 7 is beside Table 7(b).",
        "",
        table_compare(exp2, exp3, "velocity", "rmse", paper),
        "",
        "**Table 7(b)** (labelled extra). RMSE of the speed relative to a stationary target, beside the "
        "paper's Table 7.",
        "",
        table_compare(exp2, exp3, "speed_relative_to_stationary_target", "rmse", paper),
        "",
        _fig("fig06_position_errors_exp3.png"), "", _fig("fig07_velocity_errors_exp3.png"),
        "",
        f"## Experiment 4: generalisation to dt {exp4['condition']['env']['dt']:g}",
        "",
        legend_note(exp4),
        " The paper gives no table for this experiment.",
        "",
        "**Table E4(a).** Position error at the new step length (m).",
        "",
        table_single(exp4, "position", paper),
        "",
        "**Table E4(b).** True velocity error v − v_ref at the new step length (m/s).",
        "",
        table_single(exp4, "velocity", paper),
        "",
        _fig("fig08_track3d_exp4.png"), "", _fig("fig09_tracks_exp4.png"), "",
        _fig("fig10_position_errors_exp4.png"), "", _fig("fig11_velocity_errors_exp4.png"),
        "",
        "The figures show, for each algorithm, the seed with the (lower) median overall position MAE of "
        "that condition (named in the legend) and the observation-only PD controller; under disturbance "
        "the first noise episode (key 0). Error axes switch to a symmetric-log scale when an error "
        "exceeds 1 m (or 1 m/s); tracks that leave the plotted box are cut at its edge.",
        "",
    ]
    return "\n".join(out) + study_sections(studies or {})


# -- figures --------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plotted_rows(cond: dict, episodes: dict) -> list[str]:
    return [r for r in row_order(cond) if r in episodes and r in (*ALGORITHM_ORDER, "pd_observation")]


def _label(cond: dict, row: str) -> str:
    r = cond["rows"][row]
    if r.get("kind") == "algorithm":
        return f"{LABELS[row]} (seed {r['plotted_seed']})"
    return LABELS[row]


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


def plot_track3d(cond: dict, episodes: dict, path: Path, title: str) -> None:
    plt = _plt()
    rows = _plotted_rows(cond, episodes)
    ref = episodes[rows[0]]["target_position"] if rows else episodes["limit"]["target_position"]
    lo, hi = _box(ref)
    fig = plt.figure(figsize=(7.5, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*ref.T, "k--", linewidth=1.2, label="reference")
    for row in rows:
        p = np.array(episodes[row]["position"], np.float64)
        outside = np.any((p < lo) | (p > hi), axis=1)
        p[outside] = np.nan
        label = _label(cond, row) + (" (leaves the box)" if outside.any() else "")
        ax.plot(*p.T, label=label, **_style(row))
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_tracks(cond: dict, episodes: dict, path: Path, title: str) -> None:
    plt = _plt()
    rows = _plotted_rows(cond, episodes)
    ref = episodes[rows[0]]["target_position"] if rows else episodes["limit"]["target_position"]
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
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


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
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def condition_figures(cond: dict, episodes: dict, out: Path, prefix: str = "",
                      names: dict[str, str] | None = None, label: str | None = None) -> list[Path]:
    """The four figures of one condition; ``names`` maps ``track3d``/``tracks``/``position_errors``/
    ``velocity_errors`` to file names (``None`` skips one); default ``<prefix><kind>.png``.
    ``label`` ends every title (default: the condition's name)."""
    names = names or {k: f"{prefix}{k}.png" for k in ("track3d", "tracks", "position_errors",
                                                       "velocity_errors")}
    label = label or cond["condition"]["name"]
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for kind, name in names.items():
        if name is None:
            continue
        path = out / name
        if kind == "track3d":
            plot_track3d(cond, episodes, path, f"3-D track — {label}")
        elif kind == "tracks":
            plot_tracks(cond, episodes, path, f"Tracks — {label}")
        elif kind == "position_errors":
            plot_errors(cond, episodes, path, f"Position errors p − p_ref — {label}", "position")
        elif kind == "velocity_errors":
            plot_errors(cond, episodes, path, f"Velocity errors v − v_ref — {label}", "velocity")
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
    """Figure 1 (a) mean, (b) standard deviation, (c) variance over seeds of the per-round mean
    training return, against the episodes trained."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    for alg in ALGORITHM_ORDER:
        if alg not in training:
            continue
        episodes, curves = read_training_curves(run_dir, alg, training[alg]["seeds"])
        ddof = 1 if curves.shape[0] > 1 else 0
        std = curves.std(axis=0, ddof=ddof)
        axes[0].plot(episodes, curves.mean(axis=0), color=COLORS[alg], label=LABELS[alg])
        axes[1].plot(episodes, std, color=COLORS[alg], label=LABELS[alg])
        axes[2].plot(episodes, std**2, color=COLORS[alg], label=LABELS[alg])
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
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def sweep_figures(run_dir: Path, metrics: dict, episodes: dict[str, dict]) -> list[Path]:
    """Figures 1–11 of a sweep into ``run_dir/figures/``."""
    out = run_dir / "figures"
    out.mkdir(parents=True, exist_ok=True)
    plot_training(run_dir, metrics["training"], out / "fig01_training_reward.png")
    conds = metrics["conditions"]
    written = [out / "fig01_training_reward.png"]
    env2 = conds["exp2_clean"]["condition"]["env"]
    written += condition_figures(conds["exp2_clean"], episodes["exp2_clean"], out, names={
        "track3d": "fig02_track3d_exp2.png", "tracks": "fig03_tracks_exp2.png",
        "position_errors": "fig04_position_errors_exp2.png",
        "velocity_errors": "fig05_velocity_errors_exp2.png"},
        label=f"Experiment 2 ({env2['trajectory']}, dt {env2['dt']:g}, no disturbance)")
    env3 = conds["exp3_disturbed"]["condition"]["env"]
    written += condition_figures(conds["exp3_disturbed"], episodes["exp3_disturbed"], out, names={
        "position_errors": "fig06_position_errors_exp3.png",
        "velocity_errors": "fig07_velocity_errors_exp3.png"},
        label=f"Experiment 3 (action noise σ = {env3['action_noise_std']:g}, noise key 0)")
    e4 = metrics["exp4"]
    env4 = conds[e4]["condition"]["env"]
    written += condition_figures(conds[e4], episodes[e4], out, names={
        "track3d": "fig08_track3d_exp4.png", "tracks": "fig09_tracks_exp4.png",
        "position_errors": "fig10_position_errors_exp4.png",
        "velocity_errors": "fig11_velocity_errors_exp4.png"},
        label=f"Experiment 4 (dt {env4['dt']:g}, {env4['episode_steps']} steps)")
    return written


def summary_table(metrics: dict) -> str:
    """The console summary: Table 2's overall position MAE/RMSE rows of every condition."""
    lines = []
    for name, cond in metrics["conditions"].items():
        order = row_order(cond)
        lines.append(f"{name}: overall position MAE / RMSE (mean ± std over seeds)")
        for r in order:
            row = cond["rows"][r]
            lines.append(f"  {LABELS[r]:<18} {cell(row, 'position', 'mae', 'overall'):>20}   "
                         f"{cell(row, 'position', 'rmse', 'overall'):>20}")
    return "\n".join(lines)


__all__ = ["FIGURES", "condition_figures", "condition_tables", "load_paper_tables", "render_report",
           "summary_table", "sweep_figures", "table_compare", "table_single"]

