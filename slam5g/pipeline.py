"""``slam5g run``: measurements (simulated or read), every requested estimator, result files,
metrics, plots and a summary table (SPEC §8).

Seed streams (SPEC §3): stream 0 simulates; the estimator runs of a likelihood variant take a
fixed stream each (all-paths 1, specular 2), so every backend and both likelihoods of a seed see
the same measurements, and a run of one variant reproduces that variant of a run of both.
Runs execute one after another, so their per-step times are comparable.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from slam5g import __version__
from slam5g.backend.estimate import Estimate
from slam5g.backend.filtering import filter_known_vehicle, filter_slam
from slam5g.backend.hypothesis import BEST, Selection, from_truth
from slam5g.backend.smoothing import GraphModel, smooth
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.particles import ParticleParams
from slam5g.metrics import evaluate, summary_row, table_text
from slam5g.model.measurements import Measurements, read_measurements
from slam5g.model.scenario import Scenario
from slam5g.model.simulate import SIMULATOR_STREAM, seed_stream, simulate
from slam5g.results import result_name, write_result

ESTIMATOR_STREAM = {"all-paths": 1, "specular": 2}
#: The backends this version of the library has.
BACKENDS_AVAILABLE = ("filter", "smoother")


@dataclass(frozen=True)
class RunRequest:
    """What ``slam5g run`` was asked to do."""

    scenario: Scenario
    scenario_label: str
    out: Path
    backends: tuple[str, ...] = BACKENDS_AVAILABLE
    likelihoods: tuple[str, ...] = ("all-paths", "specular")
    measurements: Path | None = None
    particles: int = 2000
    known_vehicle: bool = False
    associations: str = "filter"
    hypotheses: Selection = BEST
    steps: int | None = None
    seed: int = 0


def load_measurements(request: RunRequest) -> Measurements:
    """Simulated (simulator stream of the seed) or read measurements, truncated to ``steps``."""
    scenario = request.scenario
    if request.measurements is None:
        if request.steps is not None:
            scenario = scenario.truncated(request.steps)
        return simulate(scenario, seed_stream(request.seed, SIMULATOR_STREAM))
    m = read_measurements(request.measurements)
    name = str(request.measurements)
    if not np.isclose(m.dt, scenario.dt, rtol=0, atol=1e-12):
        raise ValueError(f"{name}: dt: found {m.dt}, expected {scenario.dt} (the scenario's)")
    if not np.allclose(m.base_station, scenario.bs, rtol=0, atol=1e-9):
        raise ValueError(
            f"{name}: base_station: found {m.base_station.tolist()}, expected {list(scenario.base_station)}"
        )
    return m.truncated(request.steps) if request.steps is not None else m


def run_filter(
    request: RunRequest, measurements: Measurements, likelihood: str, progress: bool = False
) -> Estimate:
    """The filter run of one likelihood variant: the PMBM map filter along the true trajectory
    (``known_vehicle``) or the particle SLAM filter, on the estimator stream of the variant."""
    params = PmbmParams.from_scenario(request.scenario, likelihood)
    config: dict[str, Any] = {
        "scenario": request.scenario_label,
        "seed": request.seed,
        "steps": len(measurements.steps),
        "measurements": str(request.measurements) if request.measurements else "simulated",
        "estimator_stream": ESTIMATOR_STREAM[likelihood],
        "version": __version__,
    }
    if request.known_vehicle:
        return filter_known_vehicle(measurements, params, {**config, "proposal": "none (known vehicle)"})
    rng = seed_stream(request.seed, ESTIMATOR_STREAM[likelihood])
    particles = ParticleParams(particles=request.particles)
    return filter_slam(
        measurements,
        request.scenario,
        params,
        particles,
        rng,
        config,
        progress=progress,
        selection=request.hypotheses,
    )


def run_smoother(request: RunRequest, measurements: Measurements, filtered: Estimate) -> list[Estimate]:
    """The smoother of the filter run ``filtered``, one estimate per selected hypothesis, heaviest
    first; with ``associations = "truth"`` the one hypothesis of the source labels (initial
    values from the filter).

    Each ranked result's config carries ``rank`` (1, 2, ...), its pair's ``log_weight``, and
    ``copies`` and ``log_mass`` (the filter's pairs with the same associations, and the log of
    their summed weight).  The online (``steps``) block of rank 1 follows each step's best pair
    (SPEC §7).  A lower-ranked pair was not the best at earlier steps, so its online block
    follows its own associations up to each step — data up to k, but associations chosen with
    all the data (config ``online``): its per-step metrics flatter it against rank 1.
    """
    model = GraphModel.from_scenario(request.scenario, filtered.likelihood)
    config = {**filtered.config, "associations": request.associations}
    steps = len(measurements.steps)
    if request.associations == "truth":
        final = from_truth(measurements, request.scenario.likelihood, filtered.final.trajectory)
        return [smooth(model, final, [final] * steps, measurements, config)]
    per_step = filtered.extra["hypotheses"]  # each step's best pair, taken before resampling
    selected = filtered.extra["selected"]
    if request.hypotheses.top is not None and len(selected) < request.hypotheses.top:
        warnings.warn(
            f"--hypotheses {request.hypotheses}: the filter ({filtered.likelihood}) has "
            f"{len(selected)} distinct hypotheses; smoothing {len(selected)}",
            RuntimeWarning,
            stacklevel=2,
        )
    out: list[Estimate] = []
    for rank, hyp in enumerate(selected, start=1):
        ranked = {
            **config,
            "hypotheses": str(request.hypotheses),
            "rank": rank,
            "log_weight": hyp.log_weight,
            "copies": hyp.copies,
            "log_mass": hyp.log_mass,
            "online": "each step's best pair" if rank == 1 else "this pair's associations up to each step",
        }
        online = per_step if rank == 1 else [hyp] * steps
        bound = out[0].bound if out else None  # the same graph at the truth for every rank
        out.append(smooth(model, hyp, online, measurements, ranked, bound=bound))
    return out


def run(request: RunRequest, progress: bool = False) -> list[dict[str, Any]]:
    """Everything ``slam5g run`` does; returns the metrics of each result (when truth is known).
    ``progress`` shows a progress bar over the steps of each SLAM run.  The smoother refines the
    filter's hypothesis, so the filter runs whenever either backend is asked for; with a known
    vehicle there is nothing to smooth and only the filter runs."""
    for backend in request.backends:
        if backend not in BACKENDS_AVAILABLE:
            raise ValueError(f"--backend: found {backend!r}, expected one of {', '.join(BACKENDS_AVAILABLE)}")
    if request.known_vehicle and request.backends == ("smoother",):
        raise ValueError(
            "--backend smoother needs an unknown vehicle: with --known-vehicle there is nothing to smooth"
        )
    if request.associations == "truth" and "smoother" not in request.backends:
        raise ValueError("--associations truth applies to the smoother: add --backend smoother or both")
    if request.hypotheses != BEST:
        flag = f"--hypotheses {request.hypotheses}"
        if "smoother" not in request.backends:
            raise ValueError(f"{flag} chooses what the smoother refines: add --backend smoother or both")
        if request.known_vehicle:
            raise ValueError(
                f"{flag} needs an unknown vehicle: with --known-vehicle there is nothing to smooth"
            )
        if request.associations == "truth":
            raise ValueError(f"{flag} chooses among the filter's hypotheses: it needs --associations filter")
    request.out.mkdir(parents=True, exist_ok=True)
    measurements = load_measurements(request)
    estimates, metrics = [], []
    for likelihood in request.likelihoods:
        filtered = run_filter(request, measurements, likelihood, progress)
        runs = []
        if "filter" in request.backends:
            runs.append(filtered)
        if "smoother" in request.backends and not request.known_vehicle:
            for stale in request.out.glob(f"result-smoother-{likelihood}-rank*.json"):
                stale.unlink()  # ranks of an earlier run with more hypotheses
            runs.extend(run_smoother(request, measurements, filtered))
        for estimate in runs:
            name = result_name(estimate.backend, likelihood, estimate.config.get("rank", 1))
            path = write_result(estimate, request.out / name)
            estimates.append(estimate)
            if estimate.truth is not None:
                metrics.append(evaluate(estimate, str(path)))
    if metrics:
        write_metrics(metrics, request.out / "metrics.json")
        draw(metrics, estimates, request.out)
    return metrics


def write_metrics(metrics: list[dict[str, Any]], path: Path) -> Path:
    path.write_text(json.dumps({"results": metrics}, indent=1, allow_nan=False))
    return path


def draw(metrics: list[dict[str, Any]], estimates: list[Estimate], out: Path) -> list[Path]:
    from slam5g.plots import (
        plot_gospa_overall,
        plot_gospa_per_type,
        plot_maps,
        plot_vehicle_errors,
        plot_vehicle_mae,
    )

    paths = [
        plot_gospa_per_type(metrics, out / "gospa-per-type.png"),
        plot_gospa_overall(metrics, out / "gospa-overall.png"),
        plot_maps(estimates, out / "map.png"),
    ]
    if not all(e.config.get("known_vehicle") for e in estimates):
        paths.append(plot_vehicle_errors(metrics, estimates, out / "vehicle-errors.png"))
        paths.append(plot_vehicle_mae(metrics, out / "vehicle-mae.png"))
    return paths


def summary(metrics: list[dict[str, Any]]) -> str:
    return table_text([summary_row(m) for m in metrics])
