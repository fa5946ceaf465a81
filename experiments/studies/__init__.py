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
* ``main(argv)``: its command line, ``python -m experiments.studies.<name>``: an ``Options``
  (a :class:`StudyOptions` with ``out`` and ``args: Args``) run by :func:`command_line`.

:data:`REGISTRY` lists them; ``experiments.sweep --studies NAME …`` runs them after the paper's
experiments and the report gets one section per study, in the order given.
"""
from __future__ import annotations

import dataclasses
import importlib
import json
import sys
import typing
from types import ModuleType
from typing import Any, Callable, Sequence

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


@dataclasses.dataclass(kw_only=True)
class StudyOptions:
    """The options of every study's command line; a study's ``Options`` adds ``out`` (its default
    directory) and ``args`` (its ``Args``, flattened into the command line)."""

    resume: bool = True
    """continue every training from its latest checkpoint (--no-resume starts over)"""
    overwrite: bool = False
    """replace trainings of another configuration found in OUT"""


def command_line(options_cls: type, argv: Sequence[str] | None, *, prog: str, description: str,
                 run: Callable[..., dict], render: Callable[[dict], str], passed: Sequence[str] = ()) -> int:
    """A study's ``main``: parse ``argv`` into ``options_cls``, ``run(options.args, options.out,
    resume=…, overwrite=…, log=…)`` (plus each option named in ``passed``), print ``render(data)``
    (progress goes to stderr); the exit status of :func:`experiments.cli.run_main`."""
    from experiments.cli import run_main

    def body(options) -> int:
        data = run(options.args, options.out, resume=options.resume, overwrite=options.overwrite,
                   log=lambda s: print(s, file=sys.stderr, flush=True),
                   **{name: getattr(options, name) for name in passed})
        print(render(data))
        return 0

    return run_main(options_cls, argv, body, prog=prog, description=description)


__all__ = ["REGISTRY", "StudyOptions", "args_dict", "args_from_dict", "command_line", "get", "output_file",
           "resolve", "sections"]
