"""Reference trajectories for the quadrotor task, scaled for a 30-gram vehicle (issue 14).

Every family here is one shape with different coefficients: per axis ``i``,

    p_i(t) = c_i + A_i sin(w_i t + φ_i) + d_i t

(:class:`Harmonic`: centre ``c``, amplitude ``A``, angular rate ``w``, phase ``φ``, drift ``d``, each
``(3,)``), whose derivatives are analytic to any order; :func:`evaluate` returns position, velocity,
acceleration and jerk (Lee's feedforward uses the jerk). Because the shape is shared, the family can be
drawn per episode without a ``lax.switch``: drawing a family is drawing coefficients.

Families (``build(**params) -> Harmonic``; parameters in m, s, rad, m/s):

* ``hover``: the point ``(x, y, z)``; default ``(0, 0, 1)``.
* ``circle``: ``(cx + R cos(wt + φ), cy + R sin(wt + φ), h)``, ``w = 2π/period``; default R 1,
  period 4 s (speed ``R w`` = 1.57 m/s, acceleration ``R w²`` = 2.47 m/s²), height 1.
* ``helix``: the circle climbing at ``climb`` m/s; default R 1, period 5 s, climb 0.2 m/s.
* ``figure8``: lemniscate of Gerono ``(cx + a sin(wt + φ), cy + (a/2) sin(2wt + 2φ), h)``; default
  scale 1, period 4 s. Peak speed ``√2 a w`` (at the crossing), peak accelerations ``a w²`` (x) and
  ``2 a w²`` (y): 2.22 m/s and 4.93 m/s² at period 4 s, 2.96 m/s and 8.77 m/s² at 3 s, 1.11 m/s and
  1.23 m/s² at 8 s.

The training distribution (:data:`TRAINING_DISTRIBUTION`, :func:`sample_training`) draws the family
uniformly and its parameters uniformly in the ranges listed there (periods 3–8 s, figure-8 scale
0.5–1 m: peak speed up to 2.96 m/s). :data:`EVALUATION_REFERENCES` names the references that the
score tables use, among them the agile (period 3 and 4 s) and slow (8 s) figure-8.

Preview offsets: the observation shows ``p(t + τ_k) - p(t)`` for a few look-ahead times. With
``sin(θ + wτ) = sin θ cos wτ + cos θ sin wτ`` these cost two multiply-adds per axis once ``cos wτ_k``
and ``sin wτ_k`` are known; :func:`preview_basis` computes them once per episode.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp

from uavjax.envs.references import sincos, stack

TWO_PI = 2.0 * math.pi


class Harmonic(NamedTuple):
    """Coefficients of ``p(t) = c + A sin(w t + φ) + d t`` per axis, each ``(..., 3)`` float32."""

    center: jax.Array
    amplitude: jax.Array
    rate: jax.Array
    phase: jax.Array
    drift: jax.Array


class QuadReference(NamedTuple):
    """Target position (m), velocity (m/s), acceleration (m/s²) and jerk (m/s³), each ``(..., 3)``."""

    position: jax.Array
    velocity: jax.Array
    acceleration: jax.Array
    jerk: jax.Array


def evaluate(h: Harmonic, t: jax.Array | float) -> QuadReference:
    """The reference and its first three derivatives at time ``t`` (s; scalar or ``h``'s batch)."""
    t = jnp.asarray(t, jnp.float32)[..., None]
    s, c = sincos(h.rate * t + h.phase)
    aw = h.amplitude * h.rate
    aw2 = aw * h.rate
    return QuadReference(position=h.center + h.amplitude * s + h.drift * t,
                         velocity=aw * c + h.drift,
                         acceleration=-aw2 * s,
                         jerk=-(aw2 * h.rate) * c)


def preview_basis(h: Harmonic, times: tuple[float, ...]) -> tuple[jax.Array, jax.Array]:
    """``(cos(w τ_k), sin(w τ_k))``, each ``(..., K, 3)``, for the look-ahead times ``τ_k`` (s)."""
    tau = jnp.asarray(times, jnp.float32)[:, None]
    s, c = sincos(h.rate[..., None, :] * tau)
    return c, s


def preview_offsets(h: Harmonic, t: jax.Array, times: tuple[float, ...],
                    basis: tuple[jax.Array, jax.Array] | None = None) -> jax.Array:
    """``p(t + τ_k) - p(t)`` for the look-ahead times ``τ_k``: ``(..., K, 3)``, m.

    ``A (sin θ (cos wτ - 1) + cos θ sin wτ) + d τ`` with ``θ = w t + φ``; ``basis`` is
    :func:`preview_basis` (computed here when not given)."""
    cos_wt, sin_wt = preview_basis(h, times) if basis is None else basis
    t = jnp.asarray(t, jnp.float32)[..., None]
    s, c = sincos(h.rate * t + h.phase)
    tau = jnp.asarray(times, jnp.float32)[:, None]
    a = h.amplitude[..., None, :]
    return a * (s[..., None, :] * (cos_wt - 1.0) + c[..., None, :] * sin_wt) + h.drift[..., None, :] * tau


# -- families --------------------------------------------------------------------------------------------
def _harmonic(center, amplitude, rate, phase, drift) -> Harmonic:
    f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    return Harmonic(*(stack(*(f32(x) for x in v)) for v in (center, amplitude, rate, phase, drift)))


def hover(x, y, z) -> Harmonic:
    """Hold the point ``(x, y, z)``."""
    return _harmonic((x, y, z), (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0))


def circle(radius, period, height, phase, center_x, center_y) -> Harmonic:
    """``(cx + R cos(wt + φ), cy + R sin(wt + φ), h)`` with ``w = 2π/period``."""
    w = TWO_PI / jnp.asarray(period, jnp.float32)
    return _harmonic((center_x, center_y, height), (radius, radius, 0), (w, w, 0),
                     (phase + 0.5 * math.pi, phase, 0), (0, 0, 0))


def helix(radius, period, climb, height, phase, center_x, center_y) -> Harmonic:
    """The circle with ``z = h + climb·t``."""
    w = TWO_PI / jnp.asarray(period, jnp.float32)
    return _harmonic((center_x, center_y, height), (radius, radius, 0), (w, w, 0),
                     (phase + 0.5 * math.pi, phase, 0), (0, 0, climb))


def figure8(scale, period, height, phase, center_x, center_y) -> Harmonic:
    """``(cx + a sin(wt + φ), cy + (a/2) sin(2wt + 2φ), h)`` with ``w = 2π/period``."""
    w = TWO_PI / jnp.asarray(period, jnp.float32)
    return _harmonic((center_x, center_y, height), (scale, 0.5 * scale, 0), (w, 2 * w, 0),
                     (phase, 2 * phase, 0), (0, 0, 0))


@dataclasses.dataclass(frozen=True)
class QuadReferenceFamily:
    """A registered family: its coefficient builder, default parameters and parameter checks."""

    name: str
    build: Callable[..., Harmonic]
    defaults: Mapping[str, float]
    positive: tuple[str, ...] = ()
    non_negative: tuple[str, ...] = ()

    def params(self, overrides: Mapping[str, Any] | None = None) -> dict[str, float]:
        """Defaults updated by ``overrides``; an unknown name or a value out of range is a
        ``ValueError`` naming the parameter and what is allowed."""
        overrides = dict(overrides or {})
        unknown = sorted(set(overrides) - set(self.defaults))
        if unknown:
            raise ValueError(f"trajectory {self.name!r} has no parameter(s) {unknown}; "
                             f"its parameters are {sorted(self.defaults)}")
        out = {**self.defaults, **overrides}
        for k in self.positive:
            if not float(out[k]) > 0:
                raise ValueError(f"trajectory {self.name!r}: {k} = {out[k]!r} must be > 0")
        for k in self.non_negative:
            if not float(out[k]) >= 0:
                raise ValueError(f"trajectory {self.name!r}: {k} = {out[k]!r} must be >= 0")
        return out

    def __call__(self, **overrides: Any) -> Harmonic:
        return self.build(**self.params(overrides))


_CIRCLE = dict(radius=1.0, period=4.0, height=1.0, phase=0.0, center_x=0.0, center_y=0.0)
QUADROTOR_REFERENCES: dict[str, QuadReferenceFamily] = {
    "hover": QuadReferenceFamily("hover", hover, dict(x=0.0, y=0.0, z=1.0)),
    "circle": QuadReferenceFamily("circle", circle, _CIRCLE, ("period",), ("radius",)),
    "helix": QuadReferenceFamily("helix", helix, {**_CIRCLE, "period": 5.0, "climb": 0.2},
                                 ("period",), ("radius",)),
    "figure8": QuadReferenceFamily("figure8", figure8, dict(
        scale=1.0, period=4.0, height=1.0, phase=0.0, center_x=0.0, center_y=0.0),
        ("period",), ("scale",)),
}
"""The quadrotor's reference families by name (see the module docstring)."""

FAMILIES: tuple[str, ...] = tuple(QUADROTOR_REFERENCES)


def get_family(name: str) -> QuadReferenceFamily:
    """The family ``name``; an unknown name is an error listing the known ones."""
    try:
        return QUADROTOR_REFERENCES[name]
    except KeyError:
        raise ValueError(f"unknown quadrotor trajectory {name!r}; known: {sorted(QUADROTOR_REFERENCES)}"
                         ) from None


# -- the training distribution and the evaluation references ---------------------------------------------
TRAINING_DISTRIBUTION: dict[str, dict[str, tuple[float, float]]] = {
    "hover": {"x": (-1.0, 1.0), "y": (-1.0, 1.0), "z": (0.5, 2.0)},
    "circle": {"radius": (0.5, 1.5), "period": (3.0, 8.0), "height": (0.5, 2.0),
               "phase": (0.0, TWO_PI), "center_x": (-1.0, 1.0), "center_y": (-1.0, 1.0)},
    "helix": {"radius": (0.5, 1.5), "period": (3.0, 8.0), "climb": (0.0, 0.3),
              "height": (0.5, 1.5), "phase": (0.0, TWO_PI), "center_x": (-1.0, 1.0),
              "center_y": (-1.0, 1.0)},
    "figure8": {"scale": (0.5, 1.0), "period": (3.0, 8.0), "height": (0.5, 2.0),
                "phase": (0.0, TWO_PI), "center_x": (-1.0, 1.0), "center_y": (-1.0, 1.0)},
}
"""Per family, per parameter: the uniform interval drawn in training (every parameter listed)."""

EVALUATION_REFERENCES: dict[str, tuple[str, dict[str, float]]] = {
    "hover": ("hover", {}),
    "circle": ("circle", {}),
    "helix": ("helix", {}),
    "figure8_slow": ("figure8", {"period": 8.0}),
    "figure8": ("figure8", {"period": 4.0}),
    "figure8_agile": ("figure8", {"period": 3.0}),
}
"""The named references of the score tables: ``name -> (family, parameters)`` (defaults otherwise).
``figure8`` (period 4 s) and ``figure8_agile`` (3 s) are the agile figure-8 of issue 14,
``figure8_slow`` its slow one (8 s)."""


def sample_training(key: jax.Array) -> Harmonic:
    """One reference drawn from :data:`TRAINING_DISTRIBUTION`: the family uniformly, then each of its
    parameters uniformly; returns its coefficients (a select over the four families' draws).

    All the numbers come from one ``jax.random.uniform`` call (one random-bits kernel to compile,
    not one per parameter)."""
    sizes = [len(TRAINING_DISTRIBUTION[name]) for name in FAMILIES]
    u = jax.random.uniform(key, (1 + sum(sizes),))
    index = jnp.minimum(jnp.floor(u[0] * len(FAMILIES)), len(FAMILIES) - 1).astype(jnp.int32)
    out, offset = None, 1
    for i, (name, size) in enumerate(zip(FAMILIES, sizes)):
        ranges = TRAINING_DISTRIBUTION[name]
        draws = u[offset:offset + size]
        offset += size
        params = {k: lo + (hi - lo) * draw for (k, (lo, hi)), draw in zip(ranges.items(), draws)}
        h = QUADROTOR_REFERENCES[name].build(**params)
        out = h if out is None else jax.tree.map(lambda a, b: jnp.where(index == i, a, b), h, out)
    return out


def _check_distribution() -> None:
    for name, family in QUADROTOR_REFERENCES.items():
        if set(TRAINING_DISTRIBUTION[name]) != set(family.defaults):
            raise AssertionError(f"TRAINING_DISTRIBUTION[{name!r}] must list every parameter")


_check_distribution()

__all__ = ["EVALUATION_REFERENCES", "FAMILIES", "Harmonic", "QUADROTOR_REFERENCES", "QuadReference",
           "QuadReferenceFamily", "TRAINING_DISTRIBUTION", "circle", "evaluate", "figure8",
           "get_family", "helix", "hover", "preview_basis", "preview_offsets", "sample_training"]
