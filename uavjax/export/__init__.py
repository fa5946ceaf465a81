"""A saved policy as a file that runs without uavjax: ONNX, StableHLO or C (docs/deploy.md)::

    from uavjax import load_policy
    from uavjax.export import export

    export(load_policy("runs/td3/td3/seed_0"), "onnx", "policy.onnx")   # + policy.onnx.json

Every format holds the step ``(observation, carry_in) -> (action, carry_out)`` of
:mod:`uavjax.export.common` with the observation transform inside, and every export writes the sidecar
``<out>.json`` (config and parameter digests, observation layout, inputs and outputs).
"""
from __future__ import annotations

import os
from pathlib import Path


FORMATS = ("onnx", "stablehlo", "c")


def export(policy, format: str, out) -> list[Path]:
    """Write ``policy`` (a :class:`uavjax.policy.Policy`) in ``format`` to ``out`` (a file; for ``c``
    a folder) and the sidecar ``<out>.json``; the paths written, the sidecar last. A failed write
    (full or read-only disk) is an :class:`~uavjax.errors.ExportWriteError` naming the file."""
    if format not in FORMATS:
        raise ValueError(f"format {format!r} is invalid: allowed one of {FORMATS}")
    return _export(policy, format, Path(out))


def _export(policy, format: str, out: Path) -> list[Path]:
    from uavjax.export import common

    if format == "onnx":
        from uavjax.export.onnx_export import export_onnx

        return export_onnx(policy, out)
    if format == "stablehlo":
        from uavjax.export.stablehlo import export_stablehlo

        return export_stablehlo(policy, out)
    if format == "c":
        from uavjax.export.c import export_c  # late: written and owned beside this module

        files = export_c(policy, out)
        meta = common.metadata(policy, "c", [os.path.relpath(f, out.parent) for f in files])
        return [*files, common.write_sidecar(out, meta)]
    raise AssertionError(format)


__all__ = ["FORMATS", "export"]
