"""Particle SLAM speed: seconds per step, peak memory and the time by stage, against particle
count, the current code beside the previous approach.

For each particle count and likelihood the same workload (paper scenario, seed 1, the same
measurements and estimator stream) runs twice, interleaved, each in a fresh process (so the
peak memory is its own): the current code as ``--islands`` W islands in ``--processes`` P
forked processes (default 2 and this machine's cores, at most 2; docs/particles.md §Islands),
with ``--threads`` T threads each (default 1, docs/particles.md §Speed), and, as the baseline, the
previous approach (``--previous``): ``filter`` (one filter of N particles in one process, the
default) or ``murty`` (that and ``PmbmParams(batched=False)``: every particle through Murty's
enumeration and the scatter points computed per pair, docs/pmbm.md §Cost); with
``--previous-python PYTHON`` the previous side is one filter run by that interpreter, an
environment with an earlier checkout installed (``pip install`` of that checkout into its own
venv, not editable), so that code changes that have no switch are measured in one run too; that
checkout needs this script's API (``ParticleParams(threads=, islands=)``, ``filter_slam(...,
processes=)``, ``backend.filtering.run_islands``: 44d91e7 or later), and the folder each side
imported ``slam5g`` from is printed below the table.  Printed: the wall
time per step, its ratio (the speed-up), the CPU time per step of both (all processes and
threads), the CPU time of the critical path (the parent's own plus the longest island's when
they run in processes: the wall time on an otherwise idle machine) and its ratio, the peak
resident memory (with islands in processes: the parent's peak plus P times the largest island
process's, an upper bound since forked pages are shared) and the peak of the proportional set
size summed over the run's processes, sampled every 50 ms (Linux: forked pages counted once,
the memory the run takes), whether the two
runs' estimates are bit-identical (with W > 1 they are not: another estimator, the 10-seed check
is benchmarks/accuracy.py), the position MAE (k >= 3) and the final GOSPA, and the wall time per
step by stage of the previous approach's run (one filter: the stages of the islands' processes
are not visible to the parent):

- proposal: the informed proposal (:func:`slam5g.frontend.proposal.informed_proposal`);
- numerics: the batched map-update maths (detection, newborns and their Gaussians, the
  scatter points, the misdetections);
- bookkeeping: the rest of the map update (cost matrices, the batched single assignments or
  Murty, child keys, the new store and tables);
- resampling, and the rest of the step (weights, estimate, best pair);

and of the current run: islands (the wall time of the island runs, in processes or in turn) and
pooling (:func:`slam5g.frontend.islands.pooled`, in the parent).

Also the scaling exponent b of time ~ N^b between the smallest and the largest count.  The
machine's load (``os.getloadavg``) is printed with the table: on a shared machine absolute
times are pessimistic, and processes only gain when a core is free; the interleaved ratio is the
comparison, and ``--repeats R`` runs R interleaved pairs and keeps the fastest run of each side
(the one least disturbed by other jobs).  ``--out DIR`` writes the table to ``DIR/slam.md`` too.

    python benchmarks/slam.py [--particles 100,500,2000] [--likelihood all-paths,specular]
        [--islands W] [--processes P] [--threads T] [--previous filter|murty]
        [--previous-python PYTHON] [--repeats R] [--seed 1] [--steps 40] [--out DIR]
"""

from __future__ import annotations

import argparse
import functools
import json
import multiprocessing as mp
import os
import resource
import subprocess
import sys
import threading
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from slam5g.frontend.parallel import default_cores

STAGES = ("proposal", "numerics", "bookkeeping", "resampling", "other")
ISLAND_STAGES = ("islands", "pooling")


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


def _pss_kb(pid: int) -> int:
    """The proportional set size of process ``pid`` [kB] (its private pages, and its share of the
    pages it shares: forked pages are counted once over the processes); 0 if it has ended."""
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("Pss:"))
    except (OSError, StopIteration):
        return 0


def _tree_pss_kb(pid: int) -> int:
    """Σ Pss of ``pid`` and its descendants [kB]."""
    children: list[int] = []
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children") as f:
                children += [int(c) for c in f.read().split()]
    except OSError:
        pass
    return _pss_kb(pid) + sum(_tree_pss_kb(c) for c in children)


class _PssSampler(threading.Thread):
    """The peak of Σ Pss over this process and its children, sampled every ``interval`` s (Linux;
    None elsewhere): the memory the run took, forked pages counted once."""

    def __init__(self, interval: float = 0.05) -> None:
        super().__init__(daemon=True)
        self.interval, self.peak_kb = interval, 0
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.wait(self.interval):
            self.peak_kb = max(self.peak_kb, _tree_pss_kb(os.getpid()))

    def stop(self) -> float | None:
        self.done.set()
        self.join()
        return self.peak_kb / 1024.0 if os.path.exists("/proc/self/smaps_rollup") else None


def run_config(args: tuple[int, str, int, int, bool, int, int, int]) -> dict:
    particles, variant, seed, steps, batched, threads, islands, processes = args
    import slam5g
    import slam5g.backend.filtering as filtering_module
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
    _timed(filtering_module, "run_islands", clock, "islands")
    inner = filtering_module.run_islands

    def islands_cpu(*args, **kwargs):  # the longest island's CPU time when they run in processes
        runs, parallel = inner(*args, **kwargs)
        clock["island_cpu"] += max(r.cpu_seconds for r in runs) if parallel else 0.0
        return runs, parallel

    filtering_module.run_islands = islands_cpu
    _timed(filtering_module, "pooled", clock, "pooling")

    scenario = slam5g.load_scenario("paper").truncated(steps)
    estimator = scenario.estimator
    m = slam5g.simulate(scenario, slam5g.seed_stream(seed, SIMULATOR_STREAM))
    params = replace(slam5g.PmbmParams.from_config(estimator, variant), batched=batched)
    sampler = _PssSampler()
    sampler.start()
    t0, c0, d0 = time.perf_counter(), time.process_time(), _children_cpu()
    est = slam5g.filter_slam(
        m,
        estimator,
        params,
        slam5g.ParticleParams(particles=particles, threads=threads, islands=islands),
        slam5g.seed_stream(seed, ESTIMATOR_STREAM[variant]),
        processes=processes,
    )
    wall = time.perf_counter() - t0
    own = time.process_time() - c0
    cpu = own + _children_cpu() - d0
    pss = sampler.stop()
    metrics = slam5g.evaluate(est, "benchmark", truth=m.truth)
    stages = {
        "proposal": clock["proposal"],
        "numerics": clock["numerics"],
        "bookkeeping": clock["update"] - clock["numerics"],
        "resampling": clock["resampling"],
    }
    stages["other"] = clock["step"] - sum(stages.values())
    stages |= {s: clock[s] for s in ISLAND_STAGES}
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss if islands > 1 and processes > 1 else 0
    return {
        "wall_per_step": wall / steps,
        "cpu_per_step": cpu / steps,
        "critical_per_step": (own + clock["island_cpu"]) / steps,
        "stages": {k: v / steps for k, v in stages.items()},
        "peak_mb": (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss + min(processes, islands) * children)
        / 1024.0,
        "peak_pss_mb": pss,
        "package": str(Path(slam5g.__file__).resolve().parent),
        "mae": metrics["vehicle"]["position_mae"],
        "gospa": metrics["gospa"]["overall"][-1],
        "estimate": np.concatenate(
            [est.final.trajectory.ravel()] + [np.r_[s.vehicle, s.vehicle_cov.ravel()] for s in est.steps]
        ),
    }


def _mb(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.0f}"


def _children_cpu() -> float:
    """User + system CPU time of this process's finished children [s]."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def fresh(config: tuple, python: str | None = None) -> dict:
    """One configuration in a fresh process: spawned from this interpreter, or run by
    ``python`` (another environment's interpreter) through ``--worker``."""
    if python is None:
        with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
            return pool.submit(run_config, config).result()
    done = subprocess.run(
        [python, __file__, "--worker", json.dumps(config)], capture_output=True, text=True, check=False
    )
    if done.returncode != 0:
        raise SystemExit(f"{python} --worker {config}: exit {done.returncode}\n{done.stderr}")
    result = json.loads(done.stdout.splitlines()[-1])
    result["estimate"] = np.asarray(result["estimate"])
    return result


def _worker(config: str) -> None:
    """``--worker CONFIG``: run one configuration (JSON) and print its result as one JSON line."""
    result = run_config(tuple(json.loads(config)))
    result["estimate"] = result["estimate"].tolist()
    print(json.dumps(result))


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == "--worker":
        _worker(sys.argv[2])
        return
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--particles", default="100,500,2000")
    parser.add_argument("--likelihood", default="all-paths,specular")
    parser.add_argument("--islands", type=int, default=2, help="islands of the current run (default 2)")
    parser.add_argument("--processes", type=int, default=default_cores(), help="processes for the islands")
    parser.add_argument("--threads", type=int, default=1, help="threads of each filter (default 1)")
    parser.add_argument("--previous", choices=("filter", "murty"), default="filter")
    parser.add_argument(
        "--previous-python", default=None, help="the previous side run by this interpreter (another checkout)"
    )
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
        f"({os.cpu_count()} cores); current: {args.islands} island(s) in {args.processes} process(es), "
        f"{args.threads} thread(s) each; previous: one filter, one process, one thread"
        + (", batched=False (Murty for all)" if args.previous == "murty" else "")
        + (f", run by {args.previous_python}" if args.previous_python else ""),
        "",
        "| particles | likelihood | s/step | s/step, previous | speed-up | CPU s/step | CPU s/step, previous "
        "| critical-path CPU s/step | critical-path speed-up "
        "| peak MB | peak MB, previous | peak PSS MB | peak PSS MB, previous "
        "| identical | position MAE [m] | final GOSPA [m] | "
        + " | ".join(f"{s} s/step, previous" for s in STAGES)
        + " | "
        + " | ".join(f"{s} s/step" for s in ISLAND_STAGES)
        + " |",
        "|---" * (16 + len(STAGES) + len(ISLAND_STAGES)) + "|",
    ]
    print("\n".join(lines), flush=True)
    times: dict[str, list[float]] = {}
    packages: set[tuple[str, str]] = set()
    for variant in args.likelihood.split(","):
        for n in counts:
            runs = [
                (
                    fresh(
                        (n, variant, args.seed, args.steps, True, args.threads, args.islands, args.processes)
                    ),
                    fresh(
                        (n, variant, args.seed, args.steps, args.previous == "filter", 1, 1, 1),
                        args.previous_python,
                    ),
                )
                for _ in range(args.repeats)
            ]
            new = min((a for a, _ in runs), key=lambda r: r["wall_per_step"])
            old = min((b for _, b in runs), key=lambda r: r["wall_per_step"])
            times.setdefault(variant, []).append(new["wall_per_step"])
            packages.add((new["package"], old["package"]))
            same = np.array_equal(new["estimate"], old["estimate"])
            lines.append(
                f"| {n} | {variant} | {new['wall_per_step']:.3f} | {old['wall_per_step']:.3f} "
                f"| {old['wall_per_step'] / new['wall_per_step']:.2f} | {new['cpu_per_step']:.3f} "
                f"| {old['cpu_per_step']:.3f} | {new['critical_per_step']:.3f} "
                f"| {old['critical_per_step'] / new['critical_per_step']:.2f} | {new['peak_mb']:.0f} "
                f"| {old['peak_mb']:.0f} | {_mb(new['peak_pss_mb'])} | {_mb(old['peak_pss_mb'])} "
                f"| {'yes' if same else 'NO'} | {new['mae']:.4f} "
                f"| {new['gospa']:.3f} | "
                + " | ".join(f"{old['stages'][s]:.3f}" for s in STAGES)
                + " | "
                + " | ".join(f"{new['stages'][s]:.3f}" for s in ISLAND_STAGES)
                + " |"
            )
            print(lines[-1], flush=True)
    end = len(lines)
    lines += ["", f"Load average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}"]
    lines += [
        f"slam5g imported from {current} (current) and {previous} (previous)"
        for current, previous in packages
    ]
    if len(counts) > 1:
        for variant, t in times.items():
            b = np.log(t[-1] / t[0]) / np.log(counts[-1] / counts[0])
            lines.append(f"{variant}: time per step ~ N^{b:.2f} between N = {counts[0]} and N = {counts[-1]}")
    print("\n".join(lines[end:]), flush=True)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "slam.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
