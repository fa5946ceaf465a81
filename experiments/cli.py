"""What the command lines share: tyro parsing, flags generated from the configs, one error form,
the exit status and the XLA flags.

* :func:`parse`: tyro reports a bad flag (``--num-envs abc``, an unknown option, a missing ``--out``)
  in a framed box of ten lines with the flag's help; :func:`parse` prints the box's message as one
  line instead, the same form as the config errors (``error: TrainConfig.batch_size = ... is
  invalid: allowed ...``), and exits with status 2. ``--help`` prints as usual, the help of every
  flag taken from the field's docstring (or, for the generated flags, from the config's
  ``Attributes`` block).
* :func:`config_flags`: a plain dataclass with a config's fields for tyro to fill (no validation,
  so that the config's own validation runs afterwards and its error is ours to print).
* :func:`run_main`: every error as one line ``error: ...`` and its :func:`exit_status` (2: bad
  arguments, 1: the run failed).
* :func:`default_xla_flags`: set before jax starts its backend.

This module imports nothing heavy (no jax), so that a command line can call
:func:`default_xla_flags` before anything else.
"""
from __future__ import annotations

import contextlib
import dataclasses
import io
import os
import re
import sys
import typing
from typing import Annotated, Any, Optional, Sequence

FAST_COMPILE = "--xla_backend_optimization_level=1"
"""Level 1 compiles the training programs 2-3x faster than XLA's default on the project's CPU and
gave the same figures at the same speed (docs/benchmarks.md)."""


def host_devices_flag(argv: Sequence[str] | None = None) -> str:
    """``--xla_force_host_platform_device_count=N``: N XLA CPU devices, so that the runner splits the
    seeds over them (:mod:`uavjax.programs`); without it XLA runs a vmapped training program of
    small matrices on about one core. N is ``--devices N`` (or ``--devices=N``) in ``argv`` (default
    ``sys.argv``), read before the command line is parsed because XLA reads the flag when jax starts
    its backend; without it, the machine's core count."""
    argv = list(sys.argv[1:] if argv is None else argv)
    count = os.cpu_count() or 1
    for i, arg in enumerate(argv):
        value = arg.split("=", 1)[1] if arg.startswith("--devices=") else (
            argv[i + 1] if arg == "--devices" and i + 1 < len(argv) else None)
        if value is not None and value.isdigit() and int(value) >= 1:
            count = int(value)
    return f"--xla_force_host_platform_device_count={count}"


def check_devices(devices: int | None) -> None:
    """Refuse a ``--devices`` that is not a count or that did not take effect (jax started with
    another number of CPU devices: XLA_FLAGS of the user's own, or a call in a running process)."""
    if devices is None:
        return
    from uavjax.errors import UsageError
    from uavjax.validation import is_integer

    if not is_integer(devices, 1):
        raise UsageError(f"--devices = {devices} is invalid: allowed an integer >= 1")
    import jax

    if jax.default_backend() == "cpu" and jax.local_device_count() != devices:
        raise UsageError(f"--devices {devices} could not take effect: jax started with "
                         f"{jax.local_device_count()} CPU device(s) (XLA_FLAGS sets "
                         "--xla_force_host_platform_device_count; run the command as python -m …)")


def default_xla_flags(*flags: str) -> None:
    """Add each ``--name=value`` of ``flags`` (default: :data:`FAST_COMPILE`) to ``XLA_FLAGS`` unless
    ``XLA_FLAGS`` already chooses that name (the user's setting wins). Call before jax computes
    anything."""
    current = os.environ.get("XLA_FLAGS", "")
    for flag in flags or (FAST_COMPILE,):
        name = flag.lstrip("-").split("=", 1)[0]
        if name not in current:
            current = f"{current} {flag}".strip()
    os.environ["XLA_FLAGS"] = current

_FRAME = "╭╮╰╯│─━┃┏┓┗┛"


def one_line(text: str) -> str:
    """All whitespace runs of ``text`` as single spaces."""
    return " ".join(str(text).split())


def box_message(box: str) -> str:
    """The message of a tyro/rich error box as one line: its title and the lines before the box's
    first separator (the flag's help text and the "see --help" hint follow it and are left out).
    Rich draws the box with Unicode frames, or, in some terminals (and once some libraries are
    imported), as plain lines with a ``----`` rule under the title: both are read."""
    title, segments = None, [[]]
    for raw in box.splitlines():
        line = raw.strip()
        if not line:
            continue
        if line[0] in "╭┏":
            title = line.strip(_FRAME + " ") or None
            continue
        if line[0] in "╰┗":
            break
        inner = line.strip("│┃|").strip()
        if not inner.strip("─━-=+ "):
            segments.append([])  # a separator line
        else:
            segments[-1].append(inner)
    segments = [g for g in segments if g]
    if title is None and len(segments) >= 2 and len(segments[0]) == 1:
        title, segments = segments[0][0], segments[1:]  # the plain form: title, rule, message
    message = one_line(" ".join(segments[0])) if segments else ""
    lead = [w.strip(":,.").lower() for w in message.split()[:3]]
    if title and title.lower().split()[-1] not in lead:  # "Required options: Missing from …"
        message = f"{title}: {message}" if message else title
    if "- <class 'NoneType'>" in message and "no type matching" in message:  # an Optional flag
        message = message[:message.index("no type matching")] + message.rsplit(">: ", 1)[-1]
    return message or one_line(box)


def parse(cls: Any, argv: Sequence[str] | None, *, prog: str, description: str) -> Any:
    """``tyro.cli(cls, ...)``, with a parse error printed as one line ``error: ...`` (exit 2)."""
    import tyro

    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            options = tyro.cli(cls, args=argv, prog=prog, description=description)
    except SystemExit as e:
        if e.code in (0, None):
            sys.stderr.write(err.getvalue())
            raise
        print(f"error: {box_message(err.getvalue())} (see {prog} --help)", file=sys.stderr)
        raise SystemExit(2) from None
    sys.stderr.write(err.getvalue())  # warnings printed while parsing, passed through
    return options




def attribute_docs(cls) -> dict[str, str]:
    """``name: text`` entries of a Google-style ``Attributes`` block of ``cls``'s docstring
    (``a, b, c:`` and ``a … b:`` entries too; the block runs to the end of the docstring). A docstring
    without such a block (e.g. ``QuadrotorConfig``'s, in themed paragraphs) is read whole."""
    doc = cls.__doc__ or ""
    names = [f.name for f in dataclasses.fields(cls)]
    out: dict[str, str] = {}
    current: list[str] = []
    in_block = not re.search(r"^\s*Attributes\b.*:\s*$", doc, re.M)
    for line in doc.splitlines():
        if re.match(r"\s*Attributes\b.*:\s*$", line):
            in_block = True
            continue
        if not in_block:
            continue
        m = re.match(r"^\s{4,8}([A-Za-z_][\w, …]*?):\s+(.*)$", line)
        if m and any(n.strip() in names for n in re.split(r"[,…]", m.group(1))):
            if "…" in m.group(1):
                lo, hi = (p.strip() for p in m.group(1).split("…"))
                current = names[names.index(lo):names.index(hi) + 1]
            else:
                current = [p.strip() for p in m.group(1).split(",") if p.strip() in names]
            for n in current:
                out[n] = m.group(2).strip()
        elif current and line.strip():
            for n in current:
                out[n] += " " + line.strip()
        elif not line.strip():
            current = []
    return out


def _choices() -> dict[str, tuple[str, ...]]:
    from uavjax.config import ALGORITHMS, BC_REGULARISATIONS, CRITIC_INPUTS
    from uavjax.envs.uav_env import INITIAL_STATES

    return {"algorithm": ALGORITHMS, "critic_input": CRITIC_INPUTS,
            "bc_regularisation": BC_REGULARISATIONS, "initial_state": INITIAL_STATES}


TRAJECTORY_PARAMS_HELP = ("overrides of the reference family's parameters as NAME=VALUE pairs "
                          "(e.g. radius=3 speed=0.3)")


def config_flags(cls: type, name: str, *, optional: bool = False, exclude: Sequence[str] = (),
                 nested: dict[str, type] | None = None, suffix: str = "",
                 choices: dict[str, Sequence[str]] | None = None) -> type:
    """A plain dataclass ``name`` with the fields of the config dataclass ``cls`` for tyro to fill.

    Types and defaults are ``cls``'s (with ``optional``, every field is ``Optional`` with default
    ``None``: "not given"); the help of each flag is the field's entry in ``cls``'s ``Attributes``
    docstring block, its choices and ``suffix``. ``trajectory_params`` is given as ``NAME=VALUE``
    strings (:func:`parse_trajectory_params`); ``nested`` maps a field to the flag class that stands
    for it (e.g. ``env`` → the EnvConfig flags); ``exclude`` leaves fields out; ``choices`` replaces
    the listed choices of fields (default: those of the paper's configs).
    """
    hints = typing.get_type_hints(cls)
    docs, choices = attribute_docs(cls), (_choices() if choices is None else dict(choices))
    fields = []
    for f in dataclasses.fields(cls):
        if f.name in exclude:
            continue
        help_text = " ".join(filter(None, [docs.get(f.name, ""), f"Choices: {', '.join(choices[f.name])}."
                                           if f.name in choices else ""])) + suffix
        typ = hints[f.name]
        if f.name == "trajectory_params":
            typ, help_text = tuple[str, ...], TRAJECTORY_PARAMS_HELP + suffix
        if nested and f.name in nested:
            typ = nested[f.name]
            fields.append((f.name, typ, dataclasses.field(default_factory=typ)))
            continue
        if optional:
            spec = dataclasses.field(default=None)
            typ = Optional[typ]
        elif f.name == "trajectory_params":
            spec = dataclasses.field(default=())
        elif f.default_factory is not dataclasses.MISSING:
            spec = dataclasses.field(default_factory=f.default_factory)
        else:
            spec = dataclasses.field(default=f.default)
        fields.append((f.name, Annotated[typ, _arg(help_text or None)], spec))
    return dataclasses.make_dataclass(name, fields, kw_only=True)


def _arg(help_text: str | None):
    import tyro

    return tyro.conf.arg(help=help_text)


def given(flags: Any, prefix: str = "--env.") -> dict[str, Any]:
    """The fields of an ``optional`` :func:`config_flags` instance that were given (not ``None``),
    with ``trajectory_params`` parsed (``prefix``: the flags' prefix, for its error message)."""
    out = {k: v for k, v in dataclasses.asdict(flags).items() if v is not None}
    if "trajectory_params" in out:
        out["trajectory_params"] = parse_trajectory_params(out["trajectory_params"],
                                                           f"{prefix}trajectory-params")
    return out


def parse_trajectory_params(pairs: Sequence[str], flag: str = "--env.trajectory-params") -> tuple:
    """``["radius=3", "rate=0.5"]`` -> ``(("radius", 3.0), ("rate", 0.5))``; a ``ValueError`` naming
    ``flag`` for an item that is not ``NAME=VALUE`` with a number ``VALUE``."""
    out = []
    for item in pairs:
        name, sep, value = str(item).partition("=")
        try:
            out.append((name.strip(), float(value)))
        except ValueError:
            sep = ""
        if not sep or not name.strip():
            raise ValueError(f"{flag}: {item!r} is not NAME=VALUE with a number VALUE")
    return tuple(out)


def exit_status(error: BaseException) -> int | None:
    """The exit status of a command line that stopped with ``error``: 2 for bad arguments (a
    :class:`~uavjax.errors.UsageError`, a config value, an output directory that holds another
    run), 1 for a run that failed (non-finite values, a failed write, a damaged checkpoint); ``None``
    for anything else (a bug: let it raise)."""
    from uavjax.checkpoint import CheckpointError, ConfigMismatchError

    if isinstance(error, ConfigMismatchError):
        return 2
    if isinstance(error, (CheckpointError, OSError, RuntimeError)):
        return 1
    if isinstance(error, ValueError):  # UsageError, ConfigError and the library's argument checks
        return 2
    return None


def report_error(error: BaseException) -> None:
    print(f"error: {one_line(error)}", file=sys.stderr)


def run_main(cls: Any, argv: Sequence[str] | None, body, *, prog: str, description: str) -> int:
    """Parse ``argv`` into ``cls`` (:func:`parse`), run ``body(options) -> exit status`` and turn an
    error into one line ``error: ...`` and its :func:`exit_status`."""
    options = parse(cls, argv, prog=prog, description=description.strip().split("\n\n")[0])
    try:
        return body(options)
    except Exception as e:  # noqa: BLE001 - mapped to an exit status, or raised again
        code = exit_status(e)
        if code is None:
            raise
        report_error(e)
        return code


__all__ = ["check_devices", "host_devices_flag", "box_message", "exit_status", "one_line", "parse", "parse_trajectory_params", "report_error",
           "run_main"]
