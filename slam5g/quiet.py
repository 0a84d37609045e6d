"""A Ctrl-C during a sweep is the sweep's to handle: its Dask workers ignore it, and the
cluster's shutdown after it says nothing (docs/files.md §Sweeps).

A terminal sends SIGINT to every process of the foreground group, the local cluster's worker
processes included; each would print its own ``KeyboardInterrupt`` traceback, and the
scheduler and nannies log the workers they lose while the sweep stops them.  The sweep starts
its cluster with SIGINT ignored (a disposition its worker processes inherit, and Python keeps),
preloads :func:`dask_setup` into every worker (restarted ones included), and hushes the
``distributed`` and ``asyncio`` loggers while it cleans up after an interrupt.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import sys
import threading
from collections.abc import Iterator
from typing import Any

#: The module Dask preloads into every worker (``distributed.worker.preload``).
PRELOAD = __name__
_LOGGERS = ("distributed", "asyncio", "tornado")
#: The resource tracker's "leaked semaphore objects" warning at exit, for the semaphores of
#: worker processes a stopped sweep killed (``-W`` options reach the tracker's interpreter).
_TRACKER_WARNING = "ignore:resource_tracker:UserWarning"


def dask_setup(worker: Any) -> None:
    """Dask's preload hook: the worker process ignores SIGINT and logs nothing below CRITICAL.
    What a sweep's worker would log is its own shutdown (cancelled trials, a scheduler gone
    before its heartbeat); a trial's failure is in the trial's ``error.txt``."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    for name in _LOGGERS:
        logging.getLogger(name).setLevel(logging.CRITICAL)


@contextlib.contextmanager
def interrupts_ignored() -> Iterator[None]:
    """SIGINT ignored in this process for the block: the processes it starts inherit the
    disposition (a signal mask, by contrast, is reset by ``multiprocessing``'s spawn), so a
    terminal's Ctrl-C never reaches them, even while they import.  A Ctrl-C during the block
    itself is lost: the block is the local cluster's start, a few seconds."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    if _TRACKER_WARNING not in sys.warnoptions:  # passed on to multiprocessing's helper processes
        sys.warnoptions.append(_TRACKER_WARNING)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def hushed(active: bool) -> Iterator[None]:
    """The cluster's loggers silenced for the block when ``active`` (after an interrupt)."""
    if not active:
        yield
        return
    levels = {name: logging.getLogger(name).level for name in _LOGGERS}
    for name in _LOGGERS:
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for name, level in levels.items():
            logging.getLogger(name).setLevel(level)
