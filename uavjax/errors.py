"""The library's error types that more than one module raises (kept here so that the low-level modules
need not import the high-level ones)."""
from __future__ import annotations


class ConfigError(ValueError):
    """A configuration field has a value outside what is allowed; the message names the field, the
    value and what is allowed (``TrainConfig.batch_size = 300 is invalid: allowed <= ...``)."""


class UsageError(ValueError):
    """An argument of a command line or a study that is not allowed (``--seeds = 0 is invalid: ...``,
    ``--references: unknown [...]``); the command lines print it as one line ``error: ...`` and exit
    with status 2."""


__all__ = ["ConfigError", "UsageError"]
