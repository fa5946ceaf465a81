"""Hyperparameter grids: several values of the :class:`~uavjax.config.Hyperparams` fields (:data:`GRIDDABLE`)
trained as one compiled program.

A :class:`Grid`'s points (every combination, the first axis slowest) × seeds form one run axis of the
base config's program, differing only in ``TrainState.hp``; a point's runs go to ``actor_lr=0.0001,…``.
"""
from __future__ import annotations

import dataclasses
import itertools
import json
import math
from typing import Any, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from uavjax.config import Hyperparams, TrainConfig
from uavjax.errors import ConfigError

GRIDDABLE: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(Hyperparams))
# Written by uavjax.grid_report beside the points' directories (an overwrite removes them).
RANKING_MD, RANKING_JSON, PLOT = "grid_ranking.md", "grid_ranking.json", "grid_eval_mae.png"
REPORT_FILES: tuple[str, ...] = (RANKING_MD, RANKING_JSON, PLOT)


def _refuse_field(name: str) -> None:
    if name not in GRIDDABLE:
        known = name in {f.name for f in dataclasses.fields(TrainConfig)}
        why = ("it fixes the shape of the compiled program" if known else "it is not a TrainConfig field")
        raise ConfigError(f"grid field {name!r} cannot be gridded ({why}): allowed the Hyperparams "
                          f"fields {', '.join(GRIDDABLE)}")


@dataclasses.dataclass(frozen=True)
class Grid:
    """Axes ``((field, (value, ...)), ...)`` of Hyperparams fields, each with distinct finite values."""

    axes: tuple[tuple[str, tuple[float, ...]], ...]

    def __post_init__(self):
        axes = tuple(self.axes.items()) if isinstance(self.axes, Mapping) else tuple(self.axes)
        if not axes:
            raise ConfigError("a grid needs at least one field (e.g. actor_lr=1e-4,3e-4)")
        seen, clean = set(), []
        for axis in axes:
            name, values = axis
            _refuse_field(name)
            if name in seen:
                raise ConfigError(f"grid field {name!r} is given twice: give all its values at once "
                                  f"({name}=A,B,...)")
            seen.add(name)
            values = (values,) if isinstance(values, (int, float)) else tuple(values)
            out = []
            for v in values:
                if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) \
                        or not math.isfinite(float(v)):
                    raise ConfigError(f"grid value {name}={v!r} is invalid: allowed finite numbers")
                out.append(float(v))
            if not out:
                raise ConfigError(f"grid field {name!r} has no values (e.g. {name}=A,B)")
            if len(set(out)) != len(out):
                raise ConfigError(f"grid field {name!r} repeats a value: {out}")
            clean.append((name, tuple(out)))
        object.__setattr__(self, "axes", tuple(clean))

    @classmethod
    def parse(cls, specs: Sequence[str]) -> "Grid":
        """The grid of ``FIELD=V1,V2,...`` strings (one per field), e.g. ``["actor_lr=1e-4,3e-4"]``."""
        if isinstance(specs, str):
            specs = [specs]
        axes = []
        for spec in specs:
            name, sep, rest = str(spec).partition("=")
            name = name.strip().replace("-", "_")
            if not sep or not name or not rest.strip():
                raise ConfigError(f"grid {spec!r} is invalid: allowed FIELD=V1,V2,... (e.g. "
                                  "actor_lr=1e-4,3e-4)")
            _refuse_field(name)
            values = []
            for text in rest.split(","):
                try:
                    values.append(float(text))
                except ValueError:
                    raise ConfigError(f"grid {spec!r} is invalid: {text.strip()!r} is not a number "
                                      "(allowed FIELD=V1,V2,...)") from None
            axes.append((name, tuple(values)))
        return cls(tuple(axes))

    @property
    def fields(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.axes)

    @property
    def points(self) -> list[dict[str, float]]:
        """Every combination of the axes' values, the first axis varying slowest."""
        return [dict(zip(self.fields, combo)) for combo in itertools.product(*(v for _, v in self.axes))]

    def __len__(self) -> int:
        return math.prod(len(v) for _, v in self.axes)

    @staticmethod
    def run_id(point: Mapping[str, float]) -> str:
        """``actor_lr=0.0001,gamma=0.95``: the directory name of a point's runs."""
        return ",".join(f"{name}={float(value)!r}" for name, value in point.items())

    @property
    def run_ids(self) -> list[str]:
        return [self.run_id(p) for p in self.points]

    def to_json(self) -> list:
        """``[[field, [values...]], ...]``: what a checkpoint records (and compares on resume)."""
        return [[name, list(values)] for name, values in self.axes]

    def configs(self, base: TrainConfig) -> list[TrainConfig]:
        """Each point's ``base.replace(**point)``, refusing invalid, program-changing or duplicate points."""
        base_dict = _comparable(base)
        out, trained = [], {}
        for point in self.points:
            config = base.replace(**point)
            differ = sorted(k for k, v in _comparable(config).items() if base_dict.get(k) != v
                            and k not in GRIDDABLE)
            if differ:  # a resolution rule moved a static field: not one program any more
                raise ConfigError(f"grid point {self.run_id(point)} changes {differ}, which fix the "
                                  "compiled program")
            if config.per_env_noise != base.per_env_noise:
                raise ConfigError(
                    f"grid point {self.run_id(point)} is invalid: exploration_noise_min < "
                    f"exploration_noise is {config.per_env_noise} there and {base.per_env_noise} in "
                    "the base config (per-env noise scales are a different program); grid points must "
                    "agree on it")
            hp = tuple(float(x) for x in jax.tree.leaves(config.hyperparams()))
            if hp in trained:
                raise ConfigError(f"grid points {trained[hp]} and {self.run_id(point)} train "
                                  f"identically ({config.algorithm} does not use the difference)")
            trained[hp] = self.run_id(point)
            out.append(config)
        return out

    def run_hyperparams(self, base: TrainConfig, num_seeds: int) -> Hyperparams:
        """The stacked per-run :class:`Hyperparams` ``[points × seeds]`` (point-major)."""
        per_run = [c.hyperparams() for c in self.configs(base) for _ in range(num_seeds)]
        return jax.tree.map(lambda *leaves: jnp.stack(leaves), *per_run)


def _comparable(config: TrainConfig) -> dict[str, Any]:
    return {k: json.dumps(v, sort_keys=True, default=str) for k, v in config.to_dict().items()}


def as_grid(grid: "Grid | Mapping[str, Sequence[float]] | Sequence[str] | None") -> Grid | None:
    """A :class:`Grid` of a grid, a ``{field: values}`` mapping or ``FIELD=V1,V2`` strings."""
    if grid is None or isinstance(grid, Grid):
        return grid
    if isinstance(grid, Mapping):
        return Grid(tuple(grid.items()))
    return Grid.parse(grid)


__all__ = ["GRIDDABLE", "Grid", "PLOT", "RANKING_JSON", "RANKING_MD", "REPORT_FILES", "as_grid"]
