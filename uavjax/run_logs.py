"""The logs of a training run: per round and per chunk in memory, one CSV per seed on disk."""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from uavjax.config import TrainConfig
from uavjax.io import atomic_text
from uavjax.trainer import EvalLog, RoundLog

ROUND_FIELDS = RoundLog._fields
COUNTERS = ("critic_updates", "actor_updates", "random_steps")  # RoundLog's int32 fields
EVAL_FIELDS = EvalLog._fields


def empty_logs(num_seeds: int) -> dict:
    return {"bc_loss": [[] for _ in range(num_seeds)],
            "rounds": {f: [[] for _ in range(num_seeds)] for f in ROUND_FIELDS},
            "eval": {f: [[] for _ in range(num_seeds)] for f in EVAL_FIELDS}}


def complete_logs(logs: dict) -> dict:
    """Restored ``logs`` with every RoundLog field (``None`` rounds where an older checkpoint lacks one)."""
    rounds = logs["rounds"]
    for f in ROUND_FIELDS:
        if f not in rounds:
            rounds[f] = [[None] * len(row) for row in rounds["return_mean"]]
    return logs


def append(logs: dict, round_logs: RoundLog, eval_log: EvalLog) -> None:
    for f in ROUND_FIELDS:
        values = np.asarray(getattr(round_logs, f))
        for i, row in enumerate(logs["rounds"][f]):
            row.extend(float(v) for v in values[i])
    for f in EVAL_FIELDS:
        values = np.asarray(getattr(eval_log, f))
        for i, row in enumerate(logs["eval"][f]):
            row.append(float(values[i]))


def _fmt(v: float) -> str:
    return "" if v is None else repr(float(v))


def _fmt_int(v: float) -> str:
    return "" if v is None else str(int(v))


def write_round_csv(path: Path, config: TrainConfig, logs: dict, seed_index: int) -> None:
    """The per-round log of one seed (RoundLog fields), with the chunk-end evaluation on its last round."""
    rounds = logs["rounds"]
    n = len(rounds["return_mean"][seed_index])
    with atomic_text(path) as f:
        w = csv.writer(f)
        w.writerow(["round", "episodes", "return_mean", "return_std", "critic_loss", "actor_loss",
                    "q_mean", "nonfinite", *COUNTERS, "eval_position_mae", "eval_position_rmse",
                    "eval_velocity_mae", "eval_return"])
        for r in range(n):
            row = [r, (r + 1) * config.num_envs]
            row += [_fmt(rounds[k][seed_index][r]) for k in
                    ("return_mean", "return_std", "critic_loss", "actor_loss", "q_mean")]
            row.append(int(rounds["nonfinite"][seed_index][r]))
            row += [_fmt_int(rounds[k][seed_index][r]) for k in COUNTERS]
            if (r + 1) % config.rounds_per_chunk == 0:
                c = r // config.rounds_per_chunk
                row += [_fmt(logs["eval"][k][seed_index][c]) for k in EVAL_FIELDS]
            else:
                row += [""] * len(EVAL_FIELDS)
            w.writerow(row)



def write_bc_loss_csv(path: Path, losses) -> None:
    """The behaviour-cloning loss of one seed, one row per step."""
    with atomic_text(path) as f:
        w = csv.writer(f)
        w.writerow(["step", "bc_loss"])
        w.writerows((j, repr(v)) for j, v in enumerate(losses))


__all__ = ["COUNTERS", "EVAL_FIELDS", "ROUND_FIELDS", "append", "complete_logs", "empty_logs", "write_bc_loss_csv", "write_round_csv"]
