"""Output folders that appear whole or not at all (docs/files.md §Output folders).

``slam5g run`` and ``slam5g compare`` write several files (results, ``metrics.json``, plots) that
only make sense together.  They write them into a hidden staging folder beside ``DIR`` and, when
every file is written, put it in place of ``DIR`` with one atomic exchange of the two folders
(Linux ``renameat2(RENAME_EXCHANGE)``; elsewhere two renames, between which ``DIR`` is briefly
absent but never mixed).  A run that fails or is interrupted removes its staging folder and leaves
``DIR`` as it was.  Files in ``DIR`` that are not a run's outputs (a measurement file kept there,
notes) are carried over into the new folder as hard links (copies where links are impossible);
the previous run's outputs, listed in its manifest ``slam5g-outputs.json`` (or, in a folder
written before manifests, recognised by name), are replaced as a whole.  A folder inside ``DIR``
is refused before any work starts: it cannot be carried over atomically.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import json
import os
import re
import secrets
import shutil
from collections.abc import Iterator
from pathlib import Path

from slam5g.model.documents import write_atomic
from slam5g.model.fields import UsageError

MANIFEST = "slam5g-outputs.json"
MANIFEST_FORMAT = "slam5g-outputs/1"
#: The names of a run's or a comparison's outputs, for folders written before manifests existed.
OUTPUT_NAMES = re.compile(r"result-.*\.json|metrics\.json|compare\.md|[A-Za-z0-9_-]+\.png")
_STAGING = re.compile(r"\.(?P<name>.+)\.(?:staging|old)-(?P<pid>\d+)-[0-9a-f]+")
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def check_out(out: Path, flag: str = "--out") -> Path:
    """Refuse an output folder that cannot be published: an empty name, a file, or a folder holding
    sub-folders (which cannot be carried over atomically)."""
    here = Path.cwd().resolve()
    if str(out) in ("", ".") or out.resolve() in (here, *here.parents):
        raise UsageError(
            f"{flag}: found {str(out)!r}, expected the name of an output folder that does not hold "
            "the current folder"
        )
    if out.exists() and not out.is_dir():
        raise UsageError(f"{flag}: found {str(out)!r}, a file; expected an output folder")
    if out.is_dir():
        folders = sorted(p.name for p in out.iterdir() if p.is_dir())
        if folders:
            raise UsageError(
                f"{flag}: {out} holds the folder {folders[0]!r}; expected a folder of files only "
                "(an earlier run's outputs, or empty): choose another output folder"
            )
    return out


def _previous_outputs(out: Path) -> set[str]:
    """The names of the outputs of the run that wrote ``out`` (its manifest, or by name)."""
    names = {p.name for p in out.iterdir()} if out.is_dir() else set()
    with contextlib.suppress(OSError, ValueError, TypeError, KeyError):
        files = json.loads((out / MANIFEST).read_text(encoding="utf-8"))["files"]
        return {str(f) for f in files} & names | {MANIFEST}
    return {n for n in names if OUTPUT_NAMES.fullmatch(n)}


def _carry_over(old: Path, new: Path) -> None:
    """Link (or copy) into ``new`` the files of ``old`` that are not outputs and not in ``new``."""
    keep = _previous_outputs(old)
    for path in sorted(old.iterdir()):
        if path.name in keep or (new / path.name).exists() or not path.is_file():
            continue
        try:
            os.link(path, new / path.name)
        except OSError:
            shutil.copy2(path, new / path.name)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two folders atomically; False where the system cannot (then nothing happened)."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return False
    result = renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if result == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP):
        return False
    raise OSError(code, os.strerror(code), str(b))


def _remove_stale(out: Path) -> None:
    """Remove the staging and old folders of runs into ``out`` whose process is gone."""
    parent = out.parent if out.parent != Path("") else Path(".")
    if not parent.is_dir():
        return
    for path in parent.iterdir():
        match = _STAGING.fullmatch(path.name)
        if match is None or match["name"] != out.name:
            continue
        with contextlib.suppress(ProcessLookupError):
            if int(match["pid"]) != os.getpid():
                os.kill(int(match["pid"]), 0)
                continue  # a live process is writing it
        shutil.rmtree(path, ignore_errors=True)


def publish(staging: Path, out: Path) -> None:
    """Put the complete folder ``staging`` in place of ``out``, carrying over ``out``'s non-output
    files; the old outputs are removed afterwards."""
    names = sorted(p.name for p in staging.iterdir())
    write_atomic(staging / MANIFEST, json.dumps({"format": MANIFEST_FORMAT, "files": names}, indent=1) + "\n")
    if not out.exists():
        os.rename(staging, out)
        return
    check_out(out)  # another process may have changed it since the start
    _carry_over(out, staging)
    if _exchange(staging, out):
        shutil.rmtree(staging, ignore_errors=True)  # now the old folder
        return
    old = out.with_name(f".{out.name}.old-{os.getpid()}-{secrets.token_hex(4)}")
    os.rename(out, old)
    os.rename(staging, out)
    shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def staged(out: Path, flag: str = "--out") -> Iterator[Path]:
    """A staging folder for the outputs of ``out``: published when the block ends normally,
    removed (and ``out`` untouched) when it raises, ``KeyboardInterrupt`` included."""
    out = check_out(Path(out), flag)
    out.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale(out)
    staging = out.with_name(f".{out.name}.staging-{os.getpid()}-{secrets.token_hex(4)}")
    staging.mkdir()
    try:
        yield staging
        publish(staging, out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
