"""The algorithms a run can train and report, in one registry: name, label, column order, variants.

Each entry names the :class:`~uavjax.config.TrainConfig` algorithm it trains (``base``: which actor,
which losses) and the config fields it fixes (``overrides``). The five of the paper come first, in
its column order (Tables 2–7: TD3-LSTM-BC, TD3-BC, TD3-LSTM, TD3, DDPG); a *variant* is one more
entry::

    from uavjax.algorithms import register_algorithm

    register_algorithm("td3_nstep", base="td3", label="TD3 (3-step)", overrides={"n_step": 3},
                       description="TD3 with 3-step TD targets")

after which ``experiments.sweep --algorithms td3 td3_nstep`` trains it into ``DIR/td3_nstep/``, the
evaluation suite finds its policies there and the report gives it a column of its own (after the
paper's five). A variant that needs new math adds one pure function beside its siblings in
:mod:`uavjax.agents` and a ``TrainConfig`` field that selects it.
"""
from __future__ import annotations

import dataclasses
import re
from types import MappingProxyType
from typing import Any, Mapping, Sequence

from uavjax import presets
from uavjax.config import ALGORITHM_TRAITS, ALGORITHMS, TrainConfig
from uavjax.validation import check_known_fields


@dataclasses.dataclass(frozen=True)
class Algorithm:
    """One registered algorithm (see the module docstring)."""

    name: str
    label: str
    base: str
    overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    description: str = ""

    def config(self, *, env: Any = None, overlays: Sequence[str] = (), **fields: Any) -> TrainConfig:
        """The ``TrainConfig`` of this algorithm: its base's preset on ``env``'s task
        (:func:`uavjax.presets.load`), the ``overlays``, ``fields`` (shared settings such as a
        sweep's), then the entry's own ``overrides`` on top."""
        return presets.load(self.base, env=env, overlays=overlays, **{**fields, **self.overrides})

    @property
    def clones_expert(self) -> bool:
        """Whether it needs an expert dataset (behaviour-cloning pre-training)."""
        return ALGORITHM_TRAITS[self.base].behaviour_cloning


_REGISTRY: dict[str, Algorithm] = {}
REGISTRY: Mapping[str, Algorithm] = MappingProxyType(_REGISTRY)
"""Every registered algorithm by name, in report column order (read-only view)."""


def register_algorithm(name: str, *, base: str, label: str, overrides: Mapping[str, Any] | None = None,
                       description: str = "") -> Algorithm:
    """Add an algorithm (a variant of ``base`` with the TrainConfig ``overrides``) to the registry;
    it is reported after those registered before it. ``name`` is also its directory name in a run."""
    if not re.fullmatch(r"[a-z][a-z0-9_]*", name or ""):
        raise ValueError(f"algorithm name {name!r} is invalid: allowed lower-case letters, digits and _")
    if name in _REGISTRY:
        raise ValueError(f"an algorithm named {name!r} is already registered")
    if base not in ALGORITHMS:
        raise ValueError(f"base = {base!r} is invalid: allowed one of {ALGORITHMS}")
    overrides = dict(overrides or {})
    check_known_fields("TrainConfig", TrainConfig, overrides)
    if "algorithm" in overrides:
        raise ValueError("overrides must not set 'algorithm': it is the entry's base")
    entry = Algorithm(name, label, base, MappingProxyType(overrides), description)
    entry.config()  # a bad override value fails now, naming the field
    _REGISTRY[name] = entry
    return entry


def unregister_algorithm(name: str) -> None:
    """Remove a variant (tests; the paper's five stay)."""
    if name in ALGORITHMS:
        raise ValueError(f"{name!r} is one of the paper's algorithms and stays registered")
    _REGISTRY.pop(name, None)


def get(name: str) -> Algorithm:
    """The entry ``name``; an unknown name is an error listing the known ones."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown algorithm {name!r}; known: {list(_REGISTRY)}") from None


def names() -> tuple[str, ...]:
    """Every registered name, in report column order."""
    return tuple(_REGISTRY)


def ordered(selection) -> tuple[str, ...]:
    """The names of ``selection`` in report column order (unknown names raise)."""
    wanted = set(selection)
    for name in wanted:
        get(name)
    return tuple(n for n in _REGISTRY if n in wanted)


def label(name: str) -> str:
    return get(name).label


for _name, _label, _description in (
        ("td3_lstm_bc", "TD3-LSTM-BC", "LSTM actor over the window, cloned from an expert, then TD3 "
                                       "(paper Algorithm 1)"),
        ("td3_bc", "TD3-BC", "MLP actor cloned from an expert, then TD3"),
        ("td3_lstm", "TD3-LSTM", "TD3 with an LSTM actor over the window"),
        ("td3", "TD3", "twin critics, clipped target-policy noise, delayed actor updates"),
        ("ddpg", "DDPG", "one critic, no target smoothing, an actor update every step")):
    register_algorithm(_name, base=_name, label=_label, description=_description)

PAPER_ALGORITHMS: tuple[str, ...] = names()
"""The paper's five, in its column order."""

__all__ = ["Algorithm", "PAPER_ALGORITHMS", "REGISTRY", "get", "label", "names", "ordered",
           "register_algorithm", "unregister_algorithm"]
