"""The paper's mapping experiment: the PMBM map filter with the true vehicle states, all-paths
against specular, Monte Carlo over seeds.

Writes ``mapping-gospa-per-type.png`` (the paper's Fig. "GOSPA", mean over seeds),
``mapping-gospa-overall.png`` (Fig. "GOSPA_VAs") and ``mapping.md`` (time-to-map table and the
figures the issue's acceptance criteria name) into ``--out``.

``--steps K`` runs the first K steps only.

    python examples/mapping_known_vehicle.py [SCENARIO] [--seeds 20] [--steps 40] [--out mapping-out]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import slam5g
from slam5g.model.simulate import SIMULATOR_STREAM
from slam5g.plots import plot_gospa_overall, plot_gospa_per_type

VARIANTS = ("all-paths", "specular")


def monte_carlo(scenario_name: str, seeds: int, steps: int | None = None) -> dict[str, list[dict]]:
    scenario = slam5g.load_scenario(scenario_name)
    if steps is not None:
        scenario = scenario.truncated(steps)
    out: dict[str, list[dict]] = {v: [] for v in VARIANTS}
    for seed in range(seeds):
        m = slam5g.simulate(scenario, slam5g.seed_stream(seed, SIMULATOR_STREAM))
        for variant in VARIANTS:
            params = slam5g.PmbmParams.from_config(scenario.estimator, variant)
            # the oracle of this experiment: the map filter runs along the true trajectory
            estimate = slam5g.filter_known_vehicle(m, params, m.truth.trajectory, {"seed": seed})
            out[variant].append(slam5g.evaluate(estimate, f"seed {seed}", truth=m.truth))
    return out


def mean_metrics(runs: list[dict], variant: str) -> dict:
    """A metrics-shaped object whose GOSPA curves are the means over the runs (for the plots)."""
    per_type = {
        t: np.mean([r["gospa"]["per_type"][t] for r in runs], axis=0).tolist()
        for t in runs[0]["gospa"]["per_type"]
    }
    overall = np.mean([r["gospa"]["overall"] for r in runs], axis=0).tolist()
    return {"backend": "filter", "likelihood": variant, "gospa": {"per_type": per_type, "overall": overall}}


def mapped_by(run: dict, labels: list[str], step: int) -> bool:
    return all(run["time_to_map"][lb] is not None and run["time_to_map"][lb] <= step for lb in labels)


def report(results: dict[str, list[dict]], scenario_name: str) -> str:
    labels = list(results["all-paths"][0]["time_to_map"])
    seeds = len(results["all-paths"])
    lines = [f"# Mapping with the true vehicle states: scenario `{scenario_name}`, {seeds} seeds", ""]
    lines += ["## Time to map (median step; fraction of seeds mapped by step 2 / 4 / at all)", ""]
    lines += ["| landmark | " + " | ".join(VARIANTS) + " |", "|---|" + "---|" * len(VARIANTS)]
    for lb in labels:
        cells = []
        for v in VARIANTS:
            t = [r["time_to_map"][lb] for r in results[v]]
            got = [x for x in t if x is not None]
            med = f"{np.median(got):.0f}" if got else "—"
            frac = [np.mean([x is not None and x <= s for x in t]) for s in (2, 4)] + [len(got) / len(t)]
            cells.append(f"{med} ({frac[0]:.0%} / {frac[1]:.0%} / {frac[2]:.0%})")
        lines.append(f"| {lb} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## GOSPA [m] (mean over seeds)",
        "",
        "| quantity | " + " | ".join(VARIANTS) + " |",
        "|---|---|---|",
    ]
    types = list(results["all-paths"][0]["gospa"]["per_type"])
    for t in types:
        vals = [np.mean([np.mean(r["gospa"]["per_type"][t]) for r in results[v]]) for v in VARIANTS]
        lines.append(f"| {t}, all steps | " + " | ".join(f"{x:.3f}" for x in vals) + " |")
    steps = len(results["all-paths"][0]["gospa"]["overall"])
    spans = [("overall, all steps", slice(None))]
    if steps >= 10:
        spans.append((f"overall, steps 10-{steps}", slice(9, None)))
    for name, sl in spans:
        vals = [np.mean([np.mean(r["gospa"]["overall"][sl]) for r in results[v]]) for v in VARIANTS]
        lines.append(f"| {name} | " + " | ".join(f"{x:.3f}" for x in vals) + " |")
    last = [np.mean([r["gospa"]["overall"][-1] for r in results[v]]) for v in VARIANTS]
    lines.append("| overall, last step | " + " | ".join(f"{x:.3f}" for x in last) + " |")
    worst = [np.max([r["gospa"]["overall"][-1] for r in results[v]]) for v in VARIANTS]
    lines.append("| overall, last step, worst seed | " + " | ".join(f"{x:.3f}" for x in worst) + " |")
    acc = [np.mean([r["type_accuracy"] or 0 for r in results[v]]) for v in VARIANTS]
    lines.append("| type accuracy, last step | " + " | ".join(f"{x:.3f}" for x in acc) + " |")
    times = [np.mean([np.sum(r["runtime"]["per_step_s"]) for r in results[v]]) for v in VARIANTS]
    lines.append("| run time [s] | " + " | ".join(f"{x:.3f}" for x in times) + " |")
    vr = [lb for lb in labels if lb.startswith("VR")]
    mr = [lb for lb in labels if lb.startswith("MR")]
    lines += ["", "## The paper's claims, all-paths", ""]
    for v in VARIANTS:
        early = np.mean([mapped_by(r, vr, 2) and any(mapped_by(r, [m], 2) for m in mr) for r in results[v]])
        four = np.mean([mapped_by(r, labels, 4) for r in results[v]])
        lines.append(
            f"- {v}: VR and at least one MR mapped by step 2 in {early:.0%} of the seeds; "
            f"every surface by step 4 in {four:.0%}"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenario", nargs="?", default="paper")
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--steps", type=int, default=None, help="the first STEPS steps only (default: all)")
    parser.add_argument("--out", type=Path, default=Path("mapping-out"))
    args = parser.parse_args()
    if args.seeds < 1:
        parser.error("--seeds: expected at least 1")
    results = monte_carlo(args.scenario, args.seeds, args.steps)
    args.out.mkdir(parents=True, exist_ok=True)
    means = [mean_metrics(results[v], v) for v in VARIANTS]
    plot_gospa_per_type(means, args.out / "mapping-gospa-per-type.png")
    plot_gospa_overall(means, args.out / "mapping-gospa-overall.png")
    text = report(results, args.scenario)
    (args.out / "mapping.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
