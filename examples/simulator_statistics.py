"""Simulate a scenario over many seeds and compare the clusters' statistics with Table I.

For each surface type: the mean cluster size against E|Z| = min_paths + (1 - p)/p, the first-path
residual z0 - h(x_LM, s) (mean and standard deviation per component) against the bias and noise
of the table, and the diffuse distance d̂ of every diffuse path against N(0.435, 0.3²); the clutter
count per step against its Poisson rate.  Residuals and d̂ are computed from the truth labels with
the model's functions at the true states.

    python examples/simulator_statistics.py [SCENARIO] [--seeds 50] [--out simulator-statistics.md]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from slam5g.model.channel import channel
from slam5g.model.geometry import wrap_channel
from slam5g.model.inverse import diffuse_distance
from slam5g.model.measurements import parse_source
from slam5g.model.simulate import seed_stream, simulate

from slam5g.catalog import load_scenario


def gather(scenario_name: str, seeds: int) -> tuple[dict[str, dict[str, list]], list[int], object]:
    scenario = load_scenario(scenario_name)
    landmarks = scenario.landmarks()
    stats: dict[str, dict[str, list]] = {}
    clutter_counts: list[int] = []
    for seed in range(seeds):
        m = simulate(scenario, seed_stream(seed, 0))
        for step in m.steps:
            state = m.truth.trajectory[step.k - 1]
            clutter_counts.append(sum(c.source == "clutter" for c in step.clusters))
            for c in step.clusters:
                kind, j = parse_source(c.source)
                if kind == "clutter":
                    continue
                x = scenario.bs if kind == "BS" else landmarks[j][1]
                rec = stats.setdefault(kind, {"size": [], "residual": [], "d": []})
                rec["size"].append(c.size)
                rec["residual"].append(wrap_channel(c.paths[0] - channel(kind, x, state, scenario.bs)[0]))
                if c.size > 1:
                    rec["d"].extend(diffuse_distance(c.paths[1:], state, x, scenario.bs)[0])
    return stats, clutter_counts, scenario


def report(scenario_name: str, seeds: int) -> str:
    stats, clutter, scenario = gather(scenario_name, seeds)
    lines = [
        f"# Simulator statistics: scenario `{scenario.name}`, {seeds} seeds",
        "",
        "| type | clusters | mean size (table) | TOA bias m (table) | TOA std m (table) "
        "| angle std rad, 4 comps (table) | d̂ mean m (table) | d̂ std m (table) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for kind in ("BS", "SM", "MR", "VR", "SP"):
        if kind not in stats:
            continue
        row = scenario.likelihood[kind]
        res = np.asarray(stats[kind]["residual"])
        size = np.asarray(stats[kind]["size"])
        d = np.asarray(stats[kind]["d"])
        std = res.std(axis=0, ddof=1)
        angles = " / ".join(f"{s:.4g}" for s in std[1:])
        d_cols = (
            f"{d.mean():.4f} ({row.diffuse_mean}) | {d.std(ddof=1):.4f} ({row.diffuse_std})"
            if d.size
            else "— | —"
        )
        lines.append(
            f"| {kind} | {size.size} | {size.mean():.3f} ({row.mean_size:.3f}) | {res[:, 0].mean():.4f} "
            f"({row.first_path_bias[0]}) | {std[0]:.4f} ({row.first_path_std[0]}) | {angles} "
            f"({row.first_path_std[1]}) | {d_cols} |"
        )
    counts = np.asarray(clutter)
    lines += [
        "",
        f"Clutter clusters per step: mean {counts.mean():.3f}, variance {counts.var(ddof=1):.3f} "
        f"(Poisson rate {scenario.sensor.clutter.rate}).",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenario", nargs="?", default="paper")
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--out", type=Path, default=Path("simulator-statistics.md"))
    args = parser.parse_args()
    text = report(args.scenario, args.seeds)
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
