"""SLAM end to end on channel-estimator output: the paper's claims with the calibrated table and
with Table I (docs/calibration.md §End to end), and the realism study of the fragments
(docs/realism.md §Study).

Per seed, the physical layer makes the measurements once (docs/phy.md §Measurements; kept in
``OUT/trials/seed<S>/measurements.json``; ``--channel sionna`` on ray-traced paths, ``--depth``
bounces), then for
each likelihood table (the calibrated ones, ``--table``, by default the shipped ``paper`` and
``paper-robust``, and the paper's Table I unless ``--without-table-i``) and each likelihood (all
paths, specular only), the estimators of ``--estimators``: the PMBM map filter along the true
trajectory (``mapping``, the paper's mapping experiment), the particle SLAM filter (``filter``)
and the GTSAM smoother of its best hypothesis (``smoother``, which needs the filter).
``--ablate-fragments`` adds, for each table with a fragments row (docs/likelihood.md
§Fragments), the same table without the fragments of a landmark (``NAME-no-landmark-fragments``,
where it has them) and without the row (``NAME-no-fragments``). Trials run on Dask and resume (a
seed whose metrics are there is skipped). The report, ``OUT/end-to-end.md``, gives per
configuration:

- the paper's mapping claim: the fraction of seeds with the VR and one MR wall mapped by step 2
  and the other MR by step 4 (with all paths; the paper: later with the specular path only), and
  the median time to map per wall;
- the mean GOSPA per type and the final overall GOSPA;
- the seeds whose final map holds a false landmark (an estimate more than 10 m from every true
  landmark) and a missed one (a true landmark with no estimate within 10 m);
- the clusters per step that only clutter or a fragment could explain (mapping; mean and the
  largest), and the runs that stopped because a step had no possible association (a
  configuration that cannot explain a cluster; the other configurations of the seed go on, and
  the paired differences leave the seed out);
- the vehicle position MAE beside the bound's RMSE, the vehicle NEES (4 dof: 4 expected) as the
  median over steps k ≥ 3 of each seed (the mean over steps beside it: a collapsed particle cloud
  makes single steps' NEES huge);
- the mean landmark NEES of the final map (3 dof: 3 expected), each true wall against the
  estimate of its type nearest to it within 10 m;

and paired differences over seeds (mean and 95 % t-interval): all paths − specular per table and
estimator, and each table − its ``no-landmark-fragments`` and ``no-fragments`` twins.

    python examples/end_to_end.py [--seeds 0:10] [--particles 500] [--table NAME_OR_FILE ...]
        [--scenario NAME_OR_FILE] [--channel phy|sionna] [--depth D] [--estimators mapping,filter,smoother]
        [--ablate-fragments] [--without-table-i] [--steps K] [--workers 2] [--out end-to-end]
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from slam5g.backend.estimate import Estimate
from slam5g.catalog import load_likelihood_table, load_scenario
from slam5g.frontend.pmbm import FilterError
from slam5g.metrics import evaluate
from slam5g.model.documents import load_json, write_atomic
from slam5g.model.likelihood import FragmentModel
from slam5g.model.likelihood_file import LikelihoodTable
from slam5g.model.measurements import read_measurements, write_measurements
from slam5g.pipeline import RunRequest, run_filter, run_smoother, simulate_measurements
from slam5g.sweep import TRIALS, parse_seeds, run_sweep

TABLES = ("paper", "paper-robust")
LIKELIHOODS = ("all-paths", "specular")
ESTIMATORS = ("mapping", "filter", "smoother")
#: An estimate this far from every true landmark is false; a true landmark this far from every
#: estimate is missed [m].
FALSE_DISTANCE = 10.0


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


def false_and_missed(estimate: Estimate, radius: float = FALSE_DISTANCE) -> tuple[int, int]:
    """The final map's estimates farther than ``radius`` [m] from every true landmark, and the
    true landmarks farther than that from every estimate."""
    truth = np.array([x for _, x in estimate.truth.landmarks], dtype=float).reshape(-1, 3)
    found = np.array([e.position for e in estimate.final.map], dtype=float).reshape(-1, 3)
    d = np.linalg.norm(found[:, None, :] - truth[None, :, :], axis=-1)
    if d.size == 0:
        return len(found), len(truth)
    return int(np.sum(d.min(axis=1) > radius)), int(np.sum(d.min(axis=0) > radius))


def summary(estimate: Estimate) -> dict[str, Any]:
    m = evaluate(estimate, estimate.backend)
    nees = [v for v in (m["vehicle"]["nees"] or []) if v is not None]
    false, missed = false_and_missed(estimate)
    clutter_only = [s.clutter_only for s in estimate.steps if s.clutter_only is not None]
    return {
        "false_landmarks": false,
        "missed_landmarks": missed,
        "clutter_only": clutter_only,
        "step_s": float(np.mean([s.time_s for s in estimate.steps])),
        "time_to_map": m["time_to_map"],
        "gospa_per_type": {t: float(np.mean(v)) for t, v in m["gospa"]["per_type"].items()},
        "final_gospa": m["final"]["gospa_overall"],
        "position_mae": m["vehicle"]["position_mae"],
        "bound_rmse": m["vehicle"]["position_bound_rmse"],
        "vehicle_nees": float(np.mean(nees[2:])) if len(nees) > 2 else None,
        "vehicle_nees_median": float(np.median(nees[2:])) if len(nees) > 2 else None,
        "landmark_nees": landmark_nees(estimate),
    }


def without_fragments(table: LikelihoodTable, landmarks_only: bool = False) -> LikelihoodTable:
    """The table with its fragments row removed (the paper's clutter model), or only the
    fragments of a landmark (``landmark_rate``)."""
    fragments = replace(table.model.fragments, landmark_rate=()) if landmarks_only else FragmentModel()
    return LikelihoodTable(table.model.with_fragments(fragments), table.provenance, table.file)


def study_tables(names: list[str], table_i: bool, ablate: bool) -> dict[str, LikelihoodTable | None]:
    """The configurations' tables by name: each of ``names``, its ``-no-fragments`` twin where
    asked and it has fragments, and Table I (None)."""
    tables: dict[str, LikelihoodTable | None] = {}
    for t in names:
        table = load_likelihood_table(t)
        tables[Path(t).stem] = table
        if ablate and table.model.fragments.landmark_rate:
            tables[f"{Path(t).stem}-no-landmark-fragments"] = without_fragments(table, landmarks_only=True)
        if ablate and table.model.fragments.rate > 0:
            tables[f"{Path(t).stem}-no-fragments"] = without_fragments(table)
    if table_i:
        tables["table-i"] = None
    return tables


def run_seed(trial: dict[str, Any], out: str) -> dict[str, Any]:
    """All configurations of one seed (a sweep trial); never raises."""
    folder = Path(out) / TRIALS / trial["name"]
    folder.mkdir(parents=True, exist_ok=True)
    try:
        scenario = load_scenario(trial["scenario"])
        if trial["steps"]:
            scenario = scenario.truncated(trial["steps"])
        if trial["depth"] is not None:
            scenario = replace(scenario, raytrace_table={**scenario.raytrace_table, "depth": trial["depth"]})
        path = folder / "measurements.json"
        if not path.exists():
            m, _ = simulate_measurements(scenario, trial["seed"], trial["channel"])
            write_measurements(m, path)
        m = read_measurements(path)
        estimators = trial["estimators"]
        results: dict[str, Any] = {}
        for name, table in study_tables(trial["tables"], trial["table_i"], trial["ablate"]).items():
            for lik in LIKELIHOODS:
                base = dict(
                    scenario=scenario,
                    scenario_label=scenario.name,
                    out=folder,
                    likelihoods=(lik,),
                    measurements=path,
                    particles=trial["particles"],
                    seed=trial["seed"],
                    likelihood_table=table,
                )
                config: dict[str, Any] = {}
                if "mapping" in estimators:
                    try:
                        config["mapping"] = summary(
                            run_filter(RunRequest(**base, known_vehicle=True), m, lik)
                        )
                    except FilterError as e:  # a configuration that cannot explain a step
                        config["mapping"] = {"stopped": str(e)}
                if "filter" in estimators:
                    request = RunRequest(**base)
                    try:
                        filtered = run_filter(request, m, lik)
                    except FilterError as e:
                        config["filter"] = config["smoother"] = {"stopped": str(e)}
                    else:
                        config["filter"] = summary(filtered)
                        if "smoother" in estimators:
                            (smoothed,) = run_smoother(request, m, filtered)
                            config["smoother"] = summary(smoothed)
                results[f"{name}/{lik}"] = config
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


def paired(a: list[float], b: list[float]) -> str:
    """The mean of the paired differences a − b over seeds with its 95 % t-interval."""
    d = np.asarray([x - y for x, y in zip(a, b, strict=True) if x is not None and y is not None], dtype=float)
    d = d[np.isfinite(d)]
    if len(d) < 2:
        return "–"
    half = stats.t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / math.sqrt(len(d))
    return f"{d.mean():+.3g} [{d.mean() - half:+.3g}, {d.mean() + half:+.3g}]"


def report(per_seed: list[dict[str, Any]], walls: list[str]) -> str:
    vr = [w for w in walls if w.startswith("VR")]
    mr = [w for w in walls if w.startswith("MR")]
    types = sorted({w.split(":")[0] for w in walls}, key=("SM", "MR", "VR", "SP").index)
    lines = [
        "| table | likelihood | estimator | paper's claim (VR, MR by 2; MR by 4) | median time to map "
        + " ".join(walls)
        + " | GOSPA "
        + " / ".join(types)
        + " | final GOSPA | seeds with a false / missed landmark | clutter-only clusters a step (max) "
        "| position MAE | bound RMSE | vehicle NEES median (mean) | landmark NEES | s/step | stopped runs |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for config in per_seed[0]:
        table, lik = config.split("/")
        for est in per_seed[0][config]:
            rows = [s[config][est] for s in per_seed if "stopped" not in s[config][est]]
            stopped = len(per_seed) - len(rows)
            if not rows:
                lines.append(f"| {table} | {lik} | {est} |" + " – |" * 11 + f" {stopped} |")
                continue
            claim = [claim_holds(r, vr, mr) for r in rows]
            medians = " ".join(f"{np.median([t2m(r, w) for r in rows]):g}" for w in walls)
            gospa = " / ".join(interval([r["gospa_per_type"].get(t) for r in rows]) for t in types)
            vehicle = "- | - | - | "
            if est != "mapping":
                mae = interval([r["position_mae"] for r in rows])
                bound = mean([r["bound_rmse"] for r in rows])
                nees = interval([r.get("vehicle_nees_median") for r in rows])
                vehicle = f"{mae} | {bound:.3g} | {nees} ({mean([r['vehicle_nees'] for r in rows]):.3g}) | "
            false = sum(r["false_landmarks"] > 0 for r in rows)
            missed = sum(r["missed_landmarks"] > 0 for r in rows)
            only = [v for r in rows for v in r["clutter_only"]]
            clutter = f"{np.mean(only):.3g} ({max(only):g})" if only else "–"
            lines.append(
                f"| {table} | {lik} | {est} | {sum(claim)}/{len(claim)} | {medians} | {gospa} | "
                f"{interval([r['final_gospa'] for r in rows])} | {false} / {missed} | {clutter} | {vehicle}"
                f"{interval([v for r in rows for v in r['landmark_nees']])} | "
                f"{mean([r['step_s'] for r in rows]):.3g} | {stopped} |"
            )
    return "\n".join(lines) + "\n\n" + paired_report(per_seed, types)


def paired_report(per_seed: list[dict[str, Any]], types: list[str]) -> str:
    """Paired differences over seeds: all paths − specular, and a table − its no-fragments twin."""
    first = per_seed[0]
    metrics = [("final GOSPA", lambda r: r.get("final_gospa"))] + [
        (f"{t} GOSPA", lambda r, t=t: r.get("gospa_per_type", {}).get(t)) for t in types
    ]
    head = "| comparison | estimator | " + " | ".join(n for n, _ in metrics) + " |"
    lines = [
        "Paired differences over seeds, mean [95 % interval]; below 0: the first is better.",
        "",
        head,
        "|---|---|" + "---|" * len(metrics),
    ]
    pairs = []
    for config in first:
        table, lik = config.split("/")
        if lik == "all-paths" and f"{table}/specular" in first:
            pairs.append((f"{table}: all paths − specular", config, f"{table}/specular"))
    for config in first:
        table, lik = config.split("/")
        for twin in ("no-landmark-fragments", "no-fragments"):
            if f"{table}-{twin}/{lik}" in first:
                pairs.append((f"{table} − {twin.replace('-', ' ')}, {lik}", config, f"{table}-{twin}/{lik}"))
    for label, a, b in pairs:
        for est in first[a]:
            cells = [
                paired([get(s[a][est]) for s in per_seed], [get(s[b][est]) for s in per_seed])
                for _, get in metrics
            ]
            lines.append(f"| {label} | {est} | " + " | ".join(cells) + " |")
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
    parser.add_argument("--scenario", default="paper", help="a shipped scenario's name or a TOML file")
    parser.add_argument("--channel", choices=("phy", "sionna"), default="phy")
    parser.add_argument("--depth", type=int, help="bounces the ray tracer follows (--channel sionna)")
    parser.add_argument("--estimators", default=",".join(ESTIMATORS), help="some of " + ",".join(ESTIMATORS))
    parser.add_argument("--ablate-fragments", action="store_true")
    parser.add_argument("--without-table-i", action="store_true")
    parser.add_argument("--steps", type=int)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="end-to-end")
    args = parser.parse_args()
    out = Path(args.out)
    tables = args.table or list(TABLES)
    estimators = args.estimators.split(",")
    if not estimators or any(e not in ESTIMATORS for e in estimators):
        parser.error(f"--estimators: found {args.estimators!r}, expected some of {','.join(ESTIMATORS)}")
    if args.depth is not None and (args.channel != "sionna" or args.depth < 1):
        parser.error(f"--depth: found {args.depth} with --channel {args.channel}, expected >= 1 with sionna")
    if "smoother" in estimators and "filter" not in estimators:
        parser.error("--estimators: the smoother refines the filter's hypothesis, so it needs the filter")
    study_tables(tables, False, False)  # validated before anything runs
    scenario = load_scenario(args.scenario)
    trials = [
        Trial(
            name=f"seed{s}",
            seed=s,
            particles=args.particles,
            tables=tables,
            steps=args.steps,
            scenario=args.scenario,
            channel=args.channel,
            depth=args.depth,
            estimators=estimators,
            ablate=args.ablate_fragments,
            table_i=not args.without_table_i,
        )
        for s in parse_seeds(args.seeds)
    ]
    done = run_sweep(trials, out, args.workers, progress=True, trial_function=run_seed, finished=finished)
    for failure in done["failed"]:
        print(f"failed: {failure['trial']}: {failure['error']}")
    per_seed = [load_json(out / TRIALS / t.name / "metrics.json") for t in trials if finished(t, out)]
    if not per_seed:
        raise SystemExit("end_to_end: no seed finished")
    walls = [f"{t}:{j}" for j, (t, _) in enumerate(scenario.landmarks())]
    text = (
        f"# End to end on the {args.channel} channel"
        + (f" (ray tracing depth {args.depth})" if args.depth is not None else "")
        + f": scenario {scenario.name!r}, {len(per_seed)} seeds, "
        f"estimators {', '.join(estimators)}"
        + (f", {args.particles} particles" if "filter" in estimators else "")
        + f"\n\nCalibrated tables: {', '.join(f'`{t}`' for t in tables)}. Intervals: mean ± 1.96 standard "
        "errors over seeds.\n\n" + report(per_seed, walls) + "\n"
    )
    (out / "end-to-end.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
