"""The fixed-type smoother with and without a robust kernel on physical-layer measurements
(docs/smoother.md §Robust kernels), against the filter whose hypothesis it refines.

On the physical layer the channel estimator sometimes puts two walls' paths into one cluster;
with the Gaussian diffuse-distance factor such a cluster can pull a landmark far from the filter's
estimate.  Per seed: the paper scenario through ``--channel phy``, the particle SLAM filter
(all paths, the calibrated table ``paper``), then the smoother of its best hypothesis with
Gaussian factors and with each kernel.  Printed (and written as JSON with ``--out``): per
estimator the final GOSPA, the mean GOSPA, the position MAE and the number of seeds whose final
GOSPA exceeds the filter's by more than 1 m, each with its mean and 95 % t-interval over seeds.

    python benchmarks/robust.py [--seeds 0:10] [--particles 200] [--steps K]
        [--kernels huber,cauchy] [--table paper] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from slam5g.catalog import load_likelihood_table, load_scenario
from slam5g.factors.kernels import parse_robust
from slam5g.metrics import evaluate
from slam5g.pipeline import RunRequest, run_filter, run_smoother, simulate_measurements
from slam5g.report import interval

FIGURES = ("final_gospa", "mean_gospa", "position_mae", "seconds")


def one_seed(seed: int, args: argparse.Namespace, kernels: list[tuple[str, float]]) -> dict[str, dict]:
    scenario = load_scenario("paper")
    if args.steps is not None:
        scenario = scenario.truncated(args.steps)
    m, _ = simulate_measurements(scenario, seed, "phy")
    request = RunRequest(
        scenario=scenario,
        scenario_label="paper",
        out=Path("unused"),
        likelihoods=("all-paths",),
        particles=args.particles,
        seed=seed,
        channel="phy",
        likelihood_table=load_likelihood_table(args.table),
    )
    filtered = run_filter(request, m, "all-paths")
    estimates = {"filter": (filtered, filtered.runtime.total_s)}
    for robust in (None, *kernels):
        t0 = time.perf_counter()
        (smoothed,) = run_smoother(replace(request, robust=robust), m, filtered)
        name = "smoother" if robust is None else f"smoother {robust[0]}:{robust[1]:g}"
        estimates[name] = (smoothed, time.perf_counter() - t0)
    out = {}
    for name, (estimate, seconds) in estimates.items():
        e = evaluate(estimate, name)
        out[name] = {
            "final_gospa": e["final"]["gospa_overall"],
            "mean_gospa": e["gospa"]["overall_mean"],
            "position_mae": e["vehicle"]["position_mae"],
            "seconds": seconds,
        }
    return out


def cell(values: list[float]) -> str:
    """Mean ± the half-width of its 95 % t-interval over seeds."""
    mean, half = interval(values)
    return f"{mean:.3g} ± {half:.2g}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0:10", help="A:B (default 0:10)")
    parser.add_argument("--particles", type=int, default=200)
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--kernels", default="huber,cauchy", help="comma-separated KERNEL[:K]")
    parser.add_argument("--table", default="paper", help="likelihood table (default: paper)")
    parser.add_argument("--out", default=None, help="JSON file of the per-seed figures")
    args = parser.parse_args()
    a, b = (int(x) for x in args.seeds.split(":"))
    kernels = [parse_robust(k) for k in args.kernels.split(",") if k]
    per_seed = {}
    for seed in range(a, b):
        per_seed[seed] = one_seed(seed, args, kernels)
        finals = ", ".join(f"{n} {r['final_gospa']:.2f}" for n, r in per_seed[seed].items())
        print(f"seed {seed}: final GOSPA {finals}", flush=True)
    names = list(next(iter(per_seed.values())))
    print(f"\n{b - a} seeds, {args.particles} particles, table {args.table!r}, all paths, phy channel\n")
    print(
        "| estimator | final GOSPA [m] | mean GOSPA [m] | position MAE [m] "
        "| seeds final GOSPA > filter + 1 m | s per run |"
    )
    print("|---|---|---|---|---|---|")
    for name in names:
        col = {k: [per_seed[s][name][k] for s in per_seed] for k in FIGURES}
        filt = [per_seed[s]["filter"]["final_gospa"] for s in per_seed]
        worse = sum(g > f + 1.0 for g, f in zip(col["final_gospa"], filt, strict=True))
        print(
            f"| {name} | {cell(col['final_gospa'])} | {cell(col['mean_gospa'])} | "
            f"{cell(col['position_mae'])} | {worse}/{len(per_seed)} | {np.mean(col['seconds']):.2f} |"
        )
    if args.out:
        Path(args.out).write_text(json.dumps(per_seed, indent=1))


if __name__ == "__main__":
    main()
