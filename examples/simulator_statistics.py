"""Simulate a scenario over many seeds and compare the clusters' statistics with Table I.

For each surface type: the mean cluster size against E|Z| = min_paths + (1 - p)/p, the first-path
residual z0 - h(x_LM, s) (mean and standard deviation per component) against the bias and noise
of the table, the diffuse distance d̂ of every diffuse path against N(0.435, 0.3²), and p_D; the
clutter count per step against its Poisson rate.  These are the records that calibration fits
(docs/calibration.md §Records), from the truth labels at the true states.

Writes ``simulator-statistics.md`` into ``--out`` (default: the current folder); ``--steps K``
simulates the first K steps only.

    python examples/simulator_statistics.py [SCENARIO] [--seeds 50] [--steps 40] [--out .]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import slam5g
from slam5g.model.simulate import SIMULATOR_STREAM
from slam5g.phy.statistics import TYPES, RunRecords, run_records


def gather(scenario_name: str, seeds: int, steps: int | None = None) -> tuple[RunRecords, slam5g.Scenario]:
    """The labelled clusters' records (docs/calibration.md §Records) over ``seeds`` runs."""
    scenario = slam5g.load_scenario(scenario_name)
    if steps is not None:
        scenario = scenario.truncated(steps)
    runs = []
    for seed in range(seeds):
        m = slam5g.simulate(scenario, slam5g.seed_stream(seed, SIMULATOR_STREAM))
        runs.append(run_records(scenario, zip(m.steps, m.truth.trajectory, strict=True)))
    return RunRecords.concatenate(runs), scenario


def report(scenario_name: str, seeds: int, steps: int | None = None) -> str:
    records, scenario = gather(scenario_name, seeds, steps)
    lines = [
        f"# Simulator statistics: scenario `{scenario.name}`, {seeds} seeds",
        "",
        "| type | clusters | mean size (table) | TOA bias m (table) | TOA std m (table) "
        "| angle std rad, 4 comps (table) | d̂ mean m (table) | d̂ std m (table) | p_D |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for kind in TYPES:
        rec = records.types[kind]
        if len(rec.size) < 2:
            continue
        row = scenario.likelihood[kind]
        res, size, d = rec.first, rec.size, rec.diffuse
        std = res.std(axis=0, ddof=1)
        angles = " / ".join(f"{s:.4g}" for s in std[1:])
        d_cols = (
            f"{d.mean():.4f} ({row.diffuse_mean}) | {d.std(ddof=1):.4f} ({row.diffuse_std})"
            if d.size > 1
            else "— | —"
        )
        lines.append(
            f"| {kind} | {size.size} | {size.mean():.3f} ({row.mean_size:.3f}) | {res[:, 0].mean():.4f} "
            f"({row.first_path_bias[0]}) | {std[0]:.4f} ({row.first_path_std[0]}) | {angles} "
            f"({row.first_path_std[1]}) | {d_cols} | {rec.detected / rec.visible:.3f} |"
        )
    lines += [
        "",
        f"Clutter clusters per step: mean {records.clutter / records.steps:.3f} "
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
