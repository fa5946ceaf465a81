"""The configs each algorithm trains with, as data: one TOML file per (task, algorithm).

``uavjax/presets/<task>/<algorithm>.toml`` holds every :class:`~uavjax.config.TrainConfig` field but
``env`` (the task's default env config, or the one given). An *overlay*,
``uavjax/presets/<task>/overlays/<name>.toml``, changes some of them: its ``[all]`` table for every
algorithm, a table named after an algorithm for that one::

    from uavjax import presets

    config = presets.load("td3_lstm_bc")                                  # the paper's task
    config = presets.load("td3", "quadrotor", episodes=1024)              # fields on top
    config = presets.load("td3_lstm_bc", overlays=("published",))         # the published learner

Order: preset, then each overlay, then the keyword fields. :func:`to_toml` writes a resolved config
in the same form (with its env as an ``[env]`` table), :func:`read` loads such a file back.
"""
from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any, Sequence

from uavjax.config import ALGORITHMS, TrainConfig
from uavjax.envs.tasks import TASKS, task_named, task_of
from uavjax.errors import ConfigError

PRESET_DIR = Path(__file__).resolve().parent


def _tuples(data: dict[str, Any]) -> dict[str, Any]:
    """TOML's arrays as the tuples TrainConfig holds, in tables too."""
    return {k: tuple(v) if isinstance(v, list) else _tuples(v) if isinstance(v, dict) else v
            for k, v in data.items()}


def _read(path: Path) -> dict[str, Any]:
    with open(path, "rb") as f:
        return _tuples(tomllib.load(f))


def overlay_names(task: str = "paper") -> tuple[str, ...]:
    """The overlays of ``task``, sorted."""
    task_named(task)
    return tuple(sorted(p.stem for p in (PRESET_DIR / task / "overlays").glob("*.toml")))


def preset_fields(algorithm: str, task: str = "paper") -> dict[str, Any]:
    """The fields of the preset of ``algorithm`` on ``task`` (without ``env``)."""
    if algorithm not in ALGORITHMS:
        raise ConfigError(f"preset algorithm = {algorithm!r} is invalid: allowed one of {ALGORITHMS}")
    if task not in TASKS:
        raise ConfigError(f"preset task = {task!r} is invalid: allowed one of {tuple(TASKS)}")
    return _read(PRESET_DIR / task / f"{algorithm}.toml")


def overlay_fields(name: str, algorithm: str, task: str = "paper") -> dict[str, Any]:
    """The fields overlay ``name`` sets for ``algorithm`` on ``task``: its ``[all]`` table, then
    the algorithm's own."""
    path = PRESET_DIR / task / "overlays" / f"{name}.toml"
    if not path.is_file():
        raise ConfigError(f"overlay = {name!r} is invalid for the {task} task: allowed one of "
                          f"{overlay_names(task)}")
    data = _read(path)
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    unknown = set(tables) - {"all", *ALGORITHMS}
    if unknown or len(tables) != len(data):
        raise ConfigError(f"{path}: only the tables [all] and [<algorithm>] are allowed, got "
                          f"{sorted(set(data) - {'all', *ALGORITHMS})}")
    return {**tables.get("all", {}), **tables.get(algorithm, {})}


def load(algorithm: str = "td3_lstm_bc", task: str | None = None, *, env: Any = None,
         overlays: Sequence[str] = (), **fields: Any) -> TrainConfig:
    """The :class:`TrainConfig` of ``algorithm``'s preset on ``task`` (default: ``env``'s task, else
    the paper's), with ``overlays`` and then ``fields`` applied; ``env`` defaults to the task's
    default env config."""
    if isinstance(overlays, str):
        overlays = (overlays,)
    if task is None:
        task = "paper" if env is None else task_of(env).name
    values = preset_fields(algorithm, task)
    for name in overlays:
        values.update(overlay_fields(name, algorithm, task))
    values.update(fields)
    if env is None:
        env = task_named(task).config_type()
    elif task_of(env).name != task:
        raise ConfigError(f"env = {type(env).__name__}(...) is invalid for the {task} preset: allowed "
                          f"a {task_named(task).config_type.__name__}")
    return TrainConfig(env=env, **values)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"no TOML form for {value!r}")


def to_toml(config: TrainConfig) -> str:
    """Every field of ``config`` as TOML: the top-level fields, ``task``, then the ``[env]`` table."""
    d = config.to_dict()
    env = d.pop("env")
    lines = [f"{k} = {_toml_value(v)}" for k, v in d.items()]
    lines += ["", "[env]", *(f"{k} = {_toml_value(v)}" for k, v in env.items())]
    return "\n".join(lines) + "\n"


def read(path: str | Path) -> TrainConfig:
    """The config of a file written from :func:`to_toml` (a run's ``config.toml``)."""
    with open(path, "rb") as f:
        return TrainConfig.from_dict(tomllib.load(f))


__all__ = ["PRESET_DIR", "load", "overlay_fields", "overlay_names", "preset_fields", "read", "to_toml"]
