"""The cost of the fragment columns: particle SLAM on physical-layer clusters with and without
the fragments of a landmark (docs/realism.md §Cost), side by side in one run.

The paper scenario's measurements of one seed through ``--channel phy`` (made once), then the
particle SLAM filter (all paths) with the shipped table ``paper`` and with the same table
without its ``landmark_rate`` (the fragment columns off, R0 alone), alternating ``--repeats``
times so that both see the same machine.  Printed per particle count: the median seconds a step
of each, their ratio, and the final GOSPA and position MAE of the last run of each.  On the
table channel (Table I, no fragments row) the association is the one before, bit for bit, so
there is nothing to compare there.

    python benchmarks/fragments.py [--particles 200,2000] [--steps 40] [--seed 0] [--repeats 2]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from slam5g.catalog import load_likelihood_table, load_scenario
from slam5g.metrics import evaluate
from slam5g.model.likelihood_file import LikelihoodTable
from slam5g.model.measurements import write_measurements
from slam5g.pipeline import RunRequest, run_filter, simulate_measurements


def tables() -> dict[str, LikelihoodTable]:
    shipped = load_likelihood_table("paper")
    off = replace(shipped.model.fragments, landmark_rate=())
    return {
        "with fragment columns": shipped,
        "without": LikelihoodTable(shipped.model.with_fragments(off), shipped.provenance, shipped.file),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--particles", default="200,2000")
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    scenario = load_scenario("paper").truncated(args.steps)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "measurements.json"
        m, _ = simulate_measurements(scenario, args.seed, "phy")
        write_measurements(m, path)
        print(f"paper scenario, phy channel, seed {args.seed}, {args.steps} steps, all paths")
        print(
            "| particles | with fragment columns [s/step] | without [s/step] | ratio "
            "| final GOSPA with / without [m] | position MAE with / without [m] |"
        )
        print("|---|---|---|---|---|---|")
        for n in (int(x) for x in args.particles.split(",")):
            times: dict[str, list[float]] = {name: [] for name in tables()}
            metrics = {}
            for _ in range(args.repeats):
                for name, table in tables().items():
                    request = RunRequest(
                        scenario=scenario,
                        scenario_label="paper",
                        out=Path(folder),
                        likelihoods=("all-paths",),
                        measurements=path,
                        particles=n,
                        seed=args.seed,
                        likelihood_table=table,
                    )
                    t0 = time.perf_counter()
                    estimate = run_filter(request, m, "all-paths")
                    times[name].append((time.perf_counter() - t0) / len(m.steps))
                    metrics[name] = evaluate(estimate, name)
            with_, without = (float(np.median(v)) for v in times.values())
            gospa = " / ".join(f"{metrics[k]['final']['gospa_overall']:.2f}" for k in times)
            mae = " / ".join(f"{metrics[k]['vehicle']['position_mae']:.3f}" for k in times)
            print(
                f"| {n} | {with_:.3f} | {without:.3f} | {with_ / without:.2f} | {gospa} | {mae} |", flush=True
            )


if __name__ == "__main__":
    main()
