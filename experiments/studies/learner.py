"""What makes the from-scratch learner stable and fast: the algorithm's preset with each element
removed in turn, the published learner, and more envs per seed.

    python -m experiments.studies.learner [--algorithm td3] [--seeds 4] [--rows preset no_n_step …]

Rows (:data:`ROWS`): (a) ``preset``, the algorithm's preset; one row per element with that element
set back to its published value; τ at its earlier 0.05; ``published``, the whole ``published``
overlay; (b) ``envs_<n>``: the preset with ``n`` envs per seed, each paired with the batch and updates per lockstep
step that :data:`ENV_ROWS` states (the episodes grow with the envs: the same lockstep steps, so the
same number of gradient updates, with more data behind each).

Every row trains through :func:`uavjax.runner.run_training` into ``OUT/<row>/`` (checkpoints,
resume). Columns: the worst seed's overall position MAE at the end (the training task: the spiral
from rest, dt 0.1, 200 steps, the same deterministic evaluation a loaded policy gets), the wall time
until every seed's chunk evaluation was at most 0.06 and at most 0.05 (compile time plus the training
time of the chunks up to there; chunks cost the same, so it is the run time scaled by the chunk
count; "—": never), and the worst chunk evaluation of any seed during training (a fly-away shows here;
the zero-action policy's figure is beside it). Writes ``OUT/learner.json`` and ``OUT/learner.md``.
"""
from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import tyro

from experiments.studies import StudyOptions, args_dict, args_from_dict, command_line
from uavjax.errors import UsageError
from uavjax.io import atomic_write, write_json

NAME = "learner"

ELEMENTS: dict[str, dict] = {
    "no_velocity_damper": {"actor_init_damping": 0.0},
    "targets_with_actor": {"target_update": "with_actor"},
    "no_value_transform": {"critic_value_scale": 0.0},
    "constant_noise": {"exploration_noise_min": "exploration_noise"},
    "random_actor_init": {"actor_init_scale": 0.01},
    "no_actor_lr_ramp": {"actor_lr_ramp_steps": 0},
    "no_actor_lr_decay": {"actor_lr_final_fraction": 1.0},
    "starts_at_rest": {"exploring_start_velocity": 0.0},
    "paper_tau_noise_freeze": {"tau": 0.005, "exploration_noise": 0.5, "target_noise": 0.2,
                               "target_noise_clip": 0.5, "actor_freeze_steps": 400},
}
"""(a) Each element of the preset set back to its ``published`` value (TrainConfig overrides;
``"exploration_noise"`` as a value: the config's exploration noise)."""

EARLIER_VALUES: dict[str, dict] = {
    "tau_0.05": {"tau": 0.05},
}
"""(a) An element of the preset at the value it had before its last change (τ was 0.05
until the velocity damper made 0.1 stable, docs/learning.md)."""

ENV_ROWS: dict[str, dict] = {
    "envs_32": {"num_envs": 32, "batch_size": 256, "updates_per_step": 1},
    "envs_256": {"num_envs": 256, "batch_size": 256, "updates_per_step": 1},
    "envs_1024": {"num_envs": 1024, "batch_size": 512, "updates_per_step": 1, "buffer_steps": 400},
    "envs_4096": {"num_envs": 4096, "batch_size": 1024, "updates_per_step": 1, "buffer_steps": 100},
}
"""(b) Envs per seed with the batch and updates per lockstep step paired with them (TrainConfig
overrides): one update per lockstep step throughout, so more envs mean more (and less correlated)
data behind the same updates; the larger batches use it. The buffer holds at most ~0.5 M transitions."""

ROWS: tuple[str, ...] = ("preset", *ELEMENTS, *EARLIER_VALUES, "published", *ENV_ROWS)
THRESHOLDS = (0.06, 0.05)
ZERO_ACTION_MAE = 2.2857
"""The zero-action policy (the vehicle left at rest) on the spiral: its overall position MAE."""


@dataclasses.dataclass(frozen=True)
class Args:
    """The learner study's arguments (sizes for quick runs such as the sweep's smoke preset)."""

    algorithm: str = "td3"
    """the from-scratch algorithm: ddpg, td3 or td3_lstm"""
    seeds: int = 4
    """seeds per row, trained side by side"""
    episodes: Optional[int] = None
    """episodes per seed of the 32-env rows (default: the algorithm's preset's); an env row
    runs the same number of rounds"""
    rows: tuple[str, ...] = ROWS
    """rows (see ROWS)"""
    episode_steps: Optional[int] = None
    warmup_steps: Optional[int] = None
    actor_freeze_steps: Optional[int] = None
    actor_lr_ramp_steps: Optional[int] = None
    batch_size: Optional[int] = None
    lstm_size: Optional[int] = None
    actor_hidden: Optional[tuple[int, ...]] = None
    critic_hidden: Optional[tuple[int, ...]] = None
    env_scale: int = 1
    """divide the env rows' envs by this (quick runs)"""


SIZE_FIELDS = ("warmup_steps", "actor_freeze_steps", "actor_lr_ramp_steps", "batch_size", "lstm_size",
               "actor_hidden", "critic_hidden")


def base_config(args: Args):
    from uavjax import presets
    from uavjax.envs.uav_env import EnvConfig

    sizes = {k: getattr(args, k) for k in ("episodes", *SIZE_FIELDS) if getattr(args, k) is not None}
    env = EnvConfig() if args.episode_steps is None else EnvConfig(episode_steps=args.episode_steps)
    return presets.load(args.algorithm, env=env, **sizes)


def row_config(args: Args, row: str):
    """The TrainConfig of ``row``."""
    base = base_config(args)
    if row == "preset":
        return base
    if row == "published":
        from uavjax import presets

        keep = {k: getattr(args, k) for k in SIZE_FIELDS if getattr(args, k) is not None}
        return presets.load(args.algorithm, env=base.env, overlays=("published",), episodes=base.episodes, **keep)
    if row in ELEMENTS:
        overrides = {k: (base.exploration_noise if v == "exploration_noise" else v)
                     for k, v in ELEMENTS[row].items()}
        return base.replace(**overrides)
    if row in EARLIER_VALUES:
        return base.replace(**EARLIER_VALUES[row])
    if row in ENV_ROWS:
        fields = dict(ENV_ROWS[row])
        fields["num_envs"] = max(1, fields["num_envs"] // args.env_scale)
        if args.batch_size is not None:
            fields["batch_size"] = args.batch_size
        fields["episodes"] = base.rounds * fields["num_envs"]
        return base.replace(**fields)
    raise UsageError(f"--rows: unknown row {row!r}; known: {list(ROWS)}")


def describe(args: Args) -> str:
    return f"study learner: {args.algorithm}, {args.seeds} seed(s), rows {', '.join(args.rows)}"


def study_args(args: Args) -> dict:
    d = args_dict(args)
    if d["episodes"] is None:
        d["episodes"] = base_config(args).episodes
    return d


def summarise(logs: dict, config, compile_seconds: float, run_seconds: float) -> dict:
    """The row's columns from its training logs (``eval`` ``position_mae`` ``[seeds, chunks]``)."""
    evals = np.asarray(logs["eval"]["position_mae"], np.float64)
    if evals.ndim == 1:
        evals = evals[None]
    worst = evals.max(axis=0)  # the worst seed at each chunk
    per_chunk = run_seconds / max(1, evals.shape[1])
    reach = {}
    for x in THRESHOLDS:
        hit = np.flatnonzero(worst <= x)
        reach[f"{x}"] = None if not hit.size else compile_seconds + per_chunk * (hit[0] + 1)
    return {"final": evals[:, -1].tolist(), "worst_final": float(evals[:, -1].max()),
            "seconds_to": reach, "worst_eval": float(evals.max()),
            "seconds": compile_seconds + run_seconds, "num_envs": config.num_envs,
            "batch_size": config.batch_size, "updates_per_step": config.updates_per_step,
            "episodes": config.episodes}


def run(args: Args, out: Path, *, resume: bool = True, overwrite: bool = False, log=print) -> dict:
    """Every row into ``out`` (see the module docstring); returns the data of ``out/learner.json``."""
    from uavjax.runner import run_training

    if args.algorithm not in ("ddpg", "td3", "td3_lstm"):
        raise UsageError(f"--algorithm = {args.algorithm!r} is invalid: allowed ddpg, td3 or td3_lstm "
                         "(the learner from scratch)")
    configs = {row: row_config(args, row) for row in args.rows}  # every row checked before a run
    out = Path(out)
    results: dict = {"rows": {}}
    for row, config in configs.items():
        t0 = time.time()
        result = run_training(config, args.seeds, out, name=row, resume=resume, overwrite=overwrite,
                              progress=False, checkpoint_every=None, checkpoint_interval=60.0)
        results["rows"][row] = summarise(result.logs, config, result.compile_seconds, result.run_seconds)
        results["rows"][row]["config"] = config.to_dict()
        log(f"   {row}: {results['rows'][row]['final']} worst eval "
            f"{results['rows'][row]['worst_eval']:.3f} ({time.time() - t0:.0f} s)")
    results["args"] = study_args(args)
    write_json(out / "learner.json", results)
    atomic_write(out / "learner.md", markdown(results) + "\n")
    return results


def _seconds(v) -> str:
    return "—" if v is None else f"{v:.0f} s"


def markdown(results: dict) -> str:
    lines = ["| row | envs × batch × updates/step | episodes | worst seed at the end | time to 0.06 | "
             "time to 0.05 | worst evaluation during training | wall time |",
             "|---|---|---|---|---|---|---|---|"]
    for row, r in results["rows"].items():
        lines.append(f"| {row} | {r['num_envs']} × {r['batch_size']} × {r['updates_per_step']} | "
                     f"{r['episodes']} | {r['worst_final']:.4f} | {_seconds(r['seconds_to']['0.06'])} | "
                     f"{_seconds(r['seconds_to']['0.05'])} | {r['worst_eval']:.3f} | "
                     f"{r['seconds']:.0f} s |")
    lines.append(f"| zero action (at rest) | | | {ZERO_ACTION_MAE:.4f} | | | {ZERO_ACTION_MAE:.3f} | |")
    return "\n".join(lines)


def section(data: dict) -> str:
    """The report section of the learner study, from its ``learner.json``."""
    args = args_from_dict(Args, data["args"]) if "args" in data else Args()
    return "\n".join([
        "## Extra study: the from-scratch learner, element by element",
        "",
        f"{args.algorithm} on {args.seeds} seed(s): its preset, each element "
        "set back to its published value in turn, the whole published learner, and more envs per seed "
        "(the same lockstep steps). Overall position MAE (m) on the spiral from rest; times are wall "
        "seconds with compilation until every seed's evaluation reached the threshold. Rendered from "
        "`learner/learner.json`.",
        "",
        markdown(data),
        "",
    ])


@dataclasses.dataclass(kw_only=True)
class Options(StudyOptions):
    """The from-scratch learner, element by element (and more envs per seed)."""

    out: Path = Path("runs/learner")
    """output directory (one training per row, results)"""
    args: Annotated[Args, tyro.conf.arg(name="")] = dataclasses.field(default_factory=Args)


def main(argv: list[str] | None = None) -> int:
    return command_line(Options, argv, prog="python -m experiments.studies.learner", description=__doc__,
                        run=run, render=markdown)


if __name__ == "__main__":
    from experiments.cli import FAST_COMPILE, default_xla_flags, host_devices_flag

    default_xla_flags(FAST_COMPILE, host_devices_flag())
    sys.exit(main())
