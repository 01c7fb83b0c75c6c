"""Stop signals: SIGINT, SIGTERM and SIGHUP end a command the same way (docs/reliability.md, "Signals").

A scheduler, ``timeout``, ``docker stop`` and Ray stop a job with SIGTERM; a closed terminal sends
SIGHUP; Ctrl-C sends SIGINT. :func:`stop_signals` catches all three while a long loop runs: the
handler only records the signal, and the loop checks :attr:`StopSignals.requested` at a safe point
(between two learning steps), saves, and raises :class:`Interrupted`. The command line turns
:class:`Interrupted` into one line and the exit status ``128 + signal`` (130, 143, 129).
"""
from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator, Optional

__all__ = ["STOP_SIGNALS", "Interrupted", "StopSignals", "stop_signals"]

STOP_SIGNALS = tuple(s for s in (signal.SIGINT, getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None))
                     if s is not None)
"""The signals that stop a command and save its state."""


class Interrupted(KeyboardInterrupt):
    """A run stopped by a stop signal after saving what it had; :attr:`signum` is the signal's number."""

    def __init__(self, message: str, signum: int = signal.SIGINT) -> None:
        super().__init__(message)
        self.signum = int(signum)

    @property
    def exit_status(self) -> int:
        """``128 + signum``: what a shell reports for a process that a signal stopped."""
        return 128 + self.signum


class StopSignals:
    """What :func:`stop_signals` yields: the first stop signal received, if any."""

    def __init__(self) -> None:
        self.signum: Optional[int] = None

    @property
    def requested(self) -> bool:
        return self.signum is not None

    def _handler(self, signum, frame) -> None:
        if self.signum is None:
            self.signum = signum

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum is not None else ""


@contextlib.contextmanager
def stop_signals() -> Iterator[StopSignals]:
    """Record SIGINT, SIGTERM and SIGHUP instead of dying, for the duration of the block.

    The previous handlers come back when the block ends. Outside the main thread (where Python
    cannot install handlers) the block runs with the process's handlers and nothing is recorded.
    """
    flag = StopSignals()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in STOP_SIGNALS:
            previous[sig] = signal.signal(sig, flag._handler)
    try:
        yield flag
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
