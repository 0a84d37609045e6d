"""Cost of the ray-traced path source (docs/raytrace.md §Path source): seconds per traced step,
paths per step and peak memory, on the paper scenario and on Sionna's street canyon (BS at
(−30, 0, 20) m, the vehicle along the street at 1.5 m height), at depth 1–3.

Each depth runs in its own process (Sionna keeps its kernels per process), after one untimed
warm-up trace (the JIT compilation); the times are the median of the timed steps, along the
scenario's trajectory.  Usage: python benchmarks/raytrace.py [--scenes paper,canyon] [--steps N] [--samples S]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

import numpy as np


def one(scene: str, depth: int, steps: int, samples: int) -> dict:
    from slam5g.catalog import load_scenario
    from slam5g.model.simulate import seed_stream, true_trajectory
    from slam5g.phy.config import phy_config
    from slam5g.phy.paths import MULTI
    from slam5g.phy.raytrace import RaytraceConfig, RayTracer, scenario_objects

    scenario = load_scenario("paper")
    phy = phy_config(scenario)
    config = RaytraceConfig(depth=depth, samples=samples, materials=CANYON_MATERIALS)
    t0 = time.perf_counter()
    if scene == "paper":
        tracer = RayTracer(scenario_objects(scenario, config), scenario.bs, phy, config)
        states = true_trajectory(scenario, seed_stream(0, 0))
    else:
        from slam5g.phy.scene_file import read_scene
        from slam5g.phy.sionna_env import sionna_rt

        bs = np.array([-30.0, 0.0, 20.0])
        read = read_scene(sionna_rt().scene.simple_street_canyon, bs, config)
        tracer = RayTracer(read.objects, bs, phy, config)
        states = np.array([[-50.0 + 5.0 * k, 1.0, 1.5, 0.0, 10.0, 0.0, 300.0] for k in range(20)])
    build = time.perf_counter() - t0
    tracer.paths(states[0], seed=0)  # JIT warm-up
    times, counts, multi = [], [], []
    for k in range(steps):
        t0 = time.perf_counter()
        paths = tracer.paths(states[k % len(states)], seed=k + 1)
        times.append(time.perf_counter() - t0)
        counts.append(len(paths))
        multi.append(float(paths.power[paths.kind == MULTI].sum() / paths.power.sum()))
    return {
        "scene": scene,
        "depth": depth,
        "build_s": build,
        "step_s": float(np.median(times)),
        "paths": float(np.mean(counts)),
        "multi_power_share": float(np.mean(multi)),
        "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
    }


#: The street canyon's materials as slam5g types (as examples/ray_traced.py), the floor unmodelled.
CANYON_MATERIALS = {"glass": "SM", "wood": "SM", "marble": "VR", "brick": "VR", "concrete": "unmodelled"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--samples", type=int, default=20_000)
    parser.add_argument("--depths", default="1,2,3")
    parser.add_argument("--scenes", default="paper,canyon")
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one is not None:
        print(json.dumps(one(args.scenes, args.one, args.steps, args.samples)))
        return
    print(f"{args.samples} rays per step, {args.steps} steps per depth")
    print("scene   depth  build [s]  step [s]  paths  multi-bounce power share  peak RSS [GB]")
    for scene in args.scenes.split(","):
        for depth in (int(d) for d in args.depths.split(",")):
            cmd = [
                sys.executable,
                __file__,
                "--one",
                str(depth),
                "--steps",
                str(args.steps),
                "--scenes",
                scene,
            ]
            out = subprocess.run(
                [*cmd, "--samples", str(args.samples)], capture_output=True, text=True, check=True
            )
            r = json.loads(out.stdout.strip().splitlines()[-1])
            print(
                f"{scene:6s}  {r['depth']:5d}  {r['build_s']:9.2f}  {r['step_s']:8.2f}  {r['paths']:5.0f}  "
                f"{r['multi_power_share']:24.3f}  {r['peak_rss_gb']:13.2f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
