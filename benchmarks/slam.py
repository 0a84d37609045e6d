"""Particle SLAM speed: median seconds per step and peak memory against particle count.

Every configuration runs in a fresh process, one after another (so the peak memory is its own
and the timings are comparable), on the same measurements (paper scenario, seed 1).  Printed:
the median wall time per step from the benchmark's clock and the median ``time_s`` that
``slam5g run`` records, the peak resident memory, the position MAE (k >= 3), and the scaling
exponent b of time ~ N^b between the smallest and the largest particle count.  Also the exact
type update (``min_type_weight = 0``) beside the default pruning threshold, with the accuracy of
both.

``--out DIR`` writes the table to ``DIR/slam.md`` too.

    python benchmarks/slam.py [--particles 100,500,2000] [--seed 1] [--steps 40] [--out DIR]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np


def run_config(args: tuple[int, str, int, int, float]) -> dict:
    particles, variant, seed, steps, min_type_weight = args
    import slam5g
    from slam5g.model.simulate import SIMULATOR_STREAM
    from slam5g.pipeline import ESTIMATOR_STREAM

    scenario = slam5g.load_scenario("paper").truncated(steps)
    estimator = scenario.estimator
    m = slam5g.simulate(scenario, slam5g.seed_stream(seed, SIMULATOR_STREAM))
    params = replace(slam5g.PmbmParams.from_config(estimator, variant), min_type_weight=min_type_weight)
    t0 = time.perf_counter()
    est = slam5g.filter_slam(
        m,
        estimator,
        params,
        slam5g.ParticleParams(particles=particles),
        slam5g.seed_stream(seed, ESTIMATOR_STREAM[variant]),
    )
    wall = time.perf_counter() - t0
    metrics = slam5g.evaluate(est, "benchmark", truth=m.truth)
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
    parser.add_argument("--out", type=Path, default=None, help="also write the table to OUT/slam.md")
    args = parser.parse_args()
    counts = [int(n) for n in args.particles.split(",")]
    ctx = mp.get_context("spawn")
    lines = [
        "| particles | likelihood | type update | s/step (wall) | s/step (median time_s) | peak MB "
        "| position MAE [m] | final GOSPA [m] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    print("\n".join(lines), flush=True)
    times: dict[str, list[float]] = {}
    configs = [(n, v, 1e-12) for v in ("all-paths", "specular") for n in counts]
    configs.append((counts[len(counts) // 2], "all-paths", 0.0))
    for n, variant, min_w in configs:
        with ProcessPoolExecutor(1, mp_context=ctx) as pool:  # a fresh process per configuration
            r = pool.submit(run_config, (n, variant, args.seed, args.steps, min_w)).result()
        label = "exact" if min_w == 0 else f"prune < {min_w:g}"
        if min_w:
            times.setdefault(variant, []).append(r["time_s"])
        lines.append(
            f"| {n} | {variant} | {label} | {r['wall_per_step']:.3f} | {r['time_s']:.3f} "
            f"| {r['peak_mb']:.0f} | {r['mae']:.4f} | {r['gospa']:.3f} |"
        )
        print(lines[-1], flush=True)
    if len(counts) > 1:
        lines.append("")
        for variant, t in times.items():
            b = np.log(t[-1] / t[0]) / np.log(counts[-1] / counts[0])
            lines.append(f"{variant}: time per step ~ N^{b:.2f} between N = {counts[0]} and N = {counts[-1]}")
        print("\n".join(lines[-len(times) - 1 :]), flush=True)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "slam.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
