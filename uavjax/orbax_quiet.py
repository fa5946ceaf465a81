"""Orbax without its noise: its absl logs of every save and restore, and the tracebacks of a failed
save's writes that land on the event loop orbax has already closed."""
from __future__ import annotations

import asyncio
import contextlib
import logging


@contextlib.contextmanager
def quiet_orbax(level: int = logging.ERROR):
    """Silence orbax's absl logs below ``level`` while orbax runs (default: its INFO/WARNING logs of
    every save and restore)."""
    logger = logging.getLogger("absl")
    before = logger.level
    logger.setLevel(level)
    try:
        yield
    finally:
        logger.setLevel(before)


class _AbandonableLoop(asyncio.SelectorEventLoop):
    """An event loop that drops the callbacks scheduled on it once it is closed."""

    def call_soon_threadsafe(self, callback, *args, context=None):
        if self.is_closed():
            # tensorstore completes the writes of a failed save after orbax closed their loop
            return None
        return super().call_soon_threadsafe(callback, *args, context=context)


class _AbandonableLoopPolicy(asyncio.DefaultEventLoopPolicy):
    _loop_factory = _AbandonableLoop


@contextlib.contextmanager
def failing_quietly():
    """While orbax saves: a failed save is only the exception it raises (reported by
    :class:`CheckpointWriteError`), without orbax's ERROR log and traceback of the failed writer
    thread, or a "RuntimeError: Event loop is closed" traceback per array write still in flight
    (each lands on a loop orbax has closed; its loops here are :class:`_AbandonableLoop`)."""
    policy = asyncio.get_event_loop_policy()
    asyncio.set_event_loop_policy(_AbandonableLoopPolicy())
    try:
        with quiet_orbax(logging.CRITICAL):
            yield
    finally:
        asyncio.set_event_loop_policy(policy)
