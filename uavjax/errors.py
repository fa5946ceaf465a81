"""Error types that more than one module raises (here, so low-level modules need not import high-level ones)."""
from __future__ import annotations


class ConfigError(ValueError):
    """A config field has a disallowed value; the message names field, value and what is allowed."""


class UsageError(ValueError):
    """A command-line or study argument that is not allowed; printed as one line ``error: ...``, exit 2."""


class ExportWriteError(OSError):
    """An export file could not be written; the message names it and what is left as it was."""


__all__ = ["ConfigError", "ExportWriteError", "UsageError"]
