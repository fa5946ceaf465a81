"""Extra studies beyond the paper's experiments, one file each, all on one protocol.

A study module defines

* ``Args``: a frozen dataclass of the arguments that define the study (its field docstrings are the
  command line's help);
* ``run(args, out, *, resume=True, overwrite=False, log=print) -> dict``: run it into the directory
  ``out`` (training through :func:`uavjax.runner.run_training`, so with checkpoints, resume and the
  non-finite stop), write ``out/<name>.json`` (the returned data, with the arguments under ``args``)
  and ``out/<name>.md``, and return the data;
* ``section(data) -> str``: the study's section of a sweep's ``report.md``, rendered from that JSON;
* ``describe(args) -> str``: one line saying what will run;
* ``main(argv)``: its command line, ``python -m experiments.studies.<name>``.

:data:`REGISTRY` lists them; ``experiments.sweep --studies NAME …`` runs them after the paper's
experiments and the report gets one section per study, in the order given.
"""
from __future__ import annotations

import dataclasses
import importlib
import json
import typing
from types import ModuleType
from typing import Any

from uavjax.errors import UsageError
from uavjax.io import to_jsonable

REGISTRY: dict[str, str] = {
    "general_tracker": "experiments.studies.general_tracker",
    "ablation": "experiments.studies.ablation",
    "learner": "experiments.studies.learner",
    "quadrotor": "experiments.studies.quadrotor",
}
"""Study name → its module (imported when needed: a study's imports are its own)."""


def get(name: str) -> ModuleType:
    """The module of study ``name``; an unknown name is a :class:`UsageError` listing the known ones."""
    if name not in REGISTRY:
        raise UsageError(f"unknown study {name!r}; known: {list(REGISTRY)}")
    return importlib.import_module(REGISTRY[name])


def output_file(name: str) -> str:
    """The result file of a study in its directory (``<name>.json``)."""
    return f"{name}.json"


def args_dict(args: Any) -> dict:
    """A study's ``Args`` as JSON data (what its result file and the sweep's marker store)."""
    return json.loads(json.dumps(to_jsonable(dataclasses.asdict(args))))


def args_from_dict(cls: type, d: dict) -> Any:
    """``cls`` (an ``Args`` dataclass) from :func:`args_dict`'s output or a preset's sizes (lists
    become tuples); an unknown field is a :class:`UsageError` naming it."""
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise UsageError(f"unknown argument(s) {unknown} of {cls.__module__}; known: {sorted(known)}")
    hints = typing.get_type_hints(cls)
    values = {k: tuple(v) if isinstance(v, list) and "tuple" in str(hints[k]) else v for k, v in d.items()}
    return cls(**values)


def resolve(name: str, sizes: dict) -> dict:
    """Every argument of study ``name`` (``sizes`` over its defaults) as stored in its result and in
    the sweep's marker (the study's ``study_args`` when it resolves more, e.g. a default episode count)."""
    module = get(name)
    try:
        args = args_from_dict(module.Args, sizes)
    except TypeError as e:
        raise UsageError(f"study {name}: bad arguments {sizes}: {e}") from None
    return getattr(module, "study_args", args_dict)(args)


def sections(results: dict[str, dict]) -> list[str]:
    """The report sections of ``{study name: its loaded result JSON}``, in that order."""
    return [get(name).section(data) for name, data in results.items()]


__all__ = ["REGISTRY", "args_dict", "args_from_dict", "get", "output_file", "resolve", "sections"]
