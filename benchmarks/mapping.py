"""Known-vehicle mapping: time per step and accuracy of the landmark update.

For each scenario, seed and update — the d̂ rows linearised analytically (EKF) or by statistical
linear regression (SLR), once about the prior or iterated about the posterior — the PMBM map
filter runs along the true trajectory; printed are the median time per step and per 40-step run,
the final overall GOSPA, the final RMS landmark error against the bound, and the landmark NEES
(eᵀ P⁻¹ e of the final estimate of each true landmark, averaged; 3 is consistent).

    python benchmarks/mapping.py [--seeds 10] [--scenarios paper,straight,...]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from slam5g.backend.filtering import filter_known_vehicle
from slam5g.frontend.params import PmbmParams
from slam5g.model.simulate import SIMULATOR_STREAM, seed_stream, simulate

from slam5g.catalog import load_scenario
from slam5g.metrics import evaluate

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
    args = parser.parse_args()
    print(
        "| scenario | likelihood | update | s/step (median) | s/run | final GOSPA [m] | RMS error [m] "
        "| bound RMS [m] | NEES |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name in args.scenarios.split(","):
        scenario = load_scenario(resolve(name))
        data = [simulate(scenario, seed_stream(s, SIMULATOR_STREAM)) for s in range(args.seeds)]
        for variant in ("all-paths", "specular"):
            for update in args.updates.split(","):
                linearisation, iterations = update.split(":")
                params = replace(
                    PmbmParams.from_scenario(scenario, variant),
                    linearisation=linearisation,
                    iterations=int(iterations),
                )
                per_step, per_run, gospa, errors, nees, bound = [], [], [], [], [], []
                for m in data:
                    t0 = time.perf_counter()
                    est = filter_known_vehicle(m, params)
                    per_run.append(time.perf_counter() - t0)
                    per_step += [s.time_s for s in est.steps]
                    gospa.append(evaluate(est, "")["gospa"]["overall"][-1])
                    e, n = landmark_errors(est)
                    errors += e
                    nees += n
                    bound += np.sum(est.bound.landmark_std**2, axis=1).tolist()
                label = f"{linearisation.upper()} x{iterations}"
                print(
                    f"| {name} | {variant} | {label} | {np.median(per_step):.4f} "
                    f"| {np.median(per_run):.3f} | "
                    f"{np.mean(gospa):.3f} | {np.sqrt(np.mean(np.square(errors))):.3f} | "
                    f"{np.sqrt(np.mean(bound)):.3f} | {np.mean(nees):.2f} |"
                )


if __name__ == "__main__":
    main()
