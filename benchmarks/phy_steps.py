"""The physical layer per step on whole scenes, by stage (docs/realism.md §Cost of the physical
layer).

For each scene the steps of one seed go through the stages of
:func:`slam5g.phy.simulate.phy_step` in turn, each timed on one BLAS thread (as
:func:`~slam5g.phy.simulate.simulate_phy` runs them): the path source (the geometric model, or
the ray tracer after one untimed warm-up trace), the channel tensor, the noisy observation, the
estimator, the grouping into clusters and the labels.  Scenes: ``paper`` (the paper scenario on
the geometric channel), ``canyon`` (Sionna's street canyon on the geometric channel, clusters of
30–60 paths) and ``canyon-sionna`` (the canyon traced at depth 1, ``--samples`` rays a step).
Printed: per scene the paths and the largest cluster a step, the median seconds a step of each
stage, and their sum with and without the path source.

    python benchmarks/phy_steps.py [--scenes paper,canyon,canyon-sionna] [--steps 5] [--seed 0]
        [--samples 20000]
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from slam5g.catalog import load_scenario
from slam5g.model.scenario import Scenario
from slam5g.model.simulate import SIMULATOR_STREAM, seed_stream, true_trajectory
from slam5g.phy.clusters import cluster_paths
from slam5g.phy.config import phy_config
from slam5g.phy.estimator import estimate_paths
from slam5g.phy.geometric import geometric_paths
from slam5g.phy.labels import cluster_labels
from slam5g.phy.raytrace import raytrace_config, raytrace_source
from slam5g.phy.signal import channel_tensor, observe

STAGES = ("source", "tensor", "observe", "estimate", "cluster", "labels")


def canyon(samples: int) -> Scenario:
    """The street canyon of examples/ray_traced.py (its surfaces read from the scene)."""
    path = Path(__file__).parents[1] / "examples" / "ray_traced.py"
    spec = importlib.util.spec_from_file_location("ray_traced", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.canyon_scenario(20, samples)


def scene(name: str, samples: int) -> tuple[Scenario, Any]:
    """The scenario and its path source."""
    if name == "paper":
        return load_scenario("paper"), geometric_paths
    world = canyon(samples)
    if name == "canyon":
        return world, geometric_paths
    if name == "canyon-sionna":
        return raytrace_source(world, phy_config(world), raytrace_config(world))
    raise SystemExit(f"--scenes: found {name!r}, expected paper, canyon or canyon-sionna")


def run(name: str, steps: int, seed: int, samples: int) -> dict[str, Any]:
    world, paths_of = scene(name, samples)
    phy = phy_config(world)
    rng = seed_stream(seed, SIMULATOR_STREAM)
    states = true_trajectory(world, rng)
    times = {s: [] for s in STAGES}
    counts, largest = [], []
    with threadpool_limits(limits=1, user_api="blas"):
        paths_of(world, phy, 1, states[0], rng)  # the tracer's JIT, the estimator's caches
        for k in range(1, min(steps, world.steps) + 1):
            t = [time.perf_counter()]
            paths = paths_of(world, phy, k, states[k - 1], rng)
            t.append(time.perf_counter())
            h = channel_tensor(paths, phy)
            t.append(time.perf_counter())
            observation = observe(h, phy, rng)
            t.append(time.perf_counter())
            estimated = estimate_paths(observation, phy)
            t.append(time.perf_counter())
            clusters = cluster_paths(estimated, phy)
            t.append(time.perf_counter())
            cluster_labels(clusters, estimated, paths, world.landmarks(), phy)
            t.append(time.perf_counter())
            for stage, a, b in zip(STAGES, t[:-1], t[1:], strict=True):
                times[stage].append(b - a)
            counts.append(len(paths))
            largest.append(max((len(rows) for rows in clusters.index), default=0))
    median = {s: float(np.median(v)) for s, v in times.items()}
    return {"scene": name, "paths": float(np.mean(counts)), "largest": float(np.mean(largest)), **median}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", default="paper,canyon,canyon-sionna")
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--samples", type=int, default=20_000)
    args = parser.parse_args()
    head = "| scene | paths | largest cluster | " + " | ".join(f"{s} [s]" for s in STAGES)
    print(head + " | sum [s] | without the path source [s] |")
    print("|---|" + "---|" * (len(STAGES) + 4))
    for name in args.scenes.split(","):
        r = run(name, args.steps, args.seed, args.samples)
        total = sum(r[s] for s in STAGES)
        cells = " | ".join(f"{r[s]:.3f}" for s in STAGES)
        sizes = f"{r['paths']:.0f} | {r['largest']:.0f}"
        print(f"| {name} | {sizes} | {cells} | {total:.3f} | {total - r['source']:.3f} |", flush=True)


if __name__ == "__main__":
    main()
