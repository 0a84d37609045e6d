"""Phantom walls of ray-traced double bounces against the true second-order virtual anchors.

The paper scenario traced by Sionna RT at depth 2 (docs/realism.md §Double bounces): per seed,
the physical layer makes the measurements of the traced paths once, and the PMBM map filter runs
along the true trajectory (the known-vehicle oracle) with all paths and the calibrated table
``paper`` in three configurations: as shipped (``paper``), without the fragments of a landmark
(``no-landmark-fragments``) and without fragments at all (``no-fragments``, the model before
issue 25's remedies; docs/likelihood.md §Fragments).  A landmark of the final map farther
than ``--phantom`` metres from every true VA is a phantom.  The truth is used for the scoring
only.  Per phantom:

- its distance to the nearest true second-order VA v_ij
  (:func:`~slam5g.model.environment.second_order_anchor`) over the ordered pairs (i, j) of SM/MR
  walls (those with a specular part), and over all ordered pairs;
- the step of its birth, and the clusters the filter associated with it (its history): how
  many, how many labelled clutter (mostly multi-bounce energy);
- the v_ij nearest to the VA of most of those clusters' first paths (at the true state), their
  median distance to it, and the median angle between their AOD and the AOD that a first-order
  surface with its VA at v_ij would have (the double bounce departs towards wall i);
- for that pair, in how many steps the tracer produced the double-specular path (a multi-bounce
  path whose VA is v_ij and whose first bounce is on wall i, to 1 mm) against the steps where
  :func:`~slam5g.model.environment.second_order_visible` says it exists.

    python examples/second_order_phantoms.py [--seeds 0] [--steps 5] [--samples 20000]
        [--phantom 10] [--out second-order-phantoms]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, replace
from itertools import permutations
from pathlib import Path
from typing import Any

import numpy as np

from slam5g.backend.filtering import step_clusters
from slam5g.catalog import load_likelihood_table, load_scenario
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.pmbm import Landmark, PmbmFilter
from slam5g.model.channel import surface_channel
from slam5g.model.environment import second_order_anchor, second_order_visible, signed_distance
from slam5g.model.geometry import direction, inner
from slam5g.model.inverse import virtual_anchor
from slam5g.model.likelihood import FragmentModel, LikelihoodModel
from slam5g.model.measurements import Measurements
from slam5g.model.scenario import Scenario
from slam5g.model.simulate import SIMULATOR_STREAM, seed_stream
from slam5g.phy.config import phy_config
from slam5g.phy.paths import MULTI
from slam5g.phy.raytrace import raytrace_config, raytrace_source
from slam5g.phy.simulate import PhyStep, simulate_phy
from slam5g.sweep import parse_seeds

#: [m] a traced multi-bounce path is the double-specular path of (i, j) when its VA is v_ij and
#: its first bounce on wall i to this.
SAME_POINT = 1e-3


@dataclass(frozen=True)
class Pairs:
    """The true second-order VAs of a scenario's walls: ordered pairs (i, j), i != j."""

    labels: list[str]  # "TYPE:i>TYPE:j"
    index: np.ndarray  # (P, 2) wall indices (i, j)
    anchors: np.ndarray  # (P, 3) v_ij [m]
    specular: np.ndarray  # (P,) both walls SM or MR


def true_pairs(world: Scenario) -> Pairs:
    walls = world.surfaces
    index = np.array(list(permutations(range(len(walls)), 2)))
    va = np.array([w.virtual_anchor for w in walls], dtype=float)
    name = [f"{w.type}:{i}" for i, w in enumerate(walls)]
    return Pairs(
        labels=[f"{name[i]}>{name[j]}" for i, j in index],
        index=index,
        anchors=second_order_anchor(va[index[:, 0]], va[index[:, 1]], world.bs),
        specular=np.array([walls[i].type != "VR" and walls[j].type != "VR" for i, j in index]),
    )


def traced_run(world: Scenario, seed: int) -> tuple[Measurements, list[PhyStep], float]:
    """The measurements of the traced paths, each step's physical-layer record, the s/step."""
    phy = phy_config(world)
    world, paths_of = raytrace_source(world, phy, raytrace_config(world))
    records: list[PhyStep] = []
    t0 = time.perf_counter()
    m = simulate_phy(world, phy, seed_stream(seed, SIMULATOR_STREAM), records.append, paths_of=paths_of)
    return m, records, (time.perf_counter() - t0) / len(records)


def configurations() -> dict[str, LikelihoodModel]:
    """The likelihood tables the map filter runs with (module docstring)."""
    model = load_likelihood_table("paper").model
    return {
        "paper": model,
        "no-landmark-fragments": model.with_fragments(replace(model.fragments, landmark_rate=())),
        "no-fragments": model.with_fragments(FragmentModel()),
    }


def known_vehicle_map(world: Scenario, m: Measurements, model: LikelihoodModel) -> tuple[Landmark, ...]:
    """The final map of the PMBM map filter along the true trajectory, with each landmark's
    detections; the filter sees the clusters and the vehicle states only."""
    estimator = replace(world.estimator, likelihood=model)
    pmbm = PmbmFilter(PmbmParams.from_config(estimator, "all-paths"))
    final: tuple[Landmark, ...] = ()
    for step in m.steps:
        final = pmbm.step(step.k, step_clusters(m, step.k), m.truth.trajectory[step.k - 1])
    return final


def traced_pairs(world: Scenario, pairs: Pairs, states: np.ndarray, records: list[PhyStep]) -> np.ndarray:
    """(K, P) whether step k's traced paths hold the double-specular path of pair p."""
    va = np.array([w.virtual_anchor for w in world.surfaces], dtype=float)
    traced = np.zeros((len(records), len(pairs.labels)), dtype=bool)
    for k, record in enumerate(records):
        multi = record.paths.select(record.paths.kind == MULTI)
        seen = virtual_anchor(multi.z, states[k])  # (M, 3)
        at_v_ij = np.linalg.norm(seen[:, None] - pairs.anchors[None], axis=-1) < SAME_POINT  # (M, P)
        # the first bounce on wall i: v_ij = v_ji on a right-angle corner, the order is the point's
        first = va[pairs.index[:, 0]][None]
        on_i = np.abs(signed_distance(multi.point[:, None], first, world.bs)) < SAME_POINT
        traced[k] = (at_v_ij & on_i).any(axis=0)
    return traced


def score(
    world: Scenario, m: Measurements, records: list[PhyStep], final: tuple[Landmark, ...], phantom: float
) -> dict[str, Any]:
    """The landmarks of a final map farther than ``phantom`` [m] from every true VA, scored
    against the truth (module docstring)."""
    pairs = true_pairs(world)
    va = np.array([w.virtual_anchor for w in world.surfaces], dtype=float)
    states = m.truth.trajectory
    valid = second_order_visible(
        va[pairs.index[:, 0]], va[pairs.index[:, 1]], states[:, None, :3], world.bs
    )  # (K, P)
    traced = traced_pairs(world, pairs, states, records)
    phantoms = []
    for landmark in final:
        x = np.asarray(landmark.position, dtype=float)
        if np.linalg.norm(va - x, axis=-1).min() <= phantom:
            continue
        d = np.linalg.norm(pairs.anchors - x, axis=-1)
        sm_mr = int(np.flatnonzero(pairs.specular)[np.argmin(d[pairs.specular])])
        anywhere = int(np.argmin(d))
        steps = np.array([k for k, _ in landmark.history])
        clusters = [m.steps[k - 1].clusters[c] for k, c in landmark.history]
        z = np.array([c.paths[0] for c in clusters])  # (D, 5) the first paths
        gap = np.linalg.norm(virtual_anchor(z, states[steps - 1])[:, None] - pairs.anchors[None], axis=-1)
        source = int(np.bincount(np.argmin(gap, axis=1)).argmax())  # the v_ij most first paths point to
        # the first-order AOD of a VA at v_ij against the measured one (that of x_1 - b)
        first_order, _, _ = surface_channel(
            pairs.anchors[source], states[steps - 1], world.bs, wrt_state=False
        )
        aod_off = np.arccos(np.clip(inner(direction(*z[:, 3:5].T), direction(*first_order[:, 3:5].T)), -1, 1))
        phantoms.append(
            {
                "type": landmark.type,
                "position": np.round(x, 1).tolist(),
                "r": landmark.existence,
                "born": int(steps[0]),
                "nearest SM/MR v_ij": pairs.labels[sm_mr],
                "distance [m]": float(d[sm_mr]),
                "nearest v_ij, any pair": pairs.labels[anywhere],
                "its distance [m]": float(d[anywhere]),
                "detections (clutter)": f"{len(clusters)} ({sum(c.source == 'clutter' for c in clusters)})",
                "first paths' v_ij": pairs.labels[source],
                "their VA to it [m]": float(np.median(gap[:, source])),
                "AOD off [deg]": float(np.degrees(np.median(aod_off))),
                "it traced / valid": f"{int(traced[:, source].sum())}/{int(valid[:, source].sum())}",
            }
        )
    specular = pairs.specular[None, :]
    return {
        "landmarks": len(final),
        "phantoms": phantoms,
        # the validity check against the tracer, (step, SM/MR pair) cases
        "valid and traced": int((valid & traced & specular).sum()),
        "valid, not traced": int((valid & ~traced & specular).sum()),
        "traced, not valid": int((~valid & traced & specular).sum()),
    }


def run_seed(world: Scenario, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    m, records, per_step = traced_run(world, seed)
    clusters = [c.source for step in m.steps for c in step.clusters]
    return {
        "seed": seed,
        "phy s/step": per_step,
        "clusters per step": len(clusters) / len(m.steps),
        "clutter share": float(np.mean([s == "clutter" for s in clusters])),
        "maps": {
            name: score(world, m, records, known_vehicle_map(world, m, model), args.phantom)
            for name, model in configurations().items()
        },
    }


def table(results: list[dict[str, Any]]) -> str:
    lines = []
    for name in configurations():
        maps = [(r["seed"], r["maps"][name]) for r in results]
        keys = next((list(m["phantoms"][0]) for _, m in maps if m["phantoms"]), [])
        lines += [f"### {name}", ""]
        if keys:
            lines += ["| seed | " + " | ".join(keys) + " |", "|---|" + "---|" * len(keys)]
            for seed, m in maps:
                for p in m["phantoms"]:
                    cells = [f"{v:.2f}" if isinstance(v, float) else str(v) for v in p.values()]
                    lines.append(f"| {seed} | " + " | ".join(cells) + " |")
            lines.append("")
        lines += [
            "| seed | landmarks | phantoms | to the nearest SM/MR v_ij, min / median [m] |",
            "|---|---|---|---|",
        ]
        for seed, m in maps:
            d = [p["distance [m]"] for p in m["phantoms"]]
            gap = f"{min(d):.1f} / {np.median(d):.1f}" if d else "—"
            lines.append(f"| {seed} | {m['landmarks']} | {len(m['phantoms'])} | {gap} |")
        lines.append("")
    lines += [
        "| seed | clusters/step | clutter share | phy s/step | valid and traced | valid, not traced | "
        "traced, not valid |",
        "|---|" + "---|" * 6,
    ]
    for r in results:
        m = r["maps"]["paper"]
        lines.append(
            f"| {r['seed']} | {r['clusters per step']:.1f} | {r['clutter share']:.0%} | "
            f"{r['phy s/step']:.2f} | {m['valid and traced']} | {m['valid, not traced']} | "
            f"{m['traced, not valid']} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0", help="A:B (B excluded) or one seed")
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--samples", type=int, default=20_000, help="rays per step")
    parser.add_argument("--phantom", type=float, default=10.0, help="[m] from every true VA: a phantom")
    parser.add_argument("--out", default="second-order-phantoms")
    args = parser.parse_args()
    paper = load_scenario("paper")
    world = replace(
        paper.truncated(min(args.steps, paper.steps)), raytrace_table={"depth": 2, "samples": args.samples}
    )
    results = []
    for seed in parse_seeds(args.seeds):
        results.append(run_seed(world, seed, args))
        print(table(results), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    head = f"paper scenario, Sionna depth 2, {world.steps} steps, {args.samples} rays per step\n\n"
    (out / "second-order-phantoms.md").write_text(head + table(results) + "\n")
    (out / "second-order-phantoms.json").write_text(json.dumps(results, indent=1))
    print(out / "second-order-phantoms.md")


if __name__ == "__main__":
    main()
