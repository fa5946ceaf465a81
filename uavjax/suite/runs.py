"""What a run directory holds: each algorithm's saved policies and the task they trained on."""
from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Sequence

from uavjax import algorithms
from uavjax.envs.uav_env import EnvConfig
from uavjax.io import file_digest, read_json
from uavjax.suite.conditions import Condition, normal_condition

FORMAT_VERSION = 1


def seed_number(path: Path) -> int:
    """``seed_<i>`` → ``i`` (``-1`` for another name)."""
    m = re.fullmatch(r"seed_(\d+)", Path(path).name)
    return int(m.group(1)) if m else -1


def discover_policies(run_dir: str | Path, selection: Sequence[str] | None = None) -> dict[str, list[Path]]:
    """``{algorithm: [policy dir per seed]}`` of the registered algorithms under ``run_dir``, column order."""
    out = {}
    for alg in algorithms.names():
        if selection is not None and alg not in selection:
            continue
        dirs = sorted((p.parent for p in (Path(run_dir) / alg).glob("seed_*/policy/policy.json")),
                      key=lambda p: seed_number(p.parent))
        if dirs:
            out[alg] = dirs
    return out


def training_env(run_dir: str | Path, policies: dict[str, list[Path]]) -> EnvConfig:
    """The task the run trained on: ``config.json`` of a sweep, else the first policy's config."""
    config = read_json(Path(run_dir) / "config.json")
    if isinstance(config, dict) and "train_env" in config:
        return EnvConfig.from_dict(config["train_env"])
    for dirs in policies.values():
        meta = json.loads((dirs[0] / "policy.json").read_text())
        return EnvConfig.from_dict(meta["train_config"]["env"])
    return EnvConfig()


def evaluation_inputs(condition: Condition, policies: dict[str, list[Path]]) -> dict:
    """What an evaluation depends on: the condition and the exact policy files."""
    return {"format": FORMAT_VERSION, "condition": condition.to_dict(),
            "policies": {alg: [[str(p.parent.name), file_digest(p / "policy.json")] for p in dirs]
                         for alg, dirs in policies.items()}}


def same_inputs(old: dict | None, current: dict) -> bool:
    """``old`` (read back from a file) describes the same evaluation as ``current``."""
    if not isinstance(old, dict):
        return False
    try:
        old = {**old, "condition": normal_condition(old["condition"])}
    except (KeyError, TypeError, ValueError):
        return False
    return json.loads(json.dumps(old)) == json.loads(json.dumps(current))


__all__ = ["discover_policies", "evaluation_inputs", "same_inputs", "seed_number", "training_env"]
