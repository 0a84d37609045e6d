"""Known-vehicle mapping: time per step and accuracy of the landmark update.

For each scenario, seed and update — the d̂ rows linearised analytically (EKF) or by statistical
linear regression (SLR), once about the prior or iterated about the posterior — the PMBM map
filter runs along the true trajectory; printed are the median time per step and per 40-step run,
the final overall GOSPA, the final RMS landmark error against the bound, and the landmark NEES
(eᵀ P⁻¹ e of the final estimate of each true landmark, averaged; 3 is consistent).

``--steps K`` runs the first K steps only; ``--out DIR`` writes the table to ``DIR/mapping.md``
too.

    python benchmarks/mapping.py [--seeds 10] [--scenarios paper,straight,...] [--updates ekf:1,...]
        [--steps 40] [--out DIR]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import slam5g
from slam5g.model.simulate import SIMULATOR_STREAM

ROOT = Path(__file__).resolve().parents[1]
TEST_SCENARIOS = ROOT / "tests" / "data" / "scenarios"


def resolve(name: str) -> str:
    path = TEST_SCENARIOS / f"{name}.toml"
    return str(path) if path.exists() else name


def landmark_errors(estimate) -> tuple[list[float], list[float]]:
    """Per true landmark: the error of the nearest estimate of its type and its NEES."""
    errors, nees = [], []
    for t, x in estimate.truth.landmarks:
        same = [e for e in estimate.final.map if e.type == t]
        if not same:
            continue
        e = min(same, key=lambda e: np.linalg.norm(e.position - x))
        d = e.position - x
        errors.append(float(np.linalg.norm(d)))
        nees.append(float(d @ np.linalg.solve(e.cov, d)))
    return errors, nees


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--scenarios", default="paper,offset_bs,six_surfaces,straight")
    parser.add_argument("--updates", default="ekf:1,ekf:2,slr:1,slr:2", help="linearisation:iterations, ...")
    parser.add_argument("--steps", type=int, default=None, help="the first STEPS steps only (default: all)")
    parser.add_argument("--out", type=Path, default=None, help="also write the table to OUT/mapping.md")
    args = parser.parse_args()
    if args.seeds < 1:
        parser.error("--seeds: expected at least 1")
    lines = [
        "| scenario | likelihood | update | s/step (median) | s/run | final GOSPA [m] | RMS error [m] "
        "| bound RMS [m] | NEES |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    print("\n".join(lines), flush=True)
    for name in args.scenarios.split(","):
        scenario = slam5g.load_scenario(resolve(name))
        if args.steps is not None:
            scenario = scenario.truncated(args.steps)
        data = [slam5g.simulate(scenario, slam5g.seed_stream(s, SIMULATOR_STREAM)) for s in range(args.seeds)]
        for variant in ("all-paths", "specular"):
            for update in args.updates.split(","):
                linearisation, iterations = update.split(":")
                params = replace(
                    slam5g.PmbmParams.from_config(scenario.estimator, variant),
                    linearisation=linearisation,
                    iterations=int(iterations),
                )
                per_step, per_run, gospa, errors, nees, bound = [], [], [], [], [], []
                for m in data:
                    t0 = time.perf_counter()
                    est = slam5g.filter_known_vehicle(m, params, m.truth.trajectory)
                    per_run.append(time.perf_counter() - t0)
                    est = slam5g.with_truth(est, m, scenario)  # the truth and the landmark bound
                    per_step += [s.time_s for s in est.steps]
                    gospa.append(slam5g.evaluate(est, "")["gospa"]["overall"][-1])
                    e, n = landmark_errors(est)
                    errors += e
                    nees += n
                    bound += np.sum(est.bound.landmark_std**2, axis=1).tolist()
                label = f"{linearisation.upper()} x{iterations}"
                lines.append(
                    f"| {name} | {variant} | {label} | {np.median(per_step):.4f} "
                    f"| {np.median(per_run):.3f} | "
                    f"{np.mean(gospa):.3f} | {np.sqrt(np.mean(np.square(errors))):.3f} | "
                    f"{np.sqrt(np.mean(bound)):.3f} | {np.mean(nees):.2f} |"
                )
                print(lines[-1], flush=True)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "mapping.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
