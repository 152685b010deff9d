"""Ending a live run cleanly: SIGINT and SIGTERM as a flag the loop reads (``qada track
--follow``, ``qada serve``)."""

from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def stop_on_signals() -> Iterator[dict[str, str | None]]:
    """SIGINT and SIGTERM set ``stop["signal"]`` (the signal's name) for the loop to read
    between messages, so that a pose being computed is finished and written; the handlers are
    restored afterwards. Off the main thread nothing is installed (Ctrl-C raises as usual)."""
    stop: dict[str, str | None] = {"signal": None}

    def handler(number, _frame):
        stop["signal"] = signal.Signals(number).name

    previous = {}
    for number in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[number] = signal.signal(number, handler)
        except ValueError:  # not the main thread
            pass
    try:
        yield stop
    finally:
        for number, old in previous.items():
            signal.signal(number, old)
