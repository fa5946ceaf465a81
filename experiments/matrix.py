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

import argparse
import sys
from pathlib import Path

from uavjax import algorithms
from uavjax.io import atomic_write, write_json
from uavjax.report import matrix_csv, matrix_markdown
from uavjax.suite import DISTURBANCES, discover_policies, evaluate_matrix, references, training_env


def write_outputs(result: dict, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "matrix.md", matrix_markdown(result))
    atomic_write(out / "matrix.csv", matrix_csv(result))
    write_json(out / "matrix.json", result)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.matrix",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, required=True,
                        help="run directory with <algorithm>/seed_<i>/policy/ (a sweep or a training)")
    parser.add_argument("--references", nargs="+", default=None,
                        help="e.g. spiral/default helix/test (default: every family, default, "
                             "validation and test)")
    parser.add_argument("--disturbances", nargs="+", default=None, choices=list(DISTURBANCES),
                        help="default: all")
    parser.add_argument("--algorithms", nargs="+", default=None, choices=list(algorithms.names()))
    parser.add_argument("--noise-seeds", type=int, default=5,
                        help="noise episodes per seed for the random disturbances")
    parser.add_argument("--out", type=Path, default=None, help="default DIR/eval/matrix")
    parser.add_argument("--pd-modes", nargs="*", default=["observation", "oracle"],
                        choices=["observation", "oracle"], help="PD rows (default both)")
    parser.add_argument("--no-limit", action="store_true", help="leave out the limit row")
    args = parser.parse_args(argv)
    if not args.run.is_dir():
        print(f"error: --run {args.run}: no such directory", file=sys.stderr)
        return 2
    if args.noise_seeds < 1:
        print("error: --noise-seeds must be >= 1", file=sys.stderr)
        return 2
    policies = discover_policies(args.run, args.algorithms)
    if not policies:
        print(f"error: no trained policies under {args.run} (expected <algorithm>/seed_<i>/policy/)",
              file=sys.stderr)
        return 2
    try:
        references(args.references)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    log = lambda s: print(s, file=sys.stderr)  # noqa: E731
    log(f"[matrix] {sum(len(v) for v in policies.values())} policies under {args.run}")
    result = evaluate_matrix(policies, training_env(args.run, policies), reference_names=args.references,
                             disturbance_names=args.disturbances, noise_seeds=args.noise_seeds,
                             pd_modes=args.pd_modes, limit=not args.no_limit, log=log)
    out = args.out or args.run / "eval" / "matrix"
    write_outputs(result, out)
    print(matrix_markdown(result))
    log(f"[matrix] {result['seconds']:.1f} s; written to {out}/matrix.md, matrix.csv, matrix.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
