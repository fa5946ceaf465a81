"""What the command lines share: tyro parsing whose errors are one line ``error: ...`` (exit 2).

tyro reports a bad flag (``--num-envs abc``, an unknown option, a missing ``--out``) in a framed box of
ten lines with the flag's help; :func:`parse` prints the box's message as one line instead, the same
form as the config errors (``error: TrainConfig.batch_size = ... is invalid: allowed ...``), and
exits with status 2. ``--help`` prints as usual.
"""
from __future__ import annotations

import contextlib
import io
import sys
from typing import Any, Sequence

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


__all__ = ["box_message", "one_line", "parse"]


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
