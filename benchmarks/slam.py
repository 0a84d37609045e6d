"""Particle SLAM speed: median seconds per step and peak memory against particle count.

Every configuration runs in a fresh process, one after another (so the peak memory is its own
and the timings are comparable), on the same measurements (paper scenario, seed 1).  Printed:
the median wall time per step from the benchmark's clock and the median ``time_s`` that
``slam5g run`` records, the peak resident memory, the position MAE (k >= 3), and the scaling
exponent b of time ~ N^b between the smallest and the largest particle count.  Also the exact
type update (``min_type_weight = 0``) beside the default pruning threshold, with the accuracy of
both.

    python benchmarks/slam.py [--particles 100,500,2000] [--seed 1] [--steps 40]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import time
from dataclasses import replace

import numpy as np


def run_config(args: tuple[int, str, int, int, float]) -> dict:
    particles, variant, seed, steps, min_type_weight = args
    from slam5g.backend.filtering import filter_slam
    from slam5g.frontend.params import PmbmParams
    from slam5g.frontend.particles import ParticleParams
    from slam5g.model.simulate import SIMULATOR_STREAM, seed_stream, simulate

    from slam5g.catalog import load_scenario
    from slam5g.metrics import evaluate
    from slam5g.pipeline import ESTIMATOR_STREAM

    scenario = load_scenario("paper").truncated(steps)
    m = simulate(scenario, seed_stream(seed, SIMULATOR_STREAM))
    params = replace(PmbmParams.from_scenario(scenario, variant), min_type_weight=min_type_weight)
    t0 = time.perf_counter()
    est = filter_slam(
        m, scenario, params, ParticleParams(particles=particles), seed_stream(seed, ESTIMATOR_STREAM[variant])
    )
    wall = time.perf_counter() - t0
    metrics = evaluate(est, "benchmark")
    return {
        "wall_per_step": wall / steps,
        "time_s": float(np.median([s.time_s for s in est.steps])),
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "mae": metrics["vehicle"]["position_mae"],
        "gospa": metrics["gospa"]["overall"][-1],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--particles", default="100,500,2000")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--steps", type=int, default=40)
    args = parser.parse_args()
    counts = [int(n) for n in args.particles.split(",")]
    ctx = mp.get_context("spawn")
    print(
        "| particles | likelihood | type update | s/step (wall) | s/step (median time_s) | peak MB "
        "| position MAE [m] "
        "| final GOSPA [m] |"
    )
    print("|---|---|---|---|---|---|---|---|")
    times: dict[str, list[float]] = {}
    configs = [(n, v, 1e-12) for v in ("all-paths", "specular") for n in counts]
    configs.append((counts[len(counts) // 2], "all-paths", 0.0))
    for n, variant, min_w in configs:
        with ctx.Pool(1, maxtasksperchild=1) as pool:
            r = pool.apply(run_config, ((n, variant, args.seed, args.steps, min_w),))
        label = "exact" if min_w == 0 else f"prune < {min_w:g}"
        if min_w:
            times.setdefault(variant, []).append(r["time_s"])
        print(
            f"| {n} | {variant} | {label} | {r['wall_per_step']:.3f} | {r['time_s']:.3f} "
            f"| {r['peak_mb']:.0f} "
            f"| {r['mae']:.4f} | {r['gospa']:.3f} |",
            flush=True,
        )
    for variant, t in times.items():
        b = np.log(t[-1] / t[0]) / np.log(counts[-1] / counts[0])
        print(f"\n{variant}: time per step ~ N^{b:.2f} between N = {counts[0]} and N = {counts[-1]}")


if __name__ == "__main__":
    main()
