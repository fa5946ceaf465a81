"""The checks every configuration and argument shares, with one error form: a
:class:`~uavjax.errors.ConfigError` naming owner, field, value and what is allowed
(``TrainConfig.batch_size = 300 is invalid: allowed <= ...``). Number checks refuse bools."""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Iterable, Mapping, NoReturn

import numpy as np

from uavjax.errors import ConfigError

Check = Callable[[bool, str, Any, str], None]
"""``check(ok, field, value, allowed)``: raise the owner's error unless ``ok``."""


def is_number(value: Any, *, numpy: bool = False) -> bool:
    """A Python int or float, not a bool (with ``numpy``: numpy scalars too)."""
    kinds = (int, float, np.integer, np.floating) if numpy else (int, float)
    return isinstance(value, kinds) and not isinstance(value, (bool, np.bool_))


def is_finite_number(value: Any, *, numpy: bool = False) -> bool:
    """:func:`is_number` and finite."""
    return is_number(value, numpy=numpy) and math.isfinite(value)


def is_integer(value: Any, minimum: int | None = None, *, numpy: bool = False) -> bool:
    """A Python int (with ``numpy``: numpy integers too), not a bool, at least ``minimum``."""
    kinds = (int, np.integer) if numpy else int
    ok = isinstance(value, kinds) and not isinstance(value, (bool, np.bool_))
    return ok and (minimum is None or value >= minimum)


PARAMETER_PAIRS = "a mapping of parameter names to finite numbers, or (name, number) pairs"
"""What :func:`parameter_pairs` accepts, for the error message."""


def parameter_pairs(params: Any) -> tuple[tuple[str, float], ...] | None:
    """Named parameters in the one stored form, ``((name, float), ...)`` (a mapping sorted), or ``None``."""
    try:
        if isinstance(params, Mapping):
            params = tuple(sorted(params.items()))
        pairs = tuple((str(k), float(v)) for k, v in params)
    except (TypeError, ValueError):
        return None
    return pairs if all(math.isfinite(v) for _, v in pairs) else None


def fail(owner: str, field: str, value: Any, allowed: str) -> NoReturn:
    """Raise the error for ``owner.field = value`` (``allowed``: what would have been accepted)."""
    raise ConfigError(f"{owner}.{field} = {value!r} is invalid: allowed {allowed}")


def checker(owner: str) -> Check:
    """``check(ok, field, value, allowed)`` for the fields of ``owner``."""

    def check(ok: bool, field: str, value: Any, allowed: str) -> None:
        if not ok:
            fail(owner, field, value, allowed)

    return check


def known_fields(cls: type) -> set[str]:
    """The field names of the dataclass ``cls``."""
    return {f.name for f in dataclasses.fields(cls)}


def check_known_fields(owner: str, cls: type, given: Iterable[str]) -> None:
    """Raise unless every name in ``given`` is a field of the dataclass ``cls`` (listing the known ones)."""
    known = known_fields(cls)
    unknown = sorted(set(given) - known)
    if unknown:
        raise ConfigError(f"unknown {owner} field(s) {unknown}; known fields: {sorted(known)}")


__all__ = ["Check", "check_known_fields", "checker", "fail", "is_finite_number", "is_integer",
           "is_number", "known_fields"]
