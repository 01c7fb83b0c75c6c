"""Stopping cleanly: SIGINT, SIGTERM and SIGHUP as an exception, and workers that die with their driver.

A scheduler, ``timeout``, ``docker stop`` and Ray stop a job with SIGTERM; a closed terminal sends
SIGHUP; Ctrl-C sends SIGINT. All three end a command the same way (docs/reliability.md, "Signals").
:func:`stop_signals` only records the signal: a training loop checks :attr:`StopSignals.requested`
at a safe point (between two learning steps), saves its state and raises :class:`Interrupted`
(``train``, ``train_batch``).

:func:`handle_signals` turns the three signals into :class:`Interrupted` (a ``KeyboardInterrupt``
carrying ``.signum``) in the main thread, so that ``finally`` blocks and ``with`` exits run (pools are
shut down, records already appended stay) and the command's wrapper (``cli._run``) exits ``128 +
signum``: 130, 143, 129.

:func:`die_with_parent` is the initializer of the commands' worker processes: a worker stops when
its driver dies, even when the driver is killed by SIGKILL and runs no cleanup. On Linux it asks the
kernel (``prctl(PR_SET_PDEATHSIG, SIGKILL)``: immediate, no thread, works while the worker is busy in
C code); everywhere (and on Linux too, for the moment between the fork and the prctl call) a daemon
thread polls ``os.getppid()`` once a second and ends the process when the parent has changed.
"""
from __future__ import annotations

import contextlib
import os
import signal
import threading

__all__ = ["SIGNALS", "Interrupted", "StopSignals", "die_with_parent", "handle_signals", "stop_signals",
           "worker_pool"]

SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))


class Interrupted(KeyboardInterrupt):
    """A run stopped by a signal; ``signum`` is the signal's number, :attr:`exit_status` ``128 + signum``."""

    def __init__(self, signum: int, message: str | None = None):
        self.signum = int(signum)
        super().__init__(message or f"stopped by {signal.Signals(signum).name}")

    @property
    def exit_status(self) -> int:
        """``128 + signum``: what a shell reports for a process that a signal stopped."""
        return 128 + self.signum


class StopSignals:
    """What :func:`stop_signals` yields: the first stop signal received, if any."""

    def __init__(self) -> None:
        self.signum: int | None = None

    @property
    def requested(self) -> bool:
        return self.signum is not None

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum is not None else ""

    def _handler(self, signum, frame) -> None:
        if self.signum is None:
            self.signum = signum


@contextlib.contextmanager
def stop_signals(signals=SIGNALS):
    """Record SIGINT, SIGTERM and SIGHUP instead of dying, for the duration of the block; yields a
    :class:`StopSignals`. The previous handlers come back when the block ends. Outside the main
    thread the block runs with the process's handlers and nothing is recorded."""
    flag = StopSignals()
    old = {}
    if threading.current_thread() is threading.main_thread():
        for signum in signals:
            old[signum] = signal.signal(signum, flag._handler)
    try:
        yield flag
    finally:
        for signum, handler in old.items():
            signal.signal(signum, handler)


@contextlib.contextmanager
def handle_signals(signals=SIGNALS):
    """Within the block, SIGINT, SIGTERM and SIGHUP raise :class:`Interrupted` in the main thread; the
    previous handlers are restored on exit. Outside the main thread it does nothing (Python delivers
    signals to the main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    received = []

    def raise_interrupted(signum, frame):
        received.append(signum)
        raise Interrupted(signum)

    old = {}
    try:
        for signum in signals:
            old[signum] = signal.signal(signum, raise_interrupted)
        yield
    except KeyboardInterrupt as err:
        if received and not hasattr(err, "signum"):  # re-raised as a plain one by C code (Ray's wait does)
            raise Interrupted(received[-1]) from err
        raise
    finally:
        for signum, handler in old.items():
            signal.signal(signum, handler)


def die_with_parent(poll_s: float = 1.0) -> None:
    """Make this (worker) process end when its parent dies: a pool's ``initializer``."""
    parent = os.getppid()
    if parent == 1:  # the parent is already gone
        os._exit(1)
    if hasattr(signal, "SIGINT"):
        # the driver decides: a Ctrl-C reaches the whole process group, the driver stops its workers
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        import ctypes
        import sys

        if sys.platform.startswith("linux"):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):  # pragma: no cover - not glibc: the thread below does it
        pass
    if os.getppid() != parent:  # the parent died before the prctl call
        os._exit(1)
    with contextlib.suppress(ImportError):
        # tqdm's default lock holds a multiprocessing semaphore, useless in a spawned worker (it shares
        # it with nobody): a worker killed by its driver would leave it to the resource tracker's
        # "leaked semaphore" warning. A thread lock serves the worker's own bars.
        from tqdm import tqdm

        tqdm.set_lock(threading.RLock())

    def watch():
        import time

        while True:
            time.sleep(poll_s)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


@contextlib.contextmanager
def worker_pool(workers: int):
    """A ``ProcessPoolExecutor`` of ``workers`` spawned processes that die with their driver
    (:func:`die_with_parent`). Leaving the block by an exception (an :class:`Interrupted` included)
    cancels the jobs not started and terminates the workers at once, instead of waiting for their
    jobs to finish; a normal exit waits for them as usual."""
    import concurrent.futures as futures
    import multiprocessing as mp

    pool = futures.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                       initializer=die_with_parent)
    try:
        yield pool
    except BaseException as err:
        processes = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            with contextlib.suppress(Exception):
                process.terminate()
        for process in processes:
            with contextlib.suppress(Exception):
                process.join(5)
                if process.is_alive():
                    process.kill()
        with contextlib.suppress(Exception):  # the pool sees its workers gone and frees its queues
            pool.shutdown(wait=True)
        main = getattr(__import__("sys").modules.get("__main__"), "__file__", None)
        if isinstance(err, futures.process.BrokenProcessPool) and main:
            raise RuntimeError(f"a spawned worker process died ({err}); the workers re-import {main}: where the "
                               "call that starts them runs at its top level, put it under "
                               "`if __name__ == \"__main__\":` (docs/sweeps.md, \"From Python\")") from err
        raise
    else:
        pool.shutdown(wait=True)
