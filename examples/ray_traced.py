"""SLAM on ray-traced multipath against the geometric channel (docs/raytrace.md §Commands).

Two scenes: the paper scenario's four walls traced by Sionna RT (depth 1 and 2), and Sionna's
``simple_street_canyon`` (six buildings on a street, a concrete floor left unmodelled, the façades
typed by material) with the vehicle driving along the street.  Per scene and channel (``phy``: the
geometric rough-surface paths of the same surfaces; ``sionna``: the traced paths) the physical
layer makes the measurements of one seed, then with the calibrated table (``paper``, or
``--table``: the canyon's needs a BS row of its own, examples/fit_bs_row.py) and all paths: the
PMBM map filter along the true trajectory (mapping), the particle SLAM filter and the GTSAM
smoother of its best hypothesis.  Printed and written to ``OUT/ray-traced.md``: walls mapped and
their types, time to map, mean and final GOSPA, the vehicle position MAE, the share of clusters
labelled clutter (multi-bounce and ground paths are unmodelled) and the walls seen (those some
cluster is labelled with: GOSPA counts the others as missed).

    python examples/ray_traced.py [--scenes paper,canyon] [--depths 1,2] [--steps K]
        [--particles 200] [--samples 20000] [--seed 0] [--table paper] [--out ray-traced]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from slam5g.catalog import load_likelihood_table, load_scenario
from slam5g.frontend.pmbm import FilterError
from slam5g.metrics import evaluate
from slam5g.model.measurements import write_measurements
from slam5g.model.scenario import Scenario
from slam5g.phy.raytrace import raytrace_config, raytraced_scenario
from slam5g.pipeline import RunRequest, run_filter, run_smoother, simulate_measurements

#: The street canyon's materials as slam5g types; the floor is the ground the paper ignores.
CANYON_MATERIALS = {"glass": "SM", "wood": "SM", "marble": "VR", "brick": "VR", "concrete": "unmodelled"}


def canyon_scenario(steps: int, samples: int) -> Scenario:
    """The paper scenario's vehicle and sensor in Sionna's street canyon: the BS at (−30, 0, 20) m
    over the street, the vehicle at 1.5 m height driving along +x at 10 m/s from x = −50 m."""
    from slam5g.phy.sionna_env import sionna_rt

    paper = load_scenario("paper")
    vehicle = replace(paper.vehicle, initial_state=(-50.0, 1.0, 1.5, 0.0, 10.0, 0.0, 300.0))
    table = {
        "scene": sionna_rt().scene.simple_street_canyon,
        "materials": CANYON_MATERIALS,
        "samples": samples,
    }
    base = replace(
        paper,
        name="street-canyon",
        steps=min(steps, 20),
        base_station=(-30.0, 0.0, 20.0),
        vehicle=vehicle,
        surfaces=(),
        raytrace_table=table,
        estimator_table={},
    )
    world, _ = raytraced_scenario(base, raytrace_config(base))
    return world


def paper_scenario(steps: int, samples: int, depth: int) -> Scenario:
    paper = load_scenario("paper")
    return replace(
        paper.truncated(min(steps, paper.steps)), raytrace_table={"depth": depth, "samples": samples}
    )


def run_one(scenario: Scenario, label: str, channel: str, args: argparse.Namespace) -> dict[str, Any]:
    t0 = time.perf_counter()
    m, _ = simulate_measurements(scenario, args.seed, channel)
    simulated = time.perf_counter() - t0
    folder = Path(args.out) / label / channel
    folder.mkdir(parents=True, exist_ok=True)
    write_measurements(m, folder / "measurements.json")
    sources = [c.source for s in m.steps for c in s.clusters]
    base = dict(
        scenario=scenario,
        scenario_label=label,
        out=folder,
        likelihoods=("all-paths",),
        measurements=folder / "measurements.json",
        particles=args.particles,
        seed=args.seed,
        likelihood_table=load_likelihood_table(args.table),
    )
    row: dict[str, Any] = {
        "scene": label,
        "channel": channel,
        "walls": len(scenario.surfaces),
        "walls seen": len({s for s in sources if s not in (None, "BS", "clutter")}),
        "clusters per step": len(sources) / len(m.steps),
        "clutter share": float(np.mean([s == "clutter" for s in sources])) if sources else 0.0,
        "simulate s/step": simulated / len(m.steps),
        "largest cluster": max((len(c.paths) for s in m.steps for c in s.clusters), default=0),
    }
    try:
        known = evaluate(run_filter(RunRequest(**base, known_vehicle=True), m, "all-paths"), "known")
        request = RunRequest(**base)
        filtered = run_filter(request, m, "all-paths")
        (smoothed,) = run_smoother(request, m, filtered)
    except FilterError as e:  # what breaks: clusters the likelihood table cannot explain
        row["failed"] = str(e)
        print(f"{label} {channel}: {e}", flush=True)
        return row
    ttm = [v for v in known["time_to_map"].values() if v is not None]
    row["mapped (known vehicle)"] = f"{len(ttm)}/{len(known['time_to_map'])}"
    row["median time to map"] = float(np.median(ttm)) if ttm else None
    row["type accuracy (known vehicle)"] = known["type_accuracy"]
    row["GOSPA mean / final (known vehicle)"] = (
        known["gospa"]["overall_mean"],
        known["final"]["gospa_overall"],
    )
    for name, estimate in (("filter", filtered), ("smoother", smoothed)):
        e = evaluate(estimate, name)
        row[f"{name} position MAE"] = e["vehicle"]["position_mae"]
        row[f"{name} GOSPA final"] = e["final"]["gospa_overall"]
        row[f"{name} type accuracy"] = e["type_accuracy"]
    return row


def _cell(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3f}"
    if isinstance(v, tuple):
        return " / ".join(_cell(x) for x in v)
    return "—" if v is None else str(v)


def table(rows: list[dict[str, Any]]) -> str:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(_cell(r.get(k)) for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", default="paper,canyon")
    parser.add_argument("--depths", default="1,2", help="depths traced in the paper scenario")
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--particles", type=int, default=200)
    parser.add_argument("--samples", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--table", default="paper", help="the likelihood table: a shipped name or a file")
    parser.add_argument("--out", default="ray-traced")
    args = parser.parse_args()
    rows = []
    for scene in args.scenes.split(","):
        if scene == "paper":
            for i, depth in enumerate(int(d) for d in args.depths.split(",")):
                world = paper_scenario(args.steps, args.samples, depth)
                if i == 0:
                    rows.append(run_one(world, "paper", "phy", args))
                rows.append(run_one(world, f"paper-depth{depth}", "sionna", args))
        elif scene == "canyon":
            world = canyon_scenario(args.steps, args.samples)
            rows.append(run_one(world, "canyon", "phy", args))
            rows.append(run_one(world, "canyon", "sionna", args))
        else:
            parser.error(f"--scenes: found {scene!r}, expected paper or canyon")
        print(table(rows), flush=True)
    out = Path(args.out)
    text = f"seed {args.seed}, {args.particles} particles, {args.samples} rays per step\n\n{table(rows)}\n"
    (out / "ray-traced.md").write_text(text)
    (out / "ray-traced.json").write_text(json.dumps(rows, indent=1, default=str))
    print(f"{out / 'ray-traced.md'}")


if __name__ == "__main__":
    main()
