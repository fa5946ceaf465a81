"""A distribution of references for training one *general* tracker, and held-out references to test it.

The ``mixture`` family takes a member index ``family`` plus every member's parameters as
``"<member>.<parameter>"`` and ``lax.switch``es, so one program runs any reference (default: the
paper's spiral). :data:`TRAINING_DISTRIBUTION` leaves out the :data:`HELD_OUT_INTERVALS` (the paper's
spiral is never drawn), where the ``validation`` (tuned on) and ``test`` (fixed before any scoring)
sets of :data:`EVALUATION_REFERENCES` lie.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

import jax
import jax.numpy as jnp

from uavjax.envs import reference_families  # noqa: F401  (registers the member families)
from uavjax.envs.references import REFERENCES, Reference, get_reference, register_reference

MIXTURE_MEMBERS: tuple[str, ...] = ("spiral", "circle", "helix", "figure8", "waypoints", "random_smooth")
"""The members of the ``mixture`` family; ``family = i`` selects ``MIXTURE_MEMBERS[i]``."""

REFERENCE_DISTRIBUTIONS: tuple[str, ...] = ("none", "train")


def _mixture_defaults() -> dict[str, float]:
    out = {"family": 0.0}
    for name in MIXTURE_MEMBERS:
        out.update({f"{name}.{k}": float(v) for k, v in get_reference(name).defaults.items()})
    return out


@register_reference("mixture", **_mixture_defaults())
def mixture(t, family, **params):
    """The member ``MIXTURE_MEMBERS[round(family)]`` (clipped) with its ``params["<member>.<name>"]``."""
    branches = []
    for name in MIXTURE_MEMBERS:
        member = get_reference(name)
        member_params = {k: params[f"{name}.{k}"] for k in member.defaults}

        def branch(t, fn=member.fn, p=member_params):
            ref = fn(t, **p)
            return Reference(*(jnp.asarray(x, jnp.float32) for x in ref))

        branches.append(branch)
    index = jnp.clip(jnp.round(jnp.asarray(family, jnp.float32)), 0, len(MIXTURE_MEMBERS) - 1)
    return jax.lax.switch(index.astype(jnp.int32), branches, jnp.asarray(t, jnp.float32))


def mixture_params(family: str, params: Mapping[str, Any] | None = None) -> dict[str, float]:
    """The ``mixture`` parameters that select ``family`` with ``params`` (others at their defaults)."""
    if family not in MIXTURE_MEMBERS:
        raise ValueError(f"family {family!r} is not a mixture member; members: {list(MIXTURE_MEMBERS)}")
    member = get_reference(family).params(params)
    out = _mixture_defaults()
    out["family"] = float(MIXTURE_MEMBERS.index(family))
    out.update({f"{family}.{k}": float(v) for k, v in member.items()})
    return out


def member_of(params: Mapping[str, Any]) -> tuple[str, dict[str, float]]:
    """Inverse of :func:`mixture_params`: ``(family name, its parameters)`` of mixture ``params``."""
    index = min(max(int(round(float(params.get("family", 0.0)))), 0), len(MIXTURE_MEMBERS) - 1)
    name = MIXTURE_MEMBERS[index]
    defaults = get_reference(name).defaults
    return name, {k: float(params.get(f"{name}.{k}", v)) for k, v in defaults.items()}


_TOL = 1e-6  # relative: float32 rounding of a draw


@dataclasses.dataclass(frozen=True)
class Uniform:
    """Uniform on a union of closed intervals (probability proportional to length)."""

    intervals: tuple[tuple[float, float], ...]

    def __init__(self, *intervals: tuple[float, float]):
        object.__setattr__(self, "intervals", tuple((float(a), float(b)) for a, b in intervals))

    def sample(self, key: jax.Array) -> jax.Array:
        lengths = [b - a for a, b in self.intervals]
        u = jax.random.uniform(key, (), maxval=sum(lengths))
        x = jnp.float32(self.intervals[0][0]) + u
        offset = 0.0
        for (a, _), length, (a_next, _) in zip(self.intervals, lengths, self.intervals[1:]):
            offset += length
            x = jnp.where(u >= offset, a_next + (u - offset), x)
        return x

    def contains(self, value: float) -> bool:
        """Within an interval, up to float32 rounding (draws are float32)."""
        return any(a - _TOL * max(1.0, abs(a)) <= value <= b + _TOL * max(1.0, abs(b))
                   for a, b in self.intervals)


@dataclasses.dataclass(frozen=True)
class Integers:
    """Uniform on the integers ``low … high - 1`` (as a float: reference parameters are floats)."""

    low: int
    high: int

    def sample(self, key: jax.Array) -> jax.Array:
        return jax.random.randint(key, (), self.low, self.high).astype(jnp.float32)

    def contains(self, value: float) -> bool:
        return float(value).is_integer() and self.low <= value < self.high


@dataclasses.dataclass(frozen=True)
class Fixed:
    value: float

    def sample(self, key: jax.Array) -> jax.Array:
        del key
        return jnp.float32(self.value)

    def contains(self, value: float) -> bool:
        return abs(value - self.value) <= _TOL * max(1.0, abs(self.value))


_RADIUS = Uniform((1.5, 2.5), (3.5, 4.5))
_RATE = Uniform((0.2, 0.35), (0.45, 0.6))
_PHASE = Uniform((0.0, 2.0 * math.pi))
_CENTRE = Uniform((-1.0, 1.0))
_XY = Uniform((-2.5, 2.5))
_Z = Uniform((0.0, 2.5))

TRAINING_DISTRIBUTION: dict[str, dict[str, Any]] = {
    "spiral": {"radius": _RADIUS, "rate": _RATE, "climb": Uniform((0.1, 0.4))},
    "circle": {"radius": _RADIUS, "rate": _RATE, "phase": _PHASE, "center_x": _CENTRE,
               "center_y": _CENTRE, "height": Uniform((0.0, 2.0))},
    "helix": {"radius": _RADIUS, "rate": _RATE, "climb": Uniform((0.1, 0.4)), "phase": _PHASE,
              "center_x": _CENTRE, "center_y": _CENTRE, "height": Uniform((0.0, 1.0))},
    "figure8": {"scale": Uniform((1.0, 2.0), (3.0, 4.0)), "rate": _RATE,
                "height": Uniform((0.5, 2.0)), "climb": Uniform((0.0, 0.1))},
    "waypoints": {"hold": Uniform((1.0, 3.0)), "move": Uniform((2.5, 2.75), (3.25, 4.0)),
                  **{f"{c}{j}": (_Z if c == "z" else _XY) for j in range(4) for c in "xyz"}},
    "random_smooth": {"seed": Integers(0, 2**20), "amplitude": Uniform((1.0, 2.0)),
                      "amplitude_z": Uniform((0.25, 0.75)), "min_rate": Fixed(0.1),
                      "max_rate": Fixed(0.6), "start_x": Fixed(0.0), "start_y": Fixed(0.0),
                      "start_z": Fixed(0.0)},
}
"""Per member, per parameter: the training distribution (every parameter of every member is listed)."""

HELD_OUT_INTERVALS: dict[str, dict[str, tuple[float, float]]] = {
    "spiral": {"radius": (2.5, 3.5), "rate": (0.35, 0.45)},
    "circle": {"radius": (2.5, 3.5), "rate": (0.35, 0.45)},
    "helix": {"radius": (2.5, 3.5), "rate": (0.35, 0.45)},
    "figure8": {"scale": (2.0, 3.0), "rate": (0.35, 0.45)},
    "waypoints": {"move": (2.75, 3.25)},
    "random_smooth": {"seed": (2**20, 2**24)},
}
"""Open intervals no training episode draws (documentation; :func:`in_training_support` decides)."""

EVALUATION_SETS: tuple[str, ...] = ("default", "validation", "test")
"""The evaluation sets of every family in :data:`EVALUATION_REFERENCES`."""

EVALUATION_REFERENCES: dict[str, dict[str, dict[str, float]]] = {
    "spiral": {"default": {},
               "validation": {"radius": 3.0, "rate": 0.4, "climb": 0.2},
               "test": {"radius": 2.7, "rate": 0.37, "climb": 0.15}},
    "circle": {"default": {},
               "validation": {"radius": 3.0, "rate": 0.4, "height": 1.0},
               "test": {"radius": 3.3, "rate": 0.43, "height": 1.5}},
    "helix": {"default": {},
              "validation": {"radius": 3.0, "rate": 0.4, "climb": 0.25},
              "test": {"radius": 2.6, "rate": 0.42, "climb": 0.3}},
    "figure8": {"default": {},
                "validation": {"scale": 2.5, "rate": 0.4},
                "test": {"scale": 2.2, "rate": 0.38}},
    "waypoints": {"default": {},
                  "validation": {"hold": 1.5, "move": 3.0, "x0": 0.0, "y0": 0.0, "z0": 1.0, "x1": -2.0,
                                 "y1": 1.0, "z1": 1.5, "x2": 1.0, "y2": -2.0, "z2": 2.0, "x3": 2.0,
                                 "y3": 2.0, "z3": 0.5},
                  "test": {"hold": 2.5, "move": 2.9, "x0": 0.5, "y0": -1.0, "z0": 0.5, "x1": 2.0,
                           "y1": 0.5, "z1": 2.0, "x2": -1.5, "y2": 2.0, "z2": 1.0, "x3": -2.0,
                           "y3": -1.5, "z3": 1.5}},
    "random_smooth": {"default": {},
                      "validation": {"seed": float(2**20 + 12345)},
                      "test": {"seed": float(2**20 + 777777)}},
}
"""Per family: the ``default`` parameters and the ``validation`` and ``test`` sets (others at the
family's defaults), the latter two in the held-out intervals. The defaults of spiral, figure8 and
waypoints are held out too; those of circle, helix and random_smooth lie inside the training support."""


def evaluation_references(which: tuple[str, ...] = EVALUATION_SETS) -> list[tuple[str, str, dict]]:
    """``[(name, family, params)]`` of :data:`EVALUATION_REFERENCES` (e.g. ``"helix/test"``)."""
    unknown = [w for w in which if w not in EVALUATION_SETS]
    if unknown:
        raise ValueError(f"unknown evaluation set(s) {unknown}; known: {list(EVALUATION_SETS)}")
    out = []
    for family in MIXTURE_MEMBERS:
        for kind in which:
            out.append((f"{family}/{kind}", family,
                        get_reference(family).params(EVALUATION_REFERENCES[family][kind])))
    return out


def in_training_support(family: str, params: Mapping[str, Any] | None = None) -> bool:
    """Whether ``family`` with ``params`` (defaults for the rest) can be drawn in training."""
    full = get_reference(family).params(params)
    return all(TRAINING_DISTRIBUTION[family][k].contains(float(v)) for k, v in full.items())


def sample_training_params(key: jax.Array) -> dict[str, jax.Array]:
    """One draw of the ``mixture`` parameters from the training distribution (float32 scalars)."""
    names = [(m, k) for m in MIXTURE_MEMBERS for k in TRAINING_DISTRIBUTION[m]]
    family_key, key = jax.random.split(key)
    keys = jax.random.split(key, len(names))
    out = {"family": jax.random.randint(family_key, (), 0, len(MIXTURE_MEMBERS)).astype(jnp.float32)}
    for (member, k), sub in zip(names, keys):
        out[f"{member}.{k}"] = TRAINING_DISTRIBUTION[member][k].sample(sub)
    return out


def _check_distribution() -> None:
    for name in MIXTURE_MEMBERS:
        if set(TRAINING_DISTRIBUTION[name]) != set(REFERENCES[name].defaults):
            raise AssertionError(f"TRAINING_DISTRIBUTION[{name!r}] must list every parameter")


_check_distribution()

__all__ = ["EVALUATION_REFERENCES", "EVALUATION_SETS", "HELD_OUT_INTERVALS", "MIXTURE_MEMBERS",
           "REFERENCE_DISTRIBUTIONS", "TRAINING_DISTRIBUTION", "evaluation_references", "in_training_support", "member_of",
           "mixture", "mixture_params", "sample_training_params"]
