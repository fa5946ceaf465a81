"""The policy's step as serialised StableHLO (:mod:`jax.export`), callable with jax alone::

    import jax, numpy as np
    step = jax.export.deserialize(bytearray(open("policy.stablehlo", "rb").read()))
    action, carry = step.call(observation, carry)   # [B, n] float32, [B, k, n] float32

The batch dimension is symbolic (any ``B``); the step is lowered for :data:`PLATFORMS`.
"""
from __future__ import annotations

from pathlib import Path

import jax

from uavjax.export import common

PLATFORMS = ("cpu", "cuda")
"""Lowered for both: the same file runs on a CPU host and on an NVIDIA GPU."""


def exported_step(policy, platforms: tuple[str, ...] = PLATFORMS) -> jax.export.Exported:
    """The :func:`uavjax.export.common.step_function` of ``policy``, exported for any batch size."""
    (batch,) = jax.export.symbolic_shape(common.BATCH)
    specs = common.input_specs(policy, batch)
    return jax.export.export(jax.jit(common.step_function(policy)), platforms=platforms)(*specs)


def export_stablehlo(policy, out: Path, platforms: tuple[str, ...] = PLATFORMS) -> list[Path]:
    """Write the serialised step to ``out`` and its sidecar to ``<out>.json``; the paths written."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    exported = exported_step(policy, platforms)
    common.write_file(out, bytes(exported.serialize()))
    meta = common.metadata(policy, "stablehlo", [out.name]) | {
        "platforms": list(exported.platforms),
        "calling_convention_version": exported.calling_convention_version}
    return [out, common.write_sidecar(out, meta)]


def load_stablehlo(path: Path) -> jax.export.Exported:
    """The exported step in ``path`` (``.call(observation[, carry_in])``); needs only jax."""
    return jax.export.deserialize(bytearray(Path(path).read_bytes()))
