"""SLAM end to end on channel-estimator output: the paper's claims with the calibrated table and
with Table I (docs/calibration.md §End to end).

Per seed, the physical layer makes the measurements once (docs/phy.md §Measurements; kept in
``OUT/trials/seed<S>/measurements.json``), then for each likelihood table (the calibrated ones,
``--table``, by default the shipped ``paper`` and ``paper-robust``, and the paper's Table I) and
each likelihood (all paths, specular only): the PMBM map filter along the true trajectory (the
paper's mapping experiment), the particle SLAM filter and the GTSAM smoother of its best
hypothesis. Trials run on Dask and resume (a seed whose metrics are there is skipped). The report,
``OUT/end-to-end.md``, gives per configuration:

- the paper's mapping claim: the fraction of seeds with the VR and one MR wall mapped by step 2
  and the other MR by step 4 (with all paths; the paper: later with the specular path only), and
  the median time to map per wall;
- the mean GOSPA per type and the final overall GOSPA;
- the vehicle position MAE beside the bound's RMSE, the vehicle NEES (4 dof: 4 expected) as the
  median over steps k ≥ 3 of each seed (the mean over steps beside it: a collapsed particle cloud
  makes single steps' NEES huge);
- the mean landmark NEES of the final map (3 dof: 3 expected), each true wall against the
  estimate of its type nearest to it within 10 m.

    python examples/end_to_end.py [--seeds 0:10] [--particles 500] [--table NAME_OR_FILE ...]
        [--steps K] [--workers 2] [--out end-to-end]
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from slam5g.backend.estimate import Estimate
from slam5g.catalog import load_likelihood_table, load_scenario
from slam5g.metrics import evaluate
from slam5g.model.documents import load_json, write_atomic
from slam5g.model.measurements import read_measurements, write_measurements
from slam5g.pipeline import RunRequest, run_filter, run_smoother, simulate_measurements
from slam5g.sweep import TRIALS, parse_seeds, run_sweep

TABLES = ("paper", "paper-robust")
LIKELIHOODS = ("all-paths", "specular")


def landmark_nees(estimate: Estimate, radius: float = 10.0) -> list[float]:
    """e^T P^-1 e of every true surface against the nearest final-map estimate of its type
    within ``radius`` [m] (none counted when there is none)."""
    out = []
    for kind, x in estimate.truth.landmarks:
        near = [e for e in estimate.final.map if e.type == kind and np.linalg.norm(e.position - x) < radius]
        if near:
            e = min(near, key=lambda e: float(np.linalg.norm(e.position - x)))
            d = e.position - x
            try:
                out.append(float(d @ np.linalg.solve(e.cov, d)))
            except np.linalg.LinAlgError:
                continue
    return out


def summary(estimate: Estimate) -> dict[str, Any]:
    m = evaluate(estimate, estimate.backend)
    nees = [v for v in (m["vehicle"]["nees"] or []) if v is not None]
    return {
        "time_to_map": m["time_to_map"],
        "gospa_per_type": {t: float(np.mean(v)) for t, v in m["gospa"]["per_type"].items()},
        "final_gospa": m["final"]["gospa_overall"],
        "position_mae": m["vehicle"]["position_mae"],
        "bound_rmse": m["vehicle"]["position_bound_rmse"],
        "vehicle_nees": float(np.mean(nees[2:])) if len(nees) > 2 else None,
        "vehicle_nees_median": float(np.median(nees[2:])) if len(nees) > 2 else None,
        "landmark_nees": landmark_nees(estimate),
    }


def run_seed(trial: dict[str, Any], out: str) -> dict[str, Any]:
    """All configurations of one seed (a sweep trial); never raises."""
    folder = Path(out) / TRIALS / trial["name"]
    folder.mkdir(parents=True, exist_ok=True)
    try:
        scenario = load_scenario("paper")
        if trial["steps"]:
            scenario = scenario.truncated(trial["steps"])
        path = folder / "measurements.json"
        if not path.exists():
            m, _ = simulate_measurements(scenario, trial["seed"], "phy")
            write_measurements(m, path)
        m = read_measurements(path)
        tables = {Path(t).stem: load_likelihood_table(t) for t in trial["tables"]}
        tables["table-i"] = None
        results: dict[str, Any] = {}
        for name, table in tables.items():
            for lik in LIKELIHOODS:
                base = dict(
                    scenario=scenario,
                    scenario_label="paper",
                    out=folder,
                    likelihoods=(lik,),
                    measurements=path,
                    particles=trial["particles"],
                    seed=trial["seed"],
                    likelihood_table=table,
                )
                known = run_filter(RunRequest(**base, known_vehicle=True), m, lik)
                request = RunRequest(**base)
                filtered = run_filter(request, m, lik)
                (smoothed,) = run_smoother(request, m, filtered)
                results[f"{name}/{lik}"] = {
                    "mapping": summary(known),
                    "filter": summary(filtered),
                    "smoother": summary(smoothed),
                }
        write_atomic(folder / "metrics.json", json.dumps(results, allow_nan=False))
        return {"trial": trial["name"], "ok": True}
    except Exception as e:  # recorded; the other seeds go on
        return {"trial": trial["name"], "ok": False, "error": f"{type(e).__name__}: {e}"}


class Trial(dict):
    """A seed's trial as plain data, with the ``name`` the sweep machinery files it under."""

    @property
    def name(self) -> str:
        return self["name"]


def finished(trial: Trial, out: Path) -> bool:
    try:
        load_json(out / TRIALS / trial.name / "metrics.json")
        return True
    except Exception:
        return False


def mean(values: list[float]) -> float:
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.mean(v)) if v else math.nan


def interval(values: list[float]) -> str:
    """mean ± 1.96 standard errors over seeds."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if len(v) < 2:
        return f"{mean(list(v)):.3g}"
    return f"{v.mean():.3g} ± {1.96 * v.std(ddof=1) / math.sqrt(len(v)):.2g}"


def t2m(r: dict[str, Any], wall: str) -> float:
    """The step at which ``wall`` was first mapped (inf: never)."""
    v = r["time_to_map"].get(wall)
    return math.inf if v is None else v


def claim_holds(r: dict[str, Any], vr: list[str], mr: list[str]) -> bool:
    """The paper's claim: the VR and one MR wall mapped by step 2, the other MR by step 4."""
    mr_times = [t2m(r, w) for w in mr]
    return all(t2m(r, w) <= 2 for w in vr) and min(mr_times) <= 2 and max(mr_times) <= 4


def report(per_seed: list[dict[str, Any]], walls: list[str]) -> str:
    vr = [w for w in walls if w.startswith("VR")]
    mr = [w for w in walls if w.startswith("MR")]
    lines = [
        "| table | likelihood | estimator | paper's claim (VR, MR by 2; MR by 4) | median time to map "
        + " ".join(walls)
        + " | GOSPA "
        + " / ".join(("SM", "MR", "VR"))
        + " | final GOSPA | position MAE | bound RMSE | vehicle NEES median (mean) | landmark NEES |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for config in per_seed[0]:
        table, lik = config.split("/")
        for est in ("mapping", "filter", "smoother"):
            rows = [s[config][est] for s in per_seed]

            claim = [claim_holds(r, vr, mr) for r in rows]
            medians = " ".join(f"{np.median([t2m(r, w) for r in rows]):g}" for w in walls)
            gospa = " / ".join(
                interval([r["gospa_per_type"].get(t) for r in rows]) for t in ("SM", "MR", "VR")
            )
            vehicle = "- | - | - | "
            if est != "mapping":
                mae = interval([r["position_mae"] for r in rows])
                bound = mean([r["bound_rmse"] for r in rows])
                nees = interval([r.get("vehicle_nees_median") for r in rows])
                vehicle = f"{mae} | {bound:.3g} | {nees} ({mean([r['vehicle_nees'] for r in rows]):.3g}) | "
            lines.append(
                f"| {table} | {lik} | {est} | {sum(claim)}/{len(claim)} | {medians} | {gospa} | "
                f"{interval([r['final_gospa'] for r in rows])} | {vehicle}"
                f"{interval([v for r in rows for v in r['landmark_nees']])} |"
            )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0:10")
    parser.add_argument("--particles", type=int, default=500)
    parser.add_argument(
        "--table",
        action="append",
        help="a calibrated likelihood table (file or shipped name), repeatable; default: "
        + ", ".join(TABLES),
    )
    parser.add_argument("--steps", type=int)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="end-to-end")
    args = parser.parse_args()
    out = Path(args.out)
    tables = args.table or list(TABLES)
    for t in tables:
        load_likelihood_table(t)  # validated before anything runs
    trials = [
        Trial(name=f"seed{s}", seed=s, particles=args.particles, tables=tables, steps=args.steps)
        for s in parse_seeds(args.seeds)
    ]
    done = run_sweep(trials, out, args.workers, progress=True, trial_function=run_seed, finished=finished)
    for failure in done["failed"]:
        print(f"failed: {failure['trial']}: {failure['error']}")
    per_seed = [load_json(out / TRIALS / t.name / "metrics.json") for t in trials if finished(t, out)]
    scenario = load_scenario("paper")
    walls = [f"{t}:{j}" for j, (t, _) in enumerate(scenario.landmarks())]
    text = (
        f"# End to end on the physical layer: {len(per_seed)} seeds, {args.particles} particles\n\n"
        f"Calibrated tables: {', '.join(f'`{t}`' for t in tables)}. Intervals: mean ± 1.96 standard "
        "errors over seeds.\n\n" + report(per_seed, walls) + "\n"
    )
    (out / "end-to-end.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
