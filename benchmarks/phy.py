"""Physical layer speed: synthesis of the channel tensor and channel-parameter estimation per step.

The paper's radio configuration (``PhyConfig()``: 200 subcarriers, 8 x 8 arrays at both ends) on
one core: OpenBLAS/OpenMP are limited to one thread before numpy is imported.  For each number of
paths L, ``--repeats`` steps of L random paths — a strong LOS-like path and L - 1 weaker ones,
independent uniform TOAs and directions in the arrays' facing hemispheres, so that no two share a
cluster: the estimator's worst case — are synthesised (``channel_tensor``), observed (``observe``),
estimated (``estimate_paths``) and clustered (``cluster_paths``).  Printed: the median time of
each stage, their sum per step, the number of estimated paths and clusters, and the peak memory
of one more step (numpy's allocations, traced with ``tracemalloc``; that step is not timed),
beside the process's peak resident size.  The detection threshold is calibrated per kept column
count r_c (``EspritParams.kept_columns``, the default), once per process unless
``phy/thresholds.json`` ships it: its calibration is timed on its own for r_c = 1 before the
steps, and each step first estimates its observation once untimed, so that the κ(r_c) it needs
is cached and the timed estimate measures the estimator alone.

``--quick`` is a smoke run of a few seconds (L = 5 and 50, one step, a short calibration);
``--out DIR`` writes the table to ``DIR/phy.md`` too.

    python benchmarks/phy.py [--paths 5,50,200,800] [--repeats 3] [--seed 1] [--quick] [--out DIR]
"""

from __future__ import annotations

import os

os.environ["OMP_NUM_THREADS"] = "1"  # before numpy loads its BLAS (threadpoolctl is not a dependency)
os.environ["OPENBLAS_NUM_THREADS"] = "1"
os.environ["MKL_NUM_THREADS"] = "1"

import argparse
import resource
import time
import tracemalloc
from pathlib import Path

import numpy as np

from slam5g.model.geometry import az_el
from slam5g.phy.array import direction
from slam5g.phy.clusters import cluster_paths
from slam5g.phy.config import PhyConfig
from slam5g.phy.estimator import EspritParams, estimate_paths, threshold_key, untabulated_threshold
from slam5g.phy.paths import PathSet
from slam5g.phy.signal import channel_tensor, observe
from slam5g.phy.thresholds import tabulated_threshold

CLOCK_BIAS = 300.0  # [m], the paper scenario's


def random_paths(phy: PhyConfig, count: int, rng: np.random.Generator) -> PathSet:
    """A LOS-like path (integrated SNR 55 dB, TOA B + 81 m) and count - 1 paths of 25-50 dB with
    TOAs uniform in [B + 81, B + 350] m and spatial frequencies uniform in the disc |ν| < 0.95."""
    cells = phy.subcarriers * phy.ue_array.elements * phy.bs_array.elements
    snr_db = np.r_[55.0, rng.uniform(25.0, 50.0, count - 1)]
    gain = np.sqrt(10 ** (snr_db / 10) * phy.noise_variance / cells) * np.exp(
        2j * np.pi * rng.uniform(size=count)
    )
    toa = CLOCK_BIAS + np.r_[81.0, rng.uniform(81.0, 350.0, count - 1)]

    def disc() -> np.ndarray:
        r, phi = 0.95 * np.sqrt(rng.uniform(size=count)), rng.uniform(-np.pi, np.pi, count)
        return np.column_stack([r * np.cos(phi), r * np.sin(phi)])

    rx, _ = az_el(direction(phy.ue_array, disc()))
    tx, _ = az_el(direction(phy.bs_array, disc()))
    z = np.column_stack([toa, rx, tx])
    return PathSet.from_z(gain, z, np.zeros(count, np.int64), np.zeros(count, np.int64), np.zeros((count, 3)))


def step(
    phy: PhyConfig, params: EspritParams, count: int, rng: np.random.Generator, traced: bool = False
) -> dict[str, float]:
    """One step's stage times [s], sizes and, when ``traced``, its peak traced memory [MB] (the
    timings of a traced step are inflated by the tracing and are not reported)."""
    paths = random_paths(phy, count, rng)
    if traced:
        tracemalloc.start()
    t0 = time.perf_counter()
    h = channel_tensor(paths, phy)
    t1 = time.perf_counter()
    observation = observe(h, phy, rng)
    del h
    t2 = time.perf_counter()
    estimate_paths(observation, phy, params, reference=CLOCK_BIAS)  # caches κ(r_c): untimed
    t2b = time.perf_counter()
    estimated = estimate_paths(observation, phy, params, reference=CLOCK_BIAS)
    t3 = time.perf_counter()
    clusters = cluster_paths(estimated, phy)
    t4 = time.perf_counter()
    peak = 0.0
    if traced:
        peak = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
    return {
        "synthesis": t1 - t0,
        "noise": t2 - t1,
        "estimation": t3 - t2b,
        "clustering": t4 - t3,
        "paths": len(estimated),
        "clusters": len(clusters),
        "peak": peak,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--paths", default="5,50,200,800", help="comma-separated numbers of paths L")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--quick", action="store_true", help="a smoke run: L = 5, 50, one step")
    parser.add_argument("--out", type=Path, default=None, help="also write the table to OUT/phy.md")
    args = parser.parse_args()
    counts = [5, 50] if args.quick else [int(x) for x in args.paths.split(",")]
    repeats = 1 if args.quick else args.repeats
    if repeats < 1 or min(counts) < 1:
        parser.error("--repeats and --paths: expected at least 1")
    phy = PhyConfig()
    params = EspritParams(calibration_trials=500) if args.quick else EspritParams()
    rng = np.random.default_rng(args.seed)

    t0 = time.perf_counter()
    kappa = untabulated_threshold(threshold_key(phy, params, 1), params)  # what the table saves
    calibration = time.perf_counter() - t0
    shipped = (
        "shipped in phy/thresholds.json"
        if tabulated_threshold(threshold_key(phy, params, 1))
        else "not shipped"
    )
    lines = [
        f"phy: N = {phy.subcarriers}, {phy.ue_array.rows}x{phy.ue_array.cols} UE, "
        f"{phy.bs_array.rows}x{phy.bs_array.cols} BS, one thread; medians of {repeats} step(s)",
        f"calibration of κ(r_c = 1) (α = {params.false_alarm}, {params.calibration_trials} draws; "
        f"once per process and kept column count unless shipped): {calibration:.2f} s, κ = {kappa:.2f} "
        f"({shipped})",
        "",
        "| L | synthesis [s] | noise [s] | estimation [s] | clustering [s] | step [s] | paths | clusters "
        "| peak traced [MB] |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    print("\n".join(lines), flush=True)
    for count in counts:
        runs = [step(phy, params, count, rng) for _ in range(repeats)]
        peak = step(phy, params, count, rng, traced=True)["peak"]

        def median(key: str, runs: list[dict[str, float]] = runs) -> float:
            return float(np.median([r[key] for r in runs]))

        total = median("synthesis") + median("noise") + median("estimation") + median("clustering")
        line = (
            f"| {count} | {median('synthesis'):.3f} | {median('noise'):.3f} | {median('estimation'):.3f} | "
            f"{median('clustering'):.4f} | {total:.3f} | {median('paths'):.0f} | {median('clusters'):.0f} | "
            f"{peak:.0f} |"
        )
        print(line, flush=True)
        lines.append(line)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB on Linux
    tail = f"process peak resident size: {rss:.0f} MB"
    print(tail)
    lines.append(tail)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "phy.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
