"""Files: atomic writes, JSON, and SHA-256 digests of files, JSON data and arrays.

:func:`atomic_write` writes a temporary file in the same directory, fsyncs and renames it over the
target, then fsyncs the directory: a reader or a crash sees the old file or the new one, never half.
The digests' byte layouts are those of files already on disk (experts, checkpoints, sweep markers).
"""
from __future__ import annotations

import contextlib
import hashlib
import io as _io
import json
import os
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterable

import numpy as np

Writer = Callable[[BinaryIO], None]


def host_copy(x) -> np.ndarray:
    """A numpy copy of ``x`` leaving no cached view on a device buffer (which would block donation)."""
    shards = getattr(x, "addressable_shards", None)  # a jax.Array (this module does not import jax)
    if shards is not None and len(shards) == 1 and x.is_fully_addressable:
        return np.array(x.addressable_data(0), copy=True)
    return np.array(x, copy=True)


def atomic_write(path: str | os.PathLike, data: bytes | str | Writer) -> Path:
    """Replace ``path`` (its parent must exist) atomically by ``data``: bytes, text (UTF-8, no newline
    translation) or a function writing into the binary file it is passed; returns the path."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")  # per process: two writers never share it
    try:
        with open(tmp, "wb") as f:
            if callable(data):
                data(f)
            else:
                f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):  # e.g. a full disk: leave no partial file behind
            os.remove(tmp)
        raise
    _fsync_directory(path.parent)
    return path


def _fsync_directory(directory: Path) -> None:
    """Make a rename in ``directory`` durable (best effort: not every file system allows it)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class atomic_text:
    """``with atomic_text(path) as f:`` text written to ``f`` replaces ``path`` atomically on success."""

    def __init__(self, path: str | os.PathLike):
        self.path, self.buffer = Path(path), _io.StringIO(newline="")

    def __enter__(self) -> _io.StringIO:
        return self.buffer

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is None:
            atomic_write(self.path, self.buffer.getvalue())


def to_jsonable(obj: Any) -> Any:
    """``obj`` with numpy/jax values as Python numbers and lists, tuples as lists (exact for float32)."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray) or hasattr(obj, "__array__") and hasattr(obj, "dtype"):
        return np.asarray(obj).tolist()
    return obj


def write_json(path: str | os.PathLike, obj: Any, *, indent: int | None = 1, mkdir: bool = True) -> Path:
    """Write ``obj`` (:func:`to_jsonable`) as JSON to ``path`` atomically (``mkdir``: parents too)."""
    path = Path(path)
    if mkdir:
        path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, json.dumps(to_jsonable(obj), indent=indent))


def read_json(path: str | os.PathLike) -> Any | None:
    """The JSON data of ``path``, or ``None`` if missing or unreadable (such a marker is not there)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None


def bytes_digest(data: bytes) -> str:
    """SHA-256 (hex) of ``data``."""
    return hashlib.sha256(data).hexdigest()


def file_digest(path: str | os.PathLike) -> str:
    """SHA-256 (hex) of the file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def json_digest(obj: Any) -> str:
    """SHA-256 (hex) of ``json.dumps(obj, sort_keys=True, default=str)``."""
    return bytes_digest(json.dumps(obj, sort_keys=True, default=str).encode())


def array_digest(arrays: Iterable[np.ndarray], *, with_dtype: bool, head: bytes = b"") -> str:
    """SHA-256 (hex) of ``head`` then, per array, its header (``str(shape)``, or with ``with_dtype``
    ``str((dtype.str, shape))``) and its bytes in C order. Pass host (numpy) arrays."""
    h = hashlib.sha256(head)
    for a in arrays:
        a = np.asarray(a)
        h.update(str((a.dtype.str, a.shape) if with_dtype else a.shape).encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


__all__ = ["array_digest", "atomic_text", "atomic_write", "bytes_digest", "file_digest", "host_copy", "json_digest",
           "read_json", "to_jsonable", "write_json"]
