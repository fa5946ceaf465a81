"""Reference trajectories: pure functions of time with analytic derivatives (docs/task.md §3).

A family is ``fn(t, **params) -> Reference`` on scalar or array ``t`` (result ``t.shape + (3,)``) and
traced parameters (drawable per episode); add one with :func:`register_reference`.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class Reference(NamedTuple):
    """Target position (m), velocity (m/s) and acceleration (m/s²), each ``(..., 3)``."""

    position: jax.Array
    velocity: jax.Array
    acceleration: jax.Array


ReferenceFn = Callable[..., Reference]


@dataclasses.dataclass(frozen=True)
class ReferenceFamily:
    """A registered reference: its function and its default parameters (floats)."""

    name: str
    fn: ReferenceFn
    defaults: Mapping[str, float]

    def params(self, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Defaults updated by ``overrides``; an unknown parameter name is an error naming the known ones."""
        overrides = dict(overrides or {})
        unknown = sorted(set(overrides) - set(self.defaults))
        if unknown:
            raise ValueError(
                f"trajectory {self.name!r} has no parameter(s) {unknown}; "
                f"its parameters are {sorted(self.defaults)}"
            )
        return {**self.defaults, **overrides}

    def __call__(self, t: jax.Array | float, **params: Any) -> Reference:
        return self.fn(jnp.asarray(t, jnp.float32), **self.params(params))


REFERENCES: dict[str, ReferenceFamily] = {}


def register_reference(name: str, **defaults: float) -> Callable[[ReferenceFn], ReferenceFn]:
    """Decorator adding ``fn`` to :data:`REFERENCES` under ``name`` with default parameters."""

    def decorate(fn: ReferenceFn) -> ReferenceFn:
        if name in REFERENCES:
            raise ValueError(f"a reference named {name!r} is already registered")
        REFERENCES[name] = ReferenceFamily(name=name, fn=fn, defaults=dict(defaults))
        return fn

    return decorate


def get_reference(name: str) -> ReferenceFamily:
    """The registered family ``name``; an unknown name is an error listing the known ones."""
    try:
        return REFERENCES[name]
    except KeyError:
        raise ValueError(
            f"unknown trajectory {name!r}; known trajectories: {sorted(REFERENCES)}"
        ) from None


def sincos(angle: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(sin(angle), cos(angle))`` in float32, within 1e-7 for |angle| < 1e4, by a Cody–Waite
    reduction by π/2 and Taylor polynomials: plain multiply-adds that vectorise, where XLA's CPU
    ``sin``/``cos`` dominate the cost of an environment step."""
    x = jnp.asarray(angle, jnp.float32)
    k = jnp.round(x * np.float32(2.0 / np.pi))
    r = x - k * np.float32(1.5703125) - k * np.float32(4.837512969970703125e-4) \
        - k * np.float32(7.549789948768648e-8)
    r2 = r * r
    s = r + r * r2 * (-1 / 6 + r2 * (1 / 120 + r2 * (-1 / 5040 + r2 * (1 / 362880))))
    c = 1 - 0.5 * r2 + r2 * r2 * (1 / 24 + r2 * (-1 / 720 + r2 * (1 / 40320 - r2 / 3628800)))
    quadrant = k.astype(jnp.int32) & 3
    sin = jnp.where(quadrant == 0, s, jnp.where(quadrant == 1, c, jnp.where(quadrant == 2, -s, -c)))
    cos = jnp.where(quadrant == 0, c, jnp.where(quadrant == 1, -s, jnp.where(quadrant == 2, -c, s)))
    return sin, cos


def stack(x: jax.Array, y: jax.Array, z: jax.Array) -> jax.Array:
    """Stack three arrays along a new last axis by selects (``jnp.stack`` transposes the batch on CPU)."""
    x, y, z = (jnp.asarray(a)[..., None] for a in (x, y, z))
    axis = jnp.arange(3)
    return jnp.where(axis == 0, x, jnp.where(axis == 1, y, z))


@register_reference("spiral", radius=3.0, rate=0.3, climb=0.3)
def spiral(t, radius, rate, climb):
    """The paper's spiral: ``(r cos(ωt), r sin(ωt), c t)``; defaults ``r = 3, ω = 0.3, c = 0.3``."""
    s, c = sincos(rate * t)
    zero = jnp.zeros_like(t)
    return Reference(
        position=stack(radius * c, radius * s, climb * t),
        velocity=stack(-radius * rate * s, radius * rate * c, climb + zero),
        acceleration=stack(-radius * rate**2 * c, -radius * rate**2 * s, zero),
    )
