"""Particle SLAM speed: seconds per step, peak memory and the time by stage, against particle
count, the current code beside the previous approach.

For each particle count and likelihood the same workload (paper scenario, seed 1, the same
measurements and estimator stream) runs twice, interleaved, each in a fresh process (so the
peak memory is its own): the current code with ``--threads`` threads (default: this machine's
cores, at most 2; docs/particles.md §Speed) and, as the baseline, the previous approach
(``--previous``): ``threads`` (the same code on one thread, the default) or ``murty``
(one thread and ``PmbmParams(batched=False)``: every particle through Murty's enumeration and
the scatter points computed per pair, docs/pmbm.md §Cost).  Printed: the wall time per step,
its ratio (the speed-up), the CPU time per step of both (all threads), the peak resident
memory, whether the two runs' estimates are bit-identical, the position MAE (k >= 3) and the
final GOSPA, and the current code's wall time per step by stage:

- proposal: the informed proposal (:func:`slam5g.frontend.proposal.informed_proposal`);
- numerics: the batched map-update maths (detection, newborns and their Gaussians, the
  scatter points, the misdetections);
- bookkeeping: the rest of the map update (cost matrices, the batched single assignments or
  Murty, child keys, the new store and tables);
- resampling, and the rest of the step (weights, estimate, best pair).

Also the scaling exponent b of time ~ N^b between the smallest and the largest count.  The
machine's load (``os.getloadavg``) is printed with the table: on a shared machine absolute
times are pessimistic, and threads only gain when a core is free; the interleaved ratio is the
comparison, and ``--repeats R`` runs R interleaved pairs and keeps the fastest run of each side
(the one least disturbed by other jobs).  ``--out DIR`` writes the table to ``DIR/slam.md`` too.

    python benchmarks/slam.py [--particles 100,500,2000] [--likelihood all-paths,specular]
        [--threads T] [--previous threads|murty] [--repeats R] [--seed 1] [--steps 40] [--out DIR]
"""

from __future__ import annotations

import argparse
import functools
import multiprocessing as mp
import os
import resource
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from slam5g.frontend.parallel import default_cores

STAGES = ("proposal", "numerics", "bookkeeping", "resampling", "other")


def _timed(owner, name: str, clock: Counter, key: str) -> None:
    """Replace ``owner.name`` by a wrapper that adds its wall time to ``clock[key]``."""
    inner = getattr(owner, name)

    @functools.wraps(inner)
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            clock[key] += time.perf_counter() - start

    setattr(owner, name, wrapper)


def run_config(args: tuple[int, str, int, int, bool, int]) -> dict:
    particles, variant, seed, steps, batched, threads = args
    import slam5g
    import slam5g.frontend.particles as particles_module
    import slam5g.frontend.pmbm as pmbm_module
    from slam5g.frontend.sensor import StepClusters
    from slam5g.model.simulate import SIMULATOR_STREAM
    from slam5g.pipeline import ESTIMATOR_STREAM

    clock: Counter = Counter()
    _timed(particles_module, "informed_proposal", clock, "proposal")
    _timed(particles_module.ParticleSlam, "_apply_resampling", clock, "resampling")
    _timed(particles_module.ParticleSlam, "step", clock, "step")
    _timed(pmbm_module.PmbmFilter, "update", clock, "update")
    # map_slices runs detect, newborns and newborn_gaussians (on threads: timed around them)
    for name in ("map_slices", "misdetect", "detection_probabilities"):
        _timed(pmbm_module, name, clock, "numerics")
    _timed(StepClusters, "scatter_points", clock, "numerics")

    scenario = slam5g.load_scenario("paper").truncated(steps)
    estimator = scenario.estimator
    m = slam5g.simulate(scenario, slam5g.seed_stream(seed, SIMULATOR_STREAM))
    params = replace(slam5g.PmbmParams.from_config(estimator, variant), batched=batched)
    t0, c0 = time.perf_counter(), time.process_time()
    est = slam5g.filter_slam(
        m,
        estimator,
        params,
        slam5g.ParticleParams(particles=particles, threads=threads),
        slam5g.seed_stream(seed, ESTIMATOR_STREAM[variant]),
    )
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    metrics = slam5g.evaluate(est, "benchmark", truth=m.truth)
    stages = {
        "proposal": clock["proposal"],
        "numerics": clock["numerics"],
        "bookkeeping": clock["update"] - clock["numerics"],
        "resampling": clock["resampling"],
    }
    stages["other"] = clock["step"] - sum(stages.values())
    return {
        "wall_per_step": wall / steps,
        "cpu_per_step": cpu / steps,
        "stages": {k: v / steps for k, v in stages.items()},
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "mae": metrics["vehicle"]["position_mae"],
        "gospa": metrics["gospa"]["overall"][-1],
        "estimate": np.concatenate(
            [est.final.trajectory.ravel()] + [np.r_[s.vehicle, s.vehicle_cov.ravel()] for s in est.steps]
        ),
    }


def fresh(config: tuple) -> dict:
    """One configuration in a fresh process."""
    with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
        return pool.submit(run_config, config).result()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--particles", default="100,500,2000")
    parser.add_argument("--likelihood", default="all-paths,specular")
    parser.add_argument("--threads", type=int, default=default_cores())
    parser.add_argument("--previous", choices=("threads", "murty"), default="threads")
    parser.add_argument(
        "--repeats", type=int, default=1, help="interleaved pairs of runs; the fastest of each is shown"
    )
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--out", type=Path, default=None, help="also write the table to OUT/slam.md")
    args = parser.parse_args()
    counts = [int(n) for n in args.particles.split(",")]
    lines = [
        f"Load average at the start: {' '.join(f'{x:.2f}' for x in os.getloadavg())} "
        f"({os.cpu_count()} cores); current: {args.threads} thread(s), previous: "
        + ("one thread" if args.previous == "threads" else "one thread, batched=False (Murty for all)"),
        "",
        "| particles | likelihood | s/step | s/step, previous | speed-up | CPU s/step | CPU s/step, previous "
        "| peak MB | peak MB, previous | identical | position MAE [m] | final GOSPA [m] | "
        + " | ".join(f"{s} s/step" for s in STAGES)
        + " |",
        "|---" * (12 + len(STAGES)) + "|",
    ]
    print("\n".join(lines), flush=True)
    times: dict[str, list[float]] = {}
    for variant in args.likelihood.split(","):
        for n in counts:
            runs = [
                (
                    fresh((n, variant, args.seed, args.steps, True, args.threads)),
                    fresh((n, variant, args.seed, args.steps, args.previous == "threads", 1)),
                )
                for _ in range(args.repeats)
            ]
            new = min((a for a, _ in runs), key=lambda r: r["wall_per_step"])
            old = min((b for _, b in runs), key=lambda r: r["wall_per_step"])
            times.setdefault(variant, []).append(new["wall_per_step"])
            same = np.array_equal(new["estimate"], old["estimate"])
            lines.append(
                f"| {n} | {variant} | {new['wall_per_step']:.3f} | {old['wall_per_step']:.3f} "
                f"| {old['wall_per_step'] / new['wall_per_step']:.2f} | {new['cpu_per_step']:.3f} "
                f"| {old['cpu_per_step']:.3f} | {new['peak_mb']:.0f} "
                f"| {old['peak_mb']:.0f} | {'yes' if same else 'NO'} | {new['mae']:.4f} "
                f"| {new['gospa']:.3f} | " + " | ".join(f"{new['stages'][s]:.3f}" for s in STAGES) + " |"
            )
            print(lines[-1], flush=True)
    lines += ["", f"Load average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}"]
    if len(counts) > 1:
        for variant, t in times.items():
            b = np.log(t[-1] / t[0]) / np.log(counts[-1] / counts[0])
            lines.append(f"{variant}: time per step ~ N^{b:.2f} between N = {counts[0]} and N = {counts[-1]}")
    print("\n".join(lines[-len(times) - 2 :]), flush=True)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "slam.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
