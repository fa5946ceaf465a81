"""Benchmarks: ``python -m experiments.bench {env,train} [options]``.

* ``env``: environment steps per second, JAX against plain NumPy (:mod:`experiments.bench_env`).
* ``train``: training throughput (:mod:`experiments.bench_train`).
* ``quadrotor``: the rigid-body quadrotor env against its NumPy twin (:mod:`experiments.bench_quadrotor`).

Each sub-benchmark is imported only when asked for, so that one does not pay for the other's imports.
"""
from __future__ import annotations

import importlib
import sys

COMMANDS = {"env": "experiments.bench_env", "train": "experiments.bench_train",
            "quadrotor": "experiments.bench_quadrotor"}


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] not in COMMANDS:
        got = repr(argv[0]) if argv else "nothing"
        raise SystemExit(f"usage: python -m experiments.bench {{{','.join(COMMANDS)}}} [options]; "
                         f"got {got}")
    module = importlib.import_module(COMMANDS[argv[0]])
    sys.argv = [f"experiments.bench {argv[0]}", *argv[1:]]
    module.main()


if __name__ == "__main__":
    main()
