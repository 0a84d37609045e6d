"""Same estimator, old and new code: position MAE and final GOSPA of the particle SLAM filter over
seeds, with Monte-Carlo intervals, and whether each seed's estimate is bit for bit the same.

``run`` simulates the paper scenario for each seed and runs the filter with both likelihoods,
writing per seed the position MAE (k >= 3), the final overall GOSPA and a SHA-256 digest of the
estimate (every step's state and covariance, the final trajectory) to a JSON file.  It imports
whichever ``slam5g`` the interpreter has, so the same command run in an environment with an
older checkout records the old code; ``--previous`` runs the current code with
``PmbmParams(batched=False)``, the previous approach to the map update; ``--threads T`` runs the
filter on T threads (docs/particles.md §Speed), ``--islands W`` as W islands in up to
``--processes P`` processes (docs/particles.md §Islands; neither passed on when 1, so that code
without the options runs too).  ``compare`` prints,
per likelihood, each file's mean MAE and GOSPA with its 95 % interval (mean ± 1.96 s/√n), the
difference of the two (paired by seed) with its interval, and how many seeds are identical.

    python benchmarks/accuracy.py run --seeds 0:10 [--particles 2000] [--previous] [--threads T]
        [--islands W] [--processes P] --out FILE.json
    python benchmarks/accuracy.py compare OLD.json NEW.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

LIKELIHOODS = ("all-paths", "specular")


def run(
    seeds: range,
    particles: int,
    steps: int | None,
    previous: bool,
    threads: int = 1,
    islands: int = 1,
    processes: int = 1,
) -> dict:
    import slam5g
    from slam5g.model.simulate import SIMULATOR_STREAM
    from slam5g.pipeline import ESTIMATOR_STREAM

    scenario = slam5g.load_scenario("paper")
    if steps is not None:
        scenario = scenario.truncated(steps)
    out: dict = {
        "particles": particles,
        "previous": previous,
        "threads": threads,
        "islands": islands,
        "seeds": {},
    }
    options = {"threads": threads} if threads > 1 else {}
    if islands > 1:
        options["islands"] = islands
    extra = {"processes": processes} if islands > 1 else {}
    for seed in seeds:
        m = slam5g.simulate(scenario, slam5g.seed_stream(seed, SIMULATOR_STREAM))
        row = {}
        for variant in LIKELIHOODS:
            params = slam5g.PmbmParams.from_config(scenario.estimator, variant)
            if previous:
                params = replace(params, batched=False)
            est = slam5g.filter_slam(
                m,
                scenario.estimator,
                params,
                slam5g.ParticleParams(particles=particles, **options),
                slam5g.seed_stream(seed, ESTIMATOR_STREAM[variant]),
                **extra,
            )
            metrics = slam5g.evaluate(est, "accuracy", truth=m.truth)
            digest = hashlib.sha256(est.final.trajectory.tobytes())
            for s in est.steps:
                digest.update(s.vehicle.tobytes())
                digest.update(s.vehicle_cov.tobytes())
            row[variant] = {
                "mae": metrics["vehicle"]["position_mae"],
                "gospa": metrics["gospa"]["overall"][-1],
                "digest": digest.hexdigest(),
                "time_s": est.runtime.total_s,
            }
            print(
                f"seed {seed} {variant}: MAE {row[variant]['mae']:.4f} m, "
                f"GOSPA {row[variant]['gospa']:.3f} m",
                flush=True,
            )
        out["seeds"][str(seed)] = row
    return out


def interval(values: list[float]) -> str:
    v = np.asarray(values, dtype=float)
    half = 1.96 * v.std(ddof=1) / math.sqrt(len(v)) if len(v) > 1 else math.nan
    return f"{v.mean():.4f} ± {half:.4f}"


def compare(old: dict, new: dict) -> str:
    seeds = sorted(set(old["seeds"]) & set(new["seeds"]), key=int)
    lines = [
        f"{len(seeds)} seeds, {new['particles']} particles",
        "",
        "| likelihood | metric | old | new | new - old (paired) | identical seeds |",
        "|---|---|---|---|---|---|",
    ]
    for variant in LIKELIHOODS:
        same = sum(old["seeds"][s][variant]["digest"] == new["seeds"][s][variant]["digest"] for s in seeds)
        for metric, label in (("mae", "position MAE [m]"), ("gospa", "final GOSPA [m]")):
            a = [old["seeds"][s][variant][metric] for s in seeds]
            b = [new["seeds"][s][variant][metric] for s in seeds]
            lines.append(
                f"| {variant} | {label} | {interval(a)} | {interval(b)} "
                f"| {interval(list(np.subtract(b, a)))} | {same} / {len(seeds)} |"
            )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run the filter over seeds and record the metrics")
    r.add_argument("--seeds", default="0:10", help="A:B, the seeds A..B-1")
    r.add_argument("--particles", type=int, default=2000)
    r.add_argument("--steps", type=int, default=None, help="the first STEPS steps only (default: all)")
    r.add_argument("--previous", action="store_true", help="PmbmParams(batched=False)")
    r.add_argument("--threads", type=int, default=1, help="the filter's threads (default 1)")
    r.add_argument("--islands", type=int, default=1, help="the filter's islands (default 1)")
    r.add_argument("--processes", type=int, default=1, help="processes for the islands (default 1)")
    r.add_argument("--out", type=Path, required=True)
    c = sub.add_parser("compare", help="compare two recorded runs")
    c.add_argument("old", type=Path)
    c.add_argument("new", type=Path)
    args = parser.parse_args()
    if args.command == "run":
        a, _, b = args.seeds.partition(":")
        if not (a.isdigit() and b.isdigit() and int(a) < int(b)):
            parser.error(f"--seeds: found {args.seeds!r}, expected A:B with A < B")
        result = run(
            range(int(a), int(b)),
            args.particles,
            args.steps,
            args.previous,
            args.threads,
            args.islands,
            args.processes,
        )
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1))
    else:
        print(compare(json.loads(args.old.read_text()), json.loads(args.new.read_text())))


if __name__ == "__main__":
    main()
