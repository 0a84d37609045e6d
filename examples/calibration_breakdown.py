"""Why a rough wall's calibration record has one path, and where VR's first path lies: the
breakdown of docs/calibration.md §Where a wall's paths go.

Runs the calibration's physical-layer steps (the same as ``slam5g calibrate``: the trajectory of
each seed, then ``--positions`` random states) and, per visible surface and step, asks
:func:`slam5g.phy.breakdown.surface_breakdown` where the wall's estimated paths went.  Prints, per
type: the records, the share of one-path records and their causes (unresolved, split, merged,
under another label), split by the half of the lap (near: the vehicle closer to the wall's
plane than the BS is; far: farther), and the first path's excess delay τ⁰ − h_τ against the
first delay cell's power centroid of the true diffuse paths.  ``--diffuse-points`` and
``--noise-psd`` change the scenario's ``[phy]`` table; ``--one-column`` the estimator's order
rule (κ of the noise-only observation instead of κ for the step's kept column count),
``--delay-crb`` its delay floor, ``--linkage`` the grouping, ``--fermat`` its Fermat rule and
``--los-cell`` its LOS rule (``none`` turns any of the rules off; by default all are the
library's defaults): the controlled experiments of the docs.

    python examples/calibration_breakdown.py [SCENARIO] [--seeds 0:5] [--positions 10] [--steps K]
        [--diffuse-points N] [--noise-psd DBM_HZ] [--one-column] [--linkage modes|single]
        [--delay-crb SHARE|none] [--fermat K|none] [--los-cell C|none]
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np

from slam5g.calibrate import labelled_steps
from slam5g.catalog import load_scenario
from slam5g.model.environment import surface_plane
from slam5g.model.scenario import parse_scenario, scenario_to_dict
from slam5g.phy.breakdown import PLACES, SurfaceBreakdown, surface_breakdown
from slam5g.phy.clusters import LINKAGES, ClusterParams
from slam5g.phy.config import SPEED_OF_LIGHT, phy_config
from slam5g.phy.estimator import EspritParams
from slam5g.sweep import parse_seeds


def half(scenario, label: str, state: np.ndarray) -> str:
    """ "near" when the vehicle is closer to the surface's plane than the BS is, else "far"."""
    surface = scenario.surfaces[int(label.split(":")[1])]
    x_e, n = surface_plane(surface.virtual_anchor, scenario.bs)
    return "near" if (x_e - state[0:3]) @ n < (x_e - scenario.bs) @ n else "far"


def summary(rows: list[tuple[SurfaceBreakdown, str]], cell: float) -> list[str]:
    lines = [
        "| type | records | one path | unresolved | " + " | ".join(PLACES) + " | one path near / far "
        "| first path τ⁰ − h_τ mean, median [m] | beyond c/B | first-cell share, centroid [m] |",
        "|---|---|---|---|" + "---|" * len(PLACES) + "---|---|---|---|",
    ]
    for kind in ("SM", "MR", "VR"):
        mine = [(b, h) for b, h in rows if b.kind == kind and b.size > 0]
        if not mine:
            continue
        one = Counter(b.cause for b, _ in mine if b.size == 1)
        by_half = Counter(h for b, h in mine if b.size == 1)
        halves = Counter(h for _, h in mine)
        first = np.array([b.first_excess for b, _ in mine])
        share = np.array([b.cell_share for b, _ in mine])
        centroid = np.nanmean([b.cell_centroid for b, _ in mine]) if kind != "SM" else np.nan
        n = len(mine)
        lines.append(
            f"| {kind} | {n} | {sum(one.values()) / n:.1%} | {one['unresolved'] / n:.1%} | "
            + " | ".join(f"{one[p] / n:.1%}" for p in PLACES)
            + f" | {by_half['near']}/{halves['near']} / {by_half['far']}/{halves['far']} "
            f"| {first.mean():.2f}, {np.median(first):.2f} | {np.mean(first > cell):.1%} "
            f"| {share.mean():.3f}, {centroid:.2f} |"
        )
    return lines


def optional_number(text: str) -> float | None:
    """A number, or ``none`` for a rule that is off."""
    return None if text.lower() == "none" else float(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenario", nargs="?", default="paper")
    parser.add_argument("--seeds", default="0:5")
    parser.add_argument("--positions", type=int, default=10)
    parser.add_argument("--steps", type=int, default=None, help="the first K steps of the trajectory only")
    parser.add_argument("--diffuse-points", type=int, default=None)
    parser.add_argument("--noise-psd", type=float, default=None)
    parser.add_argument("--one-column", action="store_true", help="κ of the noise-only observation")
    parser.add_argument("--linkage", choices=LINKAGES, default=ClusterParams().linkage)
    parser.add_argument(
        "--delay-crb", type=optional_number, default=EspritParams().delay_crb, help="delay bound ≤ SHARE c/B"
    )
    parser.add_argument(
        "--fermat",
        type=optional_number,
        default=ClusterParams().fermat,
        help="the Fermat rule's k (delay bounds)",
    )
    parser.add_argument(
        "--los-cell",
        type=optional_number,
        default=ClusterParams().los_cell,
        help="the LOS rule's cell (resolution cells)",
    )
    args = parser.parse_args()
    doc = scenario_to_dict(load_scenario(args.scenario))
    phy = dict(doc.get("phy", {}))
    if args.diffuse_points is not None:
        phy["diffuse_points"] = args.diffuse_points
    if args.noise_psd is not None:
        phy["noise_psd"] = args.noise_psd
    if phy:
        doc["phy"] = phy
    scenario = parse_scenario(doc, f"{args.scenario}.toml")
    if args.steps is not None:
        scenario = scenario.truncated(args.steps)
    config = phy_config(scenario)
    rows: list[tuple[SurfaceBreakdown, str]] = []

    def on_step(done, state):
        for b in surface_breakdown(scenario, done, state, config):
            rows.append((b, half(scenario, b.label, state)))

    for seed in parse_seeds(args.seeds):
        labelled_steps(
            scenario,
            "phy",
            seed,
            args.positions,
            on_step=on_step,
            estimation=EspritParams(kept_columns=not args.one_column, delay_crb=args.delay_crb),
            clustering=ClusterParams(linkage=args.linkage, fermat=args.fermat, los_cell=args.los_cell),
        )
        print(f"seed {seed}: {len(rows)} surface-steps", flush=True)
    print(
        f"\n{args.scenario}, seeds {args.seeds}, {args.positions} positions, phy: {phy or 'the defaults'}, "
        f"kept columns: {not args.one_column}, delay floor: {args.delay_crb}, linkage: {args.linkage}, "
        f"Fermat rule: {args.fermat}, LOS rule: {args.los_cell}\n"
    )
    print("\n".join(summary(rows, SPEED_OF_LIGHT / config.bandwidth)))


if __name__ == "__main__":
    main()
