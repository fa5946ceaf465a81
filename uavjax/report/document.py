"""``report.md`` of a sweep: the paper's Tables 2–7 and Figures 1–11, from its ``metrics.json``.

The report is the block list :data:`REPORT`, rendered by :func:`render_report`; every number goes
through :func:`~uavjax.report.tables.fmt` from the ``metrics.json`` on disk, so the two never disagree.
The paper's velocity tables report the speed relative to a stationary target (docs/task.md §4), so
its figures stand only beside ours of that quantity, in the tables marked "(b)".
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

from uavjax import algorithms
from uavjax.report.figures import FIGURES, experiment_condition
from uavjax.report.tables import legend_note, table_compare, table_single, training_table

Render = Callable[[dict], str]


@dataclasses.dataclass(frozen=True)
class Text:
    """Fixed text, or text computed from the metrics (``text`` a function of them)."""

    text: str | Render

    def render(self, metrics: dict) -> str:
        return self.text(metrics) if callable(self.text) else self.text


@dataclasses.dataclass(frozen=True)
class Table:
    """A caption and a table: ``stat=None`` the Table 2/3 layout, ``"mae"``/``"rmse"`` Tables 4–7's."""

    caption: str
    experiment: str
    quantity: str
    stat: str | None = None

    def render(self, metrics: dict) -> str:
        conds, paper = metrics["conditions"], metrics["paper"]
        cond = conds[experiment_condition(metrics, self.experiment)]
        if self.stat is None:
            table = table_single(cond, self.quantity, paper)
        else:
            table = table_compare(conds["exp2_clean"], cond, self.quantity, self.stat, paper)
        return f"{self.caption}\n\n{table}"


@dataclasses.dataclass(frozen=True)
class Figure:
    """An embedded figure of :data:`~uavjax.report.figures.SWEEP_FIGURES`."""

    file: str

    def render(self, metrics: dict) -> str:
        return f"![{FIGURES[self.file]}](figures/{self.file})\n\n*{FIGURES[self.file]}.*"


def _legend(experiment: str, after: str = "") -> Text:
    return Text(lambda m: legend_note(m["conditions"][experiment_condition(m, experiment)]) + after)


def _title(m: dict) -> str:
    return f"# Reproduction of Qi et al. 2025, Tables 2–7 and Figures 1–11 — run `{m['run']['name']}`"


def _run_line(m: dict) -> str:
    run, env = m["run"], m["run"]["train_env"]
    return (f"Preset `{run['preset']}`; command `{run['command']}`. Algorithms: "
            + ", ".join(algorithms.label(a) for a in algorithms.names() if a in run["algorithms"])
            + f"; seeds {run['seeds']}; integrator {run['integrator']} Euler; training task "
            f"{env['trajectory']}, dt {env['dt']:g}, {env['episode_steps']} steps.")


def _figures(*files: str) -> list[Figure]:
    return [Figure(f) for f in files]


REPORT: Sequence[Text | Table | Figure] = (
    Text(_title),
    Text(_run_line),
    Text(lambda m: f"Expert for the BC agents: {m['expert']['description']}"),
    Text("How to read the tables: columns are the paper's (its order), then the reference controllers. "
         "Each `ours` row is mean ± sample standard deviation over the training seeds; the `paper` row "
         "beneath it is the paper's figure (`paper_tables.json`). Every number is rounded to 4 decimals "
         "from `metrics.json` (the same values). The paper's velocity tables report the speed "
         "relative to a stationary target, not the velocity error (docs/task.md §4): our main velocity tables "
         "give the true error v − v_ref without a paper row, and the paper's velocity figures stand "
         "beside our *speed relative to a stationary target* in the tables marked (b)."),
    Text("## Experiment 1: training performance"),
    Text(training_table),
    Text("Training returns are the cumulative rewards of the training episodes (with exploration noise); "
         "the BC agents' episodes count the online phase only, after behaviour-cloning pre-training."),
    Figure("fig01_training_reward.png"),
    Text("## Experiment 2: tracking (no disturbance)"),
    _legend("exp2"),
    Table("**Table 2.** MAE and RMSE of the tracking position errors (m).", "exp2", "position"),
    Table("**Table 3.** MAE and RMSE of the true velocity errors v − v_ref (m/s); the paper's Table 3 "
          "measures another quantity: see Table 3(b).", "exp2", "velocity"),
    Table("**Table 3(b)** (labelled extra). Speed relative to a stationary target, mean |v| (m/s), beside "
          "the paper's Table 3 (which reports this quantity).", "exp2", "speed_relative_to_stationary_target"),
    *_figures("fig02_track3d_exp2.png", "fig03_tracks_exp2.png", "fig04_position_errors_exp2.png",
              "fig05_velocity_errors_exp2.png"),
    Text("## Experiment 3: disturbance"),
    _legend("exp3"),
    Table("**Table 4.** MAE of the position error without and with disturbance (m).",
          "exp3", "position", "mae"),
    Table("**Table 5.** RMSE of the position error without and with disturbance (m).",
          "exp3", "position", "rmse"),
    Table("**Table 6.** MAE of the true velocity error without and with disturbance (m/s); the paper's "
          "Table 6 is beside Table 6(b).", "exp3", "velocity", "mae"),
    Table("**Table 6(b)** (labelled extra). MAE of the speed relative to a stationary target, beside the "
          "paper's Table 6.", "exp3", "speed_relative_to_stationary_target", "mae"),
    Table("**Table 7.** RMSE of the true velocity error without and with disturbance (m/s); the paper's "
          "Table 7 is beside Table 7(b).", "exp3", "velocity", "rmse"),
    Table("**Table 7(b)** (labelled extra). RMSE of the speed relative to a stationary target, beside the "
          "paper's Table 7.", "exp3", "speed_relative_to_stationary_target", "rmse"),
    *_figures("fig06_position_errors_exp3.png", "fig07_velocity_errors_exp3.png"),
    Text(lambda m: "## Experiment 4: generalisation to dt "
                   f"{m['conditions'][m['exp4']]['condition']['env']['dt']:g}"),
    _legend("exp4", "\n The paper gives no table for this experiment."),
    Table("**Table E4(a).** Position error at the new step length (m).", "exp4", "position"),
    Table("**Table E4(b).** True velocity error v − v_ref at the new step length (m/s).", "exp4", "velocity"),
    *_figures("fig08_track3d_exp4.png", "fig09_tracks_exp4.png", "fig10_position_errors_exp4.png",
              "fig11_velocity_errors_exp4.png"),
    Text("The figures show, for each algorithm, the seed with the (lower) median overall position MAE of "
         "that condition (named in the legend) and the observation-only PD controller; under disturbance "
         "the first noise episode (key 0). Error axes switch to a symmetric-log scale when an error "
         "exceeds 1 m (or 1 m/s); tracks that leave the plotted box are cut at its edge."),
)
"""The blocks of ``report.md``, in order."""


def render_report(metrics: dict, sections: Sequence[str] = ()) -> str:
    """``report.md`` of a sweep from its ``metrics.json``: :data:`REPORT`, then the Markdown ``sections``."""
    return "".join(block.render(metrics) + "\n\n" for block in REPORT)[:-1] + "".join(
        "\n" + section for section in sections)


__all__ = ["Figure", "REPORT", "Table", "Text", "render_report"]
