"""The optional ray tracer's environment: find an LLVM shared library for Dr.Jit and import
Sionna RT lazily (docs/raytrace.md §Installing).

Sionna RT runs on the CPU through Dr.Jit's LLVM backend, which needs ``libLLVM`` newer than 15
(Debian's ``libllvm19`` works).  Dr.Jit reads its path from ``DRJIT_LIBLLVM_PATH`` when it is first
imported, so :func:`sionna_rt` sets that variable (when it is unset) to the newest library found in
the usual places, and only then imports ``sionna.rt``.  Nothing here is imported by the rest of
``slam5g`` unless the ray tracer is asked for.
"""

from __future__ import annotations

import glob
import os
import re
from functools import lru_cache
from types import ModuleType

from slam5g.model.fields import UsageError

#: Where Debian, Ubuntu and most distributions put libLLVM.
LLVM_GLOBS = (
    "/usr/lib/x86_64-linux-gnu/libLLVM*.so*",
    "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
    "/usr/lib/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/opt/homebrew/opt/llvm/lib/libLLVM.dylib",
    "/usr/local/opt/llvm/lib/libLLVM.dylib",
)
#: The oldest LLVM major version Dr.Jit accepts here (LLVM 15 fails to JIT Sionna's kernels).
MIN_LLVM_MAJOR = 16
INSTALL_HINT = (
    "install the ray tracer with `pip install 'slam5g[raytrace]'` and an LLVM >= 16 shared library "
    "(Debian/Ubuntu: `apt-get install libllvm19`), or set DRJIT_LIBLLVM_PATH to one"
)


class RaytraceUnavailable(UsageError):
    """The ray tracer cannot run here (the extra or libLLVM is missing); the message says how to
    fix it (a usage error: the command asked for a channel this installation does not have)."""


def llvm_major(path: str) -> int | None:
    """The LLVM major version in a library's file name (``libLLVM-19.so``, ``libLLVM.so.19.1``,
    ``/usr/lib/llvm-19/lib/libLLVM.so``), or None when the name carries none."""
    name = os.path.basename(path)
    match = re.match(r"libLLVM[-.]?(?:so\.)?(\d+)", name)
    if match is None:
        match = re.search(r"llvm-(\d+)", path)
    return int(match.group(1)) if match else None


def find_llvm(patterns: tuple[str, ...] = LLVM_GLOBS) -> str | None:
    """The newest libLLVM of major version >= MIN_LLVM_MAJOR among the files the globs match
    (ties: the shortest name, usually the unversioned link), or None."""
    found = []
    for pattern in patterns:
        for path in glob.glob(pattern):
            major = llvm_major(path)
            if major is not None and major >= MIN_LLVM_MAJOR and os.path.isfile(path):
                found.append((-major, len(path), path))
    return min(found)[2] if found else None


def configure_llvm() -> str:
    """Set ``DRJIT_LIBLLVM_PATH`` when unset (:func:`find_llvm`) and return the path in force.

    Raises
    ------
    RaytraceUnavailable : no usable library is set or found (the message says how to install one).
    """
    path = os.environ.get("DRJIT_LIBLLVM_PATH")
    if path:
        if not os.path.isfile(path):
            raise RaytraceUnavailable(f"DRJIT_LIBLLVM_PATH={path!r} is not a file; {INSTALL_HINT}")
        return path
    path = find_llvm()
    if path is None:
        raise RaytraceUnavailable(f"no libLLVM >= {MIN_LLVM_MAJOR} found; {INSTALL_HINT}")
    os.environ["DRJIT_LIBLLVM_PATH"] = path
    return path


@lru_cache(maxsize=1)
def sionna_rt() -> ModuleType:
    """``sionna.rt``, imported after :func:`configure_llvm`, with Mitsuba's CPU variant set.

    Raises
    ------
    RaytraceUnavailable : sionna-rt is not installed, or libLLVM is missing.
    """
    configure_llvm()
    try:
        import mitsuba as mi

        if mi.variant() is None:
            mi.set_variant("llvm_ad_mono_polarized")
        import sionna.rt as rt
    except ImportError as e:
        raise RaytraceUnavailable(f"sionna-rt does not import ({e}); {INSTALL_HINT}") from None
    return rt


def raytrace_available() -> tuple[bool, str]:
    """(True, "") when the ray tracer imports here, else (False, the reason): for skipping tests."""
    try:
        sionna_rt()
    except RaytraceUnavailable as e:
        return False, str(e)
    return True, ""
