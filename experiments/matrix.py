"""The evaluation matrix: policies × references × disturbances, as Markdown and CSV.

``python -m experiments.matrix --run DIR`` (also ``python -m experiments.evaluate --matrix --run DIR``)

Every saved policy of ``DIR/<algorithm>/seed_<i>/policy`` beside the two PD controllers and the
noise-free optimal-control limit, on every reference family's default, validation and test
reference (``--references`` picks some, e.g. ``spiral/default helix/test``), under every disturbance
of :data:`uavjax.suite.DISTURBANCES` (``--disturbances`` picks some): see
:mod:`uavjax.suite.matrix` for the rows, the references, the disturbances and the key convention.

Outputs (``--out``, default ``DIR/eval/matrix/``): ``matrix.md`` (position MAE and RMSE tables),
``matrix.csv`` (one line per row × reference × disturbance: mean, std and seed count of the overall
position MAE/RMSE and velocity-error MAE/RMSE, and the per-seed position MAEs), ``matrix.json``.
"""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Literal, Optional

from experiments.cli import run_main
from uavjax.errors import UsageError


@dataclasses.dataclass(kw_only=True)
class Options:
    """The evaluation matrix of a run directory: policies × references × disturbances."""

    run: Path
    """run directory with <algorithm>/seed_<i>/policy/ (a sweep or a training)"""
    references: Optional[tuple[str, ...]] = None
    """e.g. spiral/default helix/test (default: every family's default, validation and test)"""
    disturbances: Optional[tuple[str, ...]] = None
    """columns of uavjax.suite.DISTURBANCES (default: all): none, action_noise, observation_noise,
    wind, delay_1, gain_error"""
    algorithms: Optional[tuple[str, ...]] = None
    """only these algorithms (default: every one found)"""
    noise_seeds: int = 5
    """noise episodes per seed for the random disturbances"""
    out: Optional[Path] = None
    """output directory (default DIR/eval/matrix)"""
    pd_modes: tuple[Literal["observation", "oracle"], ...] = ("observation", "oracle")
    """PD rows (default both)"""
    limit: bool = True
    """the limit row (--no-limit leaves it out)"""


def write_outputs(result: dict, out: Path) -> None:
    from uavjax.io import atomic_write, write_json
    from uavjax.report import matrix_csv, matrix_markdown

    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "matrix.md", matrix_markdown(result))
    atomic_write(out / "matrix.csv", matrix_csv(result))
    write_json(out / "matrix.json", result)


def evaluate(options: Options) -> int:
    from uavjax import algorithms
    from uavjax.report import matrix_markdown
    from uavjax.suite import DISTURBANCES, discover_policies, evaluate_matrix, references, training_env

    if not options.run.is_dir():
        raise UsageError(f"--run {options.run}: no such directory")
    if options.noise_seeds < 1:
        raise UsageError(f"--noise-seeds = {options.noise_seeds} is invalid: allowed an integer >= 1")
    for flag, picked, known in (("--disturbances", options.disturbances, list(DISTURBANCES)),
                                ("--algorithms", options.algorithms, list(algorithms.names()))):
        unknown = [x for x in picked or () if x not in known]
        if unknown:
            raise UsageError(f"{flag}: unknown {unknown}; known: {known}")
    policies = discover_policies(options.run, options.algorithms)
    if not policies:
        raise UsageError(f"no trained policies under {options.run} (expected <algorithm>/seed_<i>/policy/)")
    references(options.references)  # an unknown name fails before anything runs
    log = lambda s: print(s, file=sys.stderr)  # noqa: E731
    log(f"[matrix] {sum(len(v) for v in policies.values())} policies under {options.run}")
    result = evaluate_matrix(policies, training_env(options.run, policies), reference_names=options.references,
                             disturbance_names=options.disturbances, noise_seeds=options.noise_seeds,
                             pd_modes=options.pd_modes, limit=options.limit, log=log)
    out = options.out or options.run / "eval" / "matrix"
    write_outputs(result, out)
    print(matrix_markdown(result))
    log(f"[matrix] {result['seconds']:.1f} s; written to {out}/matrix.md, matrix.csv, matrix.json")
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_main(Options, argv, evaluate, prog="python -m experiments.matrix", description=__doc__)


if __name__ == "__main__":
    sys.exit(main())
