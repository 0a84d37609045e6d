"""Per-trial lock files: which process is running a sweep trial (docs/files.md §Sweeps).

A trial's lock is ``<trial folder>/.lock``, a JSON document naming its holder: host, pid, the
sweep (a random token per ``run_sweep`` call), the attempt (a random token per try), the start
time [s since the epoch] and the Dask worker's address.  It is created exclusively and complete:
written to a per-writer temporary file and hard-linked to ``.lock``, which fails when ``.lock``
exists (the ``O_EXCL`` guarantee, and the recipe open(2) gives for file systems without it).

A lock is *live* while its holder may still run: on this host, while its pid is alive; of another
host it cannot be checked and counts as live.  A lock that is not live (its process was killed)
or does not read back is *stale* and is broken by the next sweep that wants the trial: renamed
aside, and kept broken only when the renamed file is the one judged stale (a lock another sweep
took in between is put back).
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import socket
import time
from dataclasses import asdict, dataclass
from pathlib import Path

LOCK_FILE = ".lock"
HOST = socket.gethostname()
#: Tries to take a lock whose stale holder other sweeps are breaking at the same time.
ATTEMPTS = 5


@dataclass(frozen=True)
class Lock:
    """The holder of a trial's lock."""

    host: str
    pid: int
    sweep: str
    attempt: str
    started: float  # [s] since the epoch
    worker: str | None = None  # the Dask worker's address

    def describe(self) -> str:
        return f"pid {self.pid} on {self.host}"

    def is_live(self) -> bool:
        """Whether the holder may still be running (module docstring)."""
        if self.host != HOST:
            return True
        try:
            os.kill(self.pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:  # alive, another user's
            return True
        return True


class Locked(Exception):
    """The trial is being run by a live holder."""

    def __init__(self, holder: Lock) -> None:
        super().__init__(f"locked by {holder.describe()}")
        self.holder = holder


def read_lock(folder: Path) -> Lock | None:
    """The lock of a trial folder; None when there is none or it does not read back (a lock
    this module did not write: stale)."""
    return _parse(folder / LOCK_FILE)


def _parse(path: Path) -> Lock | None:
    try:
        return Lock(**json.loads(path.read_text(encoding="utf-8")))
    except (OSError, TypeError, ValueError):  # gone, or not a lock
        return None


def live_holder(folder: Path) -> Lock | None:
    """The live holder of a trial folder's lock, or None (no lock, or a stale one)."""
    lock = read_lock(folder)
    return lock if lock is not None and lock.is_live() else None


def acquire(folder: Path, sweep: str, worker: str | None = None) -> Lock:
    """Take the trial folder's lock for this process; raises :class:`Locked` when a live holder
    has it.  A stale lock is broken (module docstring)."""
    mine = Lock(HOST, os.getpid(), sweep, secrets.token_hex(8), time.time(), worker)
    tmp = folder / f"{LOCK_FILE}.tmp-{HOST}-{mine.pid}-{mine.attempt}"
    try:
        for _ in range(ATTEMPTS):
            if not tmp.exists():  # (again: another sweep's cleaning may remove it)
                tmp.write_text(json.dumps(asdict(mine)), encoding="utf-8")
            try:
                os.link(tmp, folder / LOCK_FILE)
                return mine
            except FileExistsError:
                pass
            except FileNotFoundError:
                continue
            held = read_lock(folder)  # None: gone or unreadable, so stale
            if held is not None and held.is_live():
                raise Locked(held)
            _break(folder, held, mine.attempt)
        raise Locked(read_lock(folder) or mine)  # other sweeps kept taking it
    finally:
        tmp.unlink(missing_ok=True)


def _break(folder: Path, judged: Lock | None, attempt: str) -> None:
    """Remove the lock judged stale, and only that one."""
    aside = folder / f"{LOCK_FILE}.tmp-break-{attempt}"
    try:
        os.rename(folder / LOCK_FILE, aside)
    except FileNotFoundError:
        return  # another sweep broke it first
    try:
        if _parse(aside) != judged:  # another sweep took the lock after we judged it: give it back
            with contextlib.suppress(FileExistsError, FileNotFoundError):
                os.link(aside, folder / LOCK_FILE)
    finally:
        aside.unlink(missing_ok=True)


def clear_stale(folder: Path) -> bool:
    """Remove the folder's lock if it is stale (module docstring); returns whether it did."""
    lock = read_lock(folder)
    if not (folder / LOCK_FILE).exists() or (lock is not None and lock.is_live()):
        return False
    _break(folder, lock, secrets.token_hex(8))
    return not (folder / LOCK_FILE).exists()


def release(folder: Path, lock: Lock) -> None:
    """Remove the folder's lock if it is still ``lock`` (an attempt never removes another's)."""
    held = read_lock(folder)
    if held is not None and held.attempt == lock.attempt:
        (folder / LOCK_FILE).unlink(missing_ok=True)
