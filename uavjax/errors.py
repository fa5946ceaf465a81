"""Error types that more than one module raises (here, so low-level modules need not import high-level ones)."""
from __future__ import annotations


class ConfigError(ValueError):
    """A configuration field has a value outside what is allowed; the message names the field, the
    value and what is allowed (``TrainConfig.batch_size = 300 is invalid: allowed <= ...``)."""


class UsageError(ValueError):
    """A command-line or study argument that is not allowed; printed as one line ``error: ...``, exit 2."""


__all__ = ["ConfigError", "UsageError"]
