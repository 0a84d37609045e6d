"""What a filter run will need in memory, estimated before it starts (docs/particles.md §Memory).

The peak of a particle-SLAM step is dominated by the association of the step's C clusters: per
particle, costs, likelihoods and their hypotheses over pairs of clusters and (up to C) landmarks.
Measured with ``tracemalloc`` on the paper scenario (6 steps, all paths): 43 kB per particle at
C = 9, 167 kB at C = 19, 780 kB at C = 39, 268 kB at C = 29 with 28 walls.  The model

    peak ≈ N_particles · (BASE + PAIR · C²)

with BASE = 20 kB and PAIR = 800 B lies above every measurement (by 1.5× to 2.6×), so a run it
refuses would not have fitted, and one it admits fits unless the rest of the machine is busy.
"""

from __future__ import annotations

import os

from slam5g.model.fields import UsageError

BASE_BYTES = 20_000
PAIR_BYTES = 800
#: The share of the available memory a run may plan to use.
BUDGET_FRACTION = 0.8


def peak_bytes(particles: int, clusters: int) -> float:
    """The estimated peak memory [B] of a filter of ``particles`` particles on steps of at most
    ``clusters`` clusters."""
    return float(particles) * (BASE_BYTES + PAIR_BYTES * float(clusters) ** 2)


def available_bytes() -> float:
    """Memory this process can still get [B]: ``MemAvailable`` of /proc/meminfo, or the
    physical memory where that is not there."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return float("inf")


def check_memory(particles: int, clusters: int, what: str) -> None:
    """Refuse, before any work, a run whose estimated peak exceeds the budget (a
    :class:`UsageError` with the estimate and what this machine has)."""
    need = peak_bytes(particles, clusters)
    have = available_bytes()
    if need > BUDGET_FRACTION * have:
        raise UsageError(
            f"{what}: {particles} particles on steps of up to {clusters} clusters would need about "
            f"{need / 2**30:.3g} GiB, and this machine has {have / 2**30:.3g} GiB available; use "
            "fewer particles (or fewer clusters per step)"
        )
