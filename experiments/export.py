"""Export a saved policy to a file that runs without uavjax.

``python -m experiments.export runs/td3/td3/seed_0 --format onnx --out policy.onnx``

``SEED_DIR`` is anything :func:`uavjax.load_policy` reads (a seed directory, its ``policy/`` or a
``policy.json``). ``--format onnx`` writes an ONNX graph (onnxruntime), ``stablehlo`` the serialised
:mod:`jax.export` step, ``c`` a folder with a C99 header and source; each also writes the sidecar
``<out>.json`` (docs/deploy.md). The written paths are printed, one per line.
"""
from __future__ import annotations

from experiments.cli import default_xla_flags

if __name__ == "__main__":
    default_xla_flags()  # before jax starts its backend

import dataclasses
import sys
from pathlib import Path
from typing import Annotated, Literal

import tyro

from experiments.cli import run_main
from uavjax.errors import UsageError


@dataclasses.dataclass(kw_only=True)
class Options:
    """Export a saved policy (ONNX, StableHLO or C) with a JSON sidecar <out>.json."""

    seed_dir: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="SEED_DIR")]
    """the policy: a seed directory, its policy/ folder or a policy.json"""
    format: Literal["onnx", "stablehlo", "c"]
    """onnx: an ONNX graph; stablehlo: a serialised jax.export step; c: a folder of C99 code"""
    out: Path
    """the file to write (for c: the folder)"""


def export(options: Options) -> int:
    from uavjax.export import export as export_policy
    from uavjax.policy import load_policy

    if not options.seed_dir.exists():
        raise UsageError(f"SEED_DIR {options.seed_dir}: no such file or directory")
    if options.format != "c" and options.out.is_dir():
        raise UsageError(f"--out {options.out} is a directory: give the file to write")
    if options.format == "c" and options.out.is_file():
        raise UsageError(f"--out {options.out} is a file: --format c writes a folder")
    for path in export_policy(load_policy(options.seed_dir), options.format, options.out):
        print(path)
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_main(Options, argv, export, prog="python -m experiments.export", description=__doc__)


if __name__ == "__main__":
    sys.exit(main())
