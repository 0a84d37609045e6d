"""Simulate a scenario over many seeds and compare the clusters' statistics with Table I.

For each surface type: the mean cluster size against E|Z| = min_paths + (1 - p)/p, the first-path
residual z0 - h(x_LM, s) (mean and standard deviation per component) against the bias and noise
of the table, and the diffuse distance d̂ of every diffuse path against N(0.435, 0.3²); the clutter
count per step against its Poisson rate.  Residuals and d̂ are computed from the truth labels with
the model's functions at the true states.

Writes ``simulator-statistics.md`` into ``--out`` (default: the current folder); ``--steps K``
simulates the first K steps only.

    python examples/simulator_statistics.py [SCENARIO] [--seeds 50] [--steps 40] [--out .]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import slam5g
from slam5g.model.channel import channel
from slam5g.model.geometry import wrap_channel
from slam5g.model.inverse import diffuse_distance
from slam5g.model.measurements import parse_source
from slam5g.model.simulate import SIMULATOR_STREAM


def gather(
    scenario_name: str, seeds: int, steps: int | None = None
) -> tuple[dict[str, dict[str, list]], list[int], slam5g.Scenario]:
    scenario = slam5g.load_scenario(scenario_name)
    if steps is not None:
        scenario = scenario.truncated(steps)
    landmarks = scenario.landmarks()
    stats: dict[str, dict[str, list]] = {}
    clutter_counts: list[int] = []
    for seed in range(seeds):
        m = slam5g.simulate(scenario, slam5g.seed_stream(seed, SIMULATOR_STREAM))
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


def report(scenario_name: str, seeds: int, steps: int | None = None) -> str:
    stats, clutter, scenario = gather(scenario_name, seeds, steps)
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
    parser.add_argument("--steps", type=int, default=None, help="the first STEPS steps only (default: all)")
    parser.add_argument("--out", type=Path, default=Path("."), help="folder of simulator-statistics.md")
    args = parser.parse_args()
    if args.seeds < 1:
        parser.error("--seeds: expected at least 1")
    text = report(args.scenario, args.seeds, args.steps)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "simulator-statistics.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
