"""Filter, fixed-type smoother and hybrid smoother over seeds of the paper scenario.

Per seed and likelihood: particle SLAM (``--particles``), the fixed-type smoothing of its winning
hypothesis and the hybrid smoothing of the same hypothesis (docs/hybrid.md §Batch; the
online block is not run).  Reported, in ``hybrid-types.md`` in ``--out``:

- type accuracy and final GOSPA of the three, means with the 95 % t-interval of the paired
  differences hybrid − filter and hybrid − smoother, over all seeds and over the seeds whose
  first step has no LOS cluster (the case that mis-types walls, docs/hybrid.md §Evaluation);
- every (seed, likelihood) where the filter's final map mis-types a wall: the filter's type,
  the hybrid smoother's type and its posterior;
- where the hybrid smoother kept every type of the filter (and flagged nothing), the largest
  difference between its estimates and the fixed-type smoother's (expected ≤ 1e-6).

``--steps K`` runs the first K steps only; trials run in ``--workers`` processes (in this process
with ``--workers 1``).

    python examples/hybrid_types.py [--seeds 20] [--particles 500] [--workers 2] [--steps 40]
        [--outliers] [--out hybrid-out]
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

import slam5g
from slam5g.metrics import evaluate
from slam5g.pipeline import RunRequest, load_measurements, run_filter, run_hybrid, run_smoother
from slam5g.report import interval

VARIANTS = ("all-paths", "specular")
RUNS = ("filter", "smoother", "smoother-hybrid")
#: A wall is read off a final map from the estimate nearest its VA, within GOSPA's c / 2 [m].
MATCH_RADIUS = 10.0


def wall_types(estimate: slam5g.Estimate, truth: list) -> list[tuple[str, str | None, float | None]]:
    """Per true wall: its type, the type of the nearest final-map estimate within
    ``MATCH_RADIUS`` (None: unmapped) and that estimate's posterior of its type (hybrid only)."""
    out = []
    for kind, va in truth:
        best = min(estimate.final.map, key=lambda e: np.linalg.norm(e.position - va), default=None)
        if best is None or np.linalg.norm(best.position - va) > MATCH_RADIUS:
            out.append((kind, None, None))
            continue
        p = best.type_posterior[best.type] if best.type_posterior else None
        out.append((kind, best.type, p))
    return out


def trial(args: tuple[int, str, int, int | None, bool]) -> dict:
    seed, variant, particles, steps, outliers = args
    scenario = slam5g.load_scenario("paper")
    request = RunRequest(
        scenario,
        "paper",
        Path("."),
        likelihoods=(variant,),
        particles=particles,
        steps=steps,
        seed=seed,
        outliers=outliers,
        hybrid_online=False,
    )
    m = load_measurements(request)  # what ``slam5g run`` does, without writing files
    filtered = run_filter(request, m, variant)
    (smoothed,) = run_smoother(request, m, filtered)
    hybrid = run_hybrid(request, m, filtered)
    final = filtered.filter_run.selected[0]
    estimates = dict(zip(RUNS, (filtered, smoothed, hybrid), strict=True))
    walls = [(kind, np.asarray(x)) for kind, x in m.truth.landmarks if kind != "SP"]
    row: dict = {
        "seed": seed,
        "variant": variant,
        "los_missed_at_1": not any(c.source == "BS" for c in m.steps[0].clusters),
        "walls": {name: wall_types(e, walls) for name, e in estimates.items()},
        "kept": [e.type for e in hybrid.final.map] == [t.type for t in final.tracks]
        and not hybrid.config["hybrid"]["outliers"],
        "outliers": len(hybrid.config["hybrid"]["outliers"]),
        "time_s": hybrid.runtime.total_s,
    }
    for name, e in estimates.items():
        metrics = evaluate(e, name)
        row[name] = {
            "type_accuracy": metrics["type_accuracy"],
            "final_gospa": metrics["final"]["gospa_overall"],
        }
    if row["kept"]:
        row["max_difference"] = max(
            float(np.max(np.abs(hybrid.final.trajectory - smoothed.final.trajectory))),
            max(
                (
                    float(np.max(np.abs(a.position - b.position)))
                    for a, b in zip(hybrid.final.map, smoothed.final.map, strict=True)
                ),
                default=0.0,
            ),
        )
    return row


def _value(x: float | None) -> float:
    return np.nan if x is None else float(x)


def summary(rows: list[dict], title: str) -> list[str]:
    """Means per run and paired intervals of hybrid − filter and hybrid − smoother."""
    lines = [
        f"### {title}",
        "",
        "| likelihood | seeds | metric | filter | smoother | hybrid | hybrid − filter | hybrid − smoother |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for variant in VARIANTS:
        sub = [r for r in rows if r["variant"] == variant]
        if not sub:
            continue
        for key, label in (("type_accuracy", "type accuracy"), ("final_gospa", "final GOSPA [m]")):
            values = {run: np.array([_value(r[run][key]) for r in sub]) for run in RUNS}
            cells = [f"{np.nanmean(values[run]):.3f}" for run in RUNS]
            for other in ("filter", "smoother"):
                d = values["smoother-hybrid"] - values[other]
                d = d[np.isfinite(d)].tolist()
                mean, half = interval(d) if d else (np.nan, np.nan)
                cells.append(f"{mean:+.3f} ± {half:.3f}")
            lines.append(f"| {variant} | {len(sub)} | {label} | " + " | ".join(cells) + " |")
    return lines + [""]


def report(rows: list[dict], particles: int, outliers: bool) -> str:
    rows = sorted(rows, key=lambda r: (r["variant"], r["seed"]))
    lines = [
        f"# Filter, smoother and hybrid smoother: {len({r['seed'] for r in rows})} seeds, "
        f"{particles} particles{', outlier mode on' if outliers else ''}",
        "",
        "Type accuracy and final GOSPA at the last step (docs/metrics.md §Mapping); intervals are 95 % "
        "t-intervals of the paired per-seed differences.",
        "",
    ]
    lines += summary(rows, "All seeds")
    missed = [r for r in rows if r["los_missed_at_1"]]
    seeds = sorted({r["seed"] for r in missed})
    lines += summary(
        missed, f"Seeds without a LOS cluster at step 1 ({', '.join(map(str, seeds)) or 'none'})"
    )
    lines += [
        "### Walls the filter mis-types",
        "",
        "| seed | likelihood | LOS missed at 1 | wall | filter | smoother | hybrid | P(hybrid type) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    count = 0
    for r in rows:
        for i, (kind, filter_type, _) in enumerate(r["walls"]["filter"]):
            if filter_type is None or filter_type == kind:
                continue
            count += 1
            _, smoother_type, _ = r["walls"]["smoother"][i]
            _, hybrid_type, p = r["walls"]["smoother-hybrid"][i]
            lines.append(
                f"| {r['seed']} | {r['variant']} | {'yes' if r['los_missed_at_1'] else 'no'} | "
                f"{kind}:{i} | {filter_type} | {smoother_type or 'unmapped'} | {hybrid_type or 'unmapped'} | "
                f"{'' if p is None else f'{p:.3f}'} |"
            )
    if count == 0:
        lines.append("| (none) | | | | | | | |")
    kept = [r for r in rows if r["kept"]]
    worst = max((r["max_difference"] for r in kept), default=float("nan"))
    times = [r["time_s"] for r in rows]
    lines += [
        "",
        f"Runs where the hybrid smoother kept the filter's types and flagged nothing: {len(kept)} of "
        f"{len(rows)}; largest difference from the fixed-type smoother there: {worst:.2e} "
        "(trajectory and map, m or rad).",
        f"Hybrid smoother time per run (batch, with marginals): median {np.median(times):.2f} s, "
        f"max {np.max(times):.2f} s.",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--particles", type=int, default=500)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--outliers", action="store_true", help="the hybrid smoother's outlier mode")
    parser.add_argument("--out", type=Path, default=Path("hybrid-out"))
    args = parser.parse_args()
    jobs = [
        (seed, variant, args.particles, args.steps, args.outliers)
        for variant in VARIANTS
        for seed in range(args.seeds)
    ]
    if args.workers == 1:
        rows = [trial(j) for j in jobs]
    else:
        with ProcessPoolExecutor(args.workers) as pool:
            rows = list(pool.map(trial, jobs))
    text = report(rows, args.particles, args.outliers)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "hybrid-types.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
