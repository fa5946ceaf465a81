"""Reference trajectories for the quadrotor task, scaled for a 30-gram vehicle (docs/quadrotor.md).

Every family is one shape with different coefficients (:class:`Harmonic`), per axis ``i``::

    p_i(t) = c_i + r(t) A_i sin(w_i t + φ_i) + d_i ρ(t),   r(t) = s(t/T),   ρ(t) = ∫₀ᵗ r

with the blend ``s(τ) = 35τ⁴ - 84τ⁵ + 70τ⁶ - 20τ⁷`` on [0, 1] (1 after; ``T = 0``: ``r = 1``), whose
first three derivatives vanish at both ends: the reference starts at rest with a continuous jerk (the
ramp adds up to about ``6.5 A/T²``). Drawing a family per episode is drawing coefficients. The
figure-8 is a lemniscate of Gerono (peak speed ``√2 a w``, accelerations ``a w²``, ``2 a w²``).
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
    """Coefficients of ``p(t) = c + r(t) A sin(w t + φ) + d ρ(t)``, ``(..., 3)`` each, and ``ramp`` (s)."""

    center: jax.Array
    amplitude: jax.Array
    rate: jax.Array
    phase: jax.Array
    drift: jax.Array
    ramp: jax.Array


class QuadReference(NamedTuple):
    """Target position (m), velocity (m/s), acceleration (m/s²) and jerk (m/s³), each ``(..., 3)``."""

    position: jax.Array
    velocity: jax.Array
    acceleration: jax.Array
    jerk: jax.Array


def ramp_terms(ramp: jax.Array, t: jax.Array) -> tuple[jax.Array, ...]:
    """``(r, dr, d2r, d3r, ρ)`` at ``t`` for the ramp time ``ramp`` (broadcasting): ``ρ = T (7τ⁵ -
    14τ⁶ + 10τ⁷ - 2.5τ⁸)`` during the ramp, ``t - T/2`` after; ``(1, 0, 0, 0, t)`` when ``T = 0``."""
    ramp = jnp.asarray(ramp, jnp.float32)
    t = jnp.asarray(t, jnp.float32)
    on = ramp > 0
    big_t = jnp.where(on, ramp, 1.0)
    inside = t < big_t
    tau = jnp.clip(t / big_t, 0.0, 1.0)
    t2 = tau * tau
    u = 1.0 - tau
    r = t2 * t2 * (35.0 + tau * (-84.0 + tau * (70.0 - 20.0 * tau)))
    r1 = 140.0 * t2 * tau * u * u * u / big_t
    r2 = 420.0 * t2 * u * u * (1.0 - 2.0 * tau) / (big_t * big_t)
    r3 = 840.0 * tau * (1.0 + tau * (-6.0 + tau * (10.0 - 5.0 * tau))) / (big_t * big_t * big_t)
    rho = jnp.where(inside, big_t * t2 * t2 * tau * (7.0 + tau * (-14.0 + tau * (10.0 - 2.5 * tau))),
                    t - 0.5 * big_t)
    zero = jnp.zeros_like(r)
    return (jnp.where(on, r, 1.0), jnp.where(on, r1, zero), jnp.where(on, r2, zero),
            jnp.where(on, r3, zero), jnp.where(on, rho, t))


def evaluate(h: Harmonic, t: jax.Array | float) -> QuadReference:
    """The reference and its first three derivatives at time ``t`` (s; scalar or ``h``'s batch)."""
    t = jnp.asarray(t, jnp.float32)
    r, r1, r2, r3, rho = (x[..., None] for x in ramp_terms(h.ramp, t))
    s, c = sincos(h.rate * t[..., None] + h.phase)
    a, w = h.amplitude, h.rate
    return QuadReference(
        position=h.center + a * r * s + h.drift * rho,
        velocity=a * (r1 * s + r * w * c) + h.drift * r,
        acceleration=a * (r2 * s + 2.0 * r1 * w * c - r * w * w * s) + h.drift * r1,
        jerk=a * (r3 * s + 3.0 * r2 * w * c - 3.0 * r1 * w * w * s - r * w * w * w * c) + h.drift * r2)


def preview_basis(h: Harmonic, times: tuple[float, ...]) -> tuple[jax.Array, jax.Array]:
    """``(cos(w τ_k), sin(w τ_k))``, each ``(..., K, 3)``, for the look-ahead times ``τ_k`` (s)."""
    tau = jnp.asarray(times, jnp.float32)[:, None]
    s, c = sincos(h.rate[..., None, :] * tau)
    return c, s


def preview_offsets(h: Harmonic, t: jax.Array, times: tuple[float, ...],
                    basis: tuple[jax.Array, jax.Array] | None = None) -> jax.Array:
    """``p(t + τ_k) - p(t)``, ``(..., K, 3)`` m: ``A (r(t+τ) (sin θ cos wτ + cos θ sin wτ) - r(t) sin θ)
    + d (ρ(t+τ) - ρ(t))`` with ``θ = w t + φ``; ``basis`` from :func:`preview_basis` if not given."""
    cos_wt, sin_wt = preview_basis(h, times) if basis is None else basis
    t = jnp.asarray(t, jnp.float32)
    tau = jnp.asarray(times, jnp.float32)
    s, c = sincos(h.rate * t[..., None] + h.phase)
    r0, _, _, _, rho0 = ramp_terms(h.ramp, t)
    rk, _, _, _, rhok = ramp_terms(h.ramp[..., None], t[..., None] + tau)    # (..., K)
    a = h.amplitude[..., None, :]
    moved = rk[..., None] * (s[..., None, :] * cos_wt + c[..., None, :] * sin_wt)
    return (a * (moved - r0[..., None, None] * s[..., None, :])
            + h.drift[..., None, :] * (rhok - rho0[..., None])[..., None])


def _harmonic(center, amplitude, rate, phase, drift, ramp=0.0) -> Harmonic:
    f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    vectors = [stack(*(f32(x) for x in v)) for v in (center, amplitude, rate, phase, drift)]
    return Harmonic(*vectors, ramp=f32(ramp))


def hover(x, y, z) -> Harmonic:
    """Hold the point ``(x, y, z)``."""
    return _harmonic((x, y, z), (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0))


def circle(radius, period, height, phase, center_x, center_y, ramp) -> Harmonic:
    """``(cx + R cos(wt + φ), cy + R sin(wt + φ), h)`` with ``w = 2π/period`` (radius ramped)."""
    w = TWO_PI / jnp.asarray(period, jnp.float32)
    return _harmonic((center_x, center_y, height), (radius, radius, 0), (w, w, 0),
                     (phase + 0.5 * math.pi, phase, 0), (0, 0, 0), ramp)


def helix(radius, period, climb, height, phase, center_x, center_y, ramp) -> Harmonic:
    """The circle with ``z = h + climb·ρ(t)``."""
    w = TWO_PI / jnp.asarray(period, jnp.float32)
    return _harmonic((center_x, center_y, height), (radius, radius, 0), (w, w, 0),
                     (phase + 0.5 * math.pi, phase, 0), (0, 0, climb), ramp)


def figure8(scale, period, height, phase, center_x, center_y, ramp) -> Harmonic:
    """``(cx + a sin(wt + φ), cy + (a/2) sin(2wt + 2φ), h)`` with ``w = 2π/period``."""
    w = TWO_PI / jnp.asarray(period, jnp.float32)
    return _harmonic((center_x, center_y, height), (scale, 0.5 * scale, 0), (w, 2 * w, 0),
                     (phase, 2 * phase, 0), (0, 0, 0), ramp)


@dataclasses.dataclass(frozen=True)
class QuadReferenceFamily:
    """A registered family: its coefficient builder, default parameters and parameter checks."""

    name: str
    build: Callable[..., Harmonic]
    defaults: Mapping[str, float]
    positive: tuple[str, ...] = ()
    non_negative: tuple[str, ...] = ()

    def params(self, overrides: Mapping[str, Any] | None = None) -> dict[str, float]:
        """Defaults updated by ``overrides``; an unknown name or an out-of-range value is a ``ValueError``."""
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


_CIRCLE = dict(radius=1.0, period=4.0, height=1.0, phase=0.0, center_x=0.0, center_y=0.0, ramp=0.0)
QUADROTOR_REFERENCES: dict[str, QuadReferenceFamily] = {
    "hover": QuadReferenceFamily("hover", hover, dict(x=0.0, y=0.0, z=1.0)),
    "circle": QuadReferenceFamily("circle", circle, _CIRCLE, ("period",), ("radius", "ramp")),
    "helix": QuadReferenceFamily("helix", helix, {**_CIRCLE, "period": 5.0, "climb": 0.2},
                                 ("period",), ("radius", "ramp")),
    "figure8": QuadReferenceFamily("figure8", figure8, dict(
        scale=1.0, period=4.0, height=1.0, phase=0.0, center_x=0.0, center_y=0.0, ramp=0.0),
        ("period",), ("scale", "ramp")),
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


_PLACE = {"phase": (0.0, TWO_PI), "center_x": (-1.0, 1.0), "center_y": (-1.0, 1.0), "ramp": (2.0, 4.0)}
TRAINING_DISTRIBUTION: dict[str, dict[str, tuple[float, float]]] = {
    "hover": {"x": (-1.0, 1.0), "y": (-1.0, 1.0), "z": (0.5, 2.0)},
    "circle": {"radius": (0.5, 1.5), "period": (3.0, 8.0), "height": (0.5, 2.0), **_PLACE},
    "helix": {"radius": (0.5, 1.5), "period": (3.0, 8.0), "climb": (0.0, 0.3),
              "height": (0.5, 1.5), **_PLACE},
    "figure8": {"scale": (0.5, 1.0), "period": (3.0, 8.0), "height": (0.5, 2.0), **_PLACE},
}
"""Per family, per parameter: the uniform interval drawn in training (every parameter listed); the
ramp is drawn in its interval with probability 1 - :data:`NO_RAMP_PROBABILITY`, else it is 0 (the
reference starts at full speed)."""

NO_RAMP_PROBABILITY = 0.25

EVALUATION_RAMP = 3.0
"""s: the ramp of every moving evaluation reference. A shorter one makes the start harder than the
motion: the period-3 s figure-8 peaks at 13.4 m/s² with a 1 s ramp, 9.6 with 3 s (9.3 without)."""

EVALUATION_REFERENCES: dict[str, tuple[str, dict[str, float]]] = {
    "hover": ("hover", {}),
    "circle": ("circle", {"ramp": EVALUATION_RAMP}),
    "helix": ("helix", {"ramp": EVALUATION_RAMP}),
    "figure8_slow": ("figure8", {"period": 8.0, "ramp": EVALUATION_RAMP}),
    "figure8": ("figure8", {"period": 4.0, "ramp": EVALUATION_RAMP}),
    "figure8_agile": ("figure8", {"period": 3.0, "ramp": EVALUATION_RAMP}),
}
"""The named references of the score tables: ``name -> (family, parameters)``. The figure-8 at
period 4 s, its agile (3 s) and slow (8 s) versions; the moving ones ramp in over
:data:`EVALUATION_RAMP` s from rest (:func:`evaluation_references` ``(steady=True)``: no ramp)."""


def evaluation_references(steady: bool = False) -> dict[str, Harmonic]:
    """Name → coefficients of :data:`EVALUATION_REFERENCES` (``steady``: ramps off)."""
    out = {}
    for name, (family, params) in EVALUATION_REFERENCES.items():
        params = {**params, "ramp": 0.0} if steady and "ramp" in params else params
        out[name] = get_family(family)(**params)
    return out


def sample_training(key: jax.Array, families: tuple[str, ...] = FAMILIES) -> Harmonic:
    """One reference drawn from :data:`TRAINING_DISTRIBUTION` (one uniform draw; layout fixed)."""
    sizes = [len(TRAINING_DISTRIBUTION[name]) for name in FAMILIES]
    u = jax.random.uniform(key, (2 + sum(sizes),))
    chosen = jnp.minimum(jnp.floor(u[0] * len(families)), len(families) - 1).astype(jnp.int32)
    index = jnp.asarray([FAMILIES.index(f) for f in families], jnp.int32)[chosen]
    ramped = u[1] >= NO_RAMP_PROBABILITY
    out, offset = None, 2
    for i, (name, size) in enumerate(zip(FAMILIES, sizes)):
        ranges = TRAINING_DISTRIBUTION[name]
        draws = u[offset:offset + size]
        offset += size
        params = {k: lo + (hi - lo) * draw for (k, (lo, hi)), draw in zip(ranges.items(), draws)}
        if "ramp" in params:
            params["ramp"] = jnp.where(ramped, params["ramp"], 0.0)
        h = QUADROTOR_REFERENCES[name].build(**params)
        out = h if out is None else jax.tree.map(lambda a, b: jnp.where(index == i, a, b), h, out)
    return out


def _check_distribution() -> None:
    for name, family in QUADROTOR_REFERENCES.items():
        if set(TRAINING_DISTRIBUTION[name]) != set(family.defaults):
            raise AssertionError(f"TRAINING_DISTRIBUTION[{name!r}] must list every parameter")


_check_distribution()

__all__ = ["EVALUATION_RAMP", "EVALUATION_REFERENCES", "FAMILIES", "Harmonic", "NO_RAMP_PROBABILITY",
           "QUADROTOR_REFERENCES",
           "QuadReference", "QuadReferenceFamily", "TRAINING_DISTRIBUTION", "circle", "evaluate",
           "evaluation_references", "figure8", "get_family", "helix", "hover", "preview_basis",
           "preview_offsets", "ramp_terms", "sample_training"]
