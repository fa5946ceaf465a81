"""``python -m experiments.bench {env,train,quadrotor,c_export} [options]`` (see :mod:`experiments.bench`). Each
sub-benchmark is imported only when asked for, so that one does not pay for the other's imports
(and ``env`` can set its XLA device count before jax starts)."""
from __future__ import annotations

import importlib
import sys

COMMANDS = {"env": "experiments.bench.env", "train": "experiments.bench.train",
            "quadrotor": "experiments.bench.quadrotor", "c_export": "experiments.bench.c_export"}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] not in COMMANDS:
        got = repr(argv[0]) if argv else "nothing"
        print(f"error: usage: python -m experiments.bench {{{','.join(COMMANDS)}}} [options]; got {got}",
              file=sys.stderr)
        return 2
    return importlib.import_module(COMMANDS[argv[0]]).main(argv[1:])


if __name__ == "__main__":
    sys.exit(main())
