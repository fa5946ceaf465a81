"""Files: atomic writes, JSON, and SHA-256 digests of files, JSON data and arrays.

Every result file of the library and of ``experiments/`` is written through :func:`atomic_write`:
the bytes go to a temporary file in the same directory, which is flushed, fsynced and renamed over
the target, and the directory is fsynced after the rename. A reader (or a crash at any moment) sees
the old file or the new one, never half of one; a failed write (a full disk) leaves the old file and
no temporary behind.

The digests are the formats already on disk (expert files, checkpoints, sweep markers), so their
byte layouts are part of the contract: :func:`json_digest` hashes ``json.dumps(obj, sort_keys=True,
default=str)``; :func:`array_digest` hashes, per array, ``str(shape)`` (or ``str((dtype, shape))``)
and its C-order bytes.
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
    """A numpy copy of ``x`` (a jax or numpy array) that leaves no numpy view behind on a device buffer.

    ``np.asarray(jax_array)`` caches a zero-copy view on the array (on CPU); while it exists XLA cannot
    take the buffer over when it is donated and copies it instead, so saving a checkpoint would undo
    the memory saving of donation. Copying from a temporary single-device view avoids that.
    """
    shards = getattr(x, "addressable_shards", None)  # a jax.Array (this module does not import jax)
    if shards is not None and len(shards) == 1 and x.is_fully_addressable:
        return np.array(x.addressable_data(0), copy=True)
    return np.array(x, copy=True)


def atomic_write(path: str | os.PathLike, data: bytes | str | Writer) -> Path:
    """Replace ``path`` by ``data`` at once (see the module docstring) and return the path.

    ``data`` is bytes, text (UTF-8, written as given: no newline translation) or a function that
    writes into the binary file object it is passed (e.g. ``lambda f: np.savez(f, **arrays)``).
    The parent directory must exist.
    """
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
    """Make a rename in ``directory`` durable (best effort: not every platform or file system lets
    a directory be opened and synced)."""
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
    """``with atomic_text(path) as f:`` text written to ``f`` (a ``StringIO`` without newline
    translation, as :mod:`csv` wants) replaces ``path`` atomically when the block ends without an
    error; after an error ``path`` is untouched."""

    def __init__(self, path: str | os.PathLike):
        self.path, self.buffer = Path(path), _io.StringIO(newline="")

    def __enter__(self) -> _io.StringIO:
        return self.buffer

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is None:
            atomic_write(self.path, self.buffer.getvalue())


def to_jsonable(obj: Any) -> Any:
    """``obj`` with numpy (and jax) scalars/arrays as Python numbers/lists and tuples as lists
    (exact for float32: a float32 is exactly representable as a Python float, and ``repr``
    round-trips)."""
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
    """Write ``obj`` (after :func:`to_jsonable`) as JSON to ``path`` atomically; ``mkdir`` creates
    the parent directories."""
    path = Path(path)
    if mkdir:
        path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, json.dumps(to_jsonable(obj), indent=indent))


def read_json(path: str | os.PathLike) -> Any | None:
    """The JSON data of ``path``, or ``None`` if it is missing or not readable JSON (a marker that
    cannot be read is one that is not there)."""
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
    """SHA-256 (hex) of ``json.dumps(obj, sort_keys=True, default=str)``: a digest of JSON-able
    data that does not depend on the order of dict keys."""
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
