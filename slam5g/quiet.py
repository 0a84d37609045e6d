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
import threading
from collections.abc import Iterator
from typing import Any

#: The module Dask preloads into every worker (``distributed.worker.preload``).
PRELOAD = __name__
_LOGGERS = ("distributed", "asyncio", "tornado")


def dask_setup(worker: Any) -> None:
    """Dask's preload hook: the worker process ignores SIGINT, and does not log the trials
    cancelled under it when the sweep stops (its state machine's "ended with CancelledError"
    warnings; a sweep cancels trials only when it stops)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.getLogger("distributed.worker.state_machine").setLevel(logging.ERROR)


@contextlib.contextmanager
def interrupts_deferred() -> Iterator[None]:
    """SIGINT blocked in this thread for the block: the processes (and threads) it starts keep
    it blocked, so a terminal's Ctrl-C never reaches them, while one that arrives meanwhile
    waits and is delivered here when the block ends."""
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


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
