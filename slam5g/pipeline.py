"""``slam5g run``: measurements (simulated or read), every requested estimator, result files,
metrics, plots and a summary table (docs/files.md §Commands).

Seed streams (docs/conventions.md §Randomness): stream 0 simulates; the estimator runs of a
likelihood variant take a fixed stream each (all-paths 1, specular 2), so every backend and both
likelihoods of a seed see the same measurements, and a run of one variant reproduces that variant
of a run of both.
The runs of the likelihood variants execute one after another (``workers`` 1), so their
per-step times are comparable; with ``workers`` >= 2 they run at the same time in separate
processes, one core each (:func:`estimate_all`), and the results are the same.

The estimators see the measurements and the estimator configuration only; this module is where
the truth meets them: it passes the true trajectory to the known-vehicle filter and the source
labels to ``--associations truth`` (oracle options the user chose), and computes the bounds and
attaches them, with the truth, to each estimate (docs/conventions.md §Estimators never read truth).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import signal
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from slam5g import __version__
from slam5g.backend.bound import cramer_rao, filter_bound, known_vehicle_bound, labelled
from slam5g.backend.estimate import Bound, Estimate, attach_truth
from slam5g.backend.filtering import check_measurements, filter_known_vehicle, filter_slam
from slam5g.backend.hybrid import HybridModel, smooth_hybrid
from slam5g.backend.hypothesis import from_truth
from slam5g.backend.smoothing import GraphModel, smooth
from slam5g.frontend.hypotheses import BEST, Selection
from slam5g.frontend.memory import check_memory
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.particles import ParticleParams
from slam5g.metrics import evaluate, summary_row, table_text
from slam5g.model.documents import write_atomic
from slam5g.model.estimator import EstimatorConfig, estimator_to_dict
from slam5g.model.fields import UsageError
from slam5g.model.likelihood_file import LikelihoodTable
from slam5g.model.measurements import Measurements, Truth, read_measurements
from slam5g.model.scenario import Scenario
from slam5g.model.simulate import SIMULATOR_STREAM, seed_stream, simulate
from slam5g.publish import check_out, staged
from slam5g.results import result_name, write_result

ESTIMATOR_STREAM = {"all-paths": 1, "specular": 2}
#: The backends this version of the library has (``hybrid`` writes ``smoother-hybrid`` results).
BACKENDS_AVAILABLE = ("filter", "smoother", "hybrid")
#: What ``slam5g run`` runs unless told otherwise: the hybrid smoother's online block costs
#: about as much as the filter (docs/hybrid.md §Cost), so it is asked for by name (or ``both``).
BACKENDS_DEFAULT = ("filter", "smoother")


@dataclass(frozen=True)
class RunRequest:
    """What ``slam5g run`` was asked to do."""

    scenario: Scenario
    scenario_label: str
    out: Path
    backends: tuple[str, ...] = BACKENDS_DEFAULT
    likelihoods: tuple[str, ...] = ("all-paths", "specular")
    measurements: Path | None = None
    particles: int = 2000
    known_vehicle: bool = False
    associations: str = "filter"
    hypotheses: Selection = BEST
    steps: int | None = None
    seed: int = 0
    estimator: EstimatorConfig | None = None
    known_blockage: bool = False
    channel: str = "table"
    likelihood_table: LikelihoodTable | None = None
    outliers: bool = False
    max_leaves: int | None = None
    robust: tuple[str, float] | None = None
    hybrid_online: bool = True
    workers: int = 1
    threads: int = 1
    islands: int = 1

    @property
    def estimator_config(self) -> EstimatorConfig:
        """What the estimators assume: ``estimator`` (a ``slam5g-estimator/1`` file) or the
        scenario's, with the likelihood of ``likelihood_table`` when given (its rows over Table
        I), told the world's LOS-blockage schedule only with ``known_blockage``."""
        config = self.estimator or self.scenario.estimator
        if self.likelihood_table is not None:
            config = replace(config, likelihood=self.likelihood_table.model)
        if self.known_blockage:
            config = replace(config, known_los_blocked=self.scenario.sensor.los_blocked)
        return config


#: Where simulated measurements come from: the Table I generator, the physical layer on the
#: geometric paths, or the physical layer on ray-traced paths (docs/raytrace.md §Commands).
CHANNELS = ("table", "phy", "sionna")


def simulate_measurements(
    scenario: Scenario,
    seed: int,
    channel: str = "table",
    progress: bool = False,
    keep_step: int | None = None,
) -> tuple[Measurements, Any]:
    """A scenario's measurements on the simulator stream of ``seed``: drawn from the likelihood
    table (``table``, docs/likelihood.md §Simulating clusters) or made by the physical layer's
    channel and estimator (``phy``, docs/phy.md §Measurements), or by the same on Sionna's
    ray-traced paths (``sionna``, docs/raytrace.md §Commands); all share the true trajectory.
    Also returns, for the physical layer, its record of step ``keep_step`` (else None)."""
    rng = seed_stream(seed, SIMULATOR_STREAM)
    if channel == "table":
        return simulate(scenario, rng), None
    if channel not in CHANNELS:
        raise UsageError(f"--channel: found {channel!r}, expected one of {', '.join(CHANNELS)}")
    from slam5g.phy.config import phy_config, phy_record
    from slam5g.phy.simulate import simulate_phy

    phy = phy_config(scenario)
    options: dict[str, Any] = {}
    if channel == "sionna":
        from slam5g.phy.raytrace import raytrace_config, raytrace_record, raytrace_source

        config = raytrace_config(scenario)
        scenario, options["paths_of"] = raytrace_source(scenario, phy, config)
        options["channel"] = {"kind": "sionna", "phy": phy_record(phy), "raytrace": raytrace_record(config)}

    kept = []

    def on_step(step: Any) -> None:
        bar.update()
        if step.k == keep_step:
            kept.append(step)

    with tqdm(total=scenario.steps, desc="phy", unit="step", disable=not progress, leave=False) as bar:
        m = simulate_phy(scenario, phy, rng, on_step, **options)
    return m, (kept[0] if kept else None)


def load_measurements(request: RunRequest, progress: bool = False) -> Measurements:
    """Simulated (simulator stream of the seed) or read measurements, truncated to ``steps``;
    their time step and BS must be those of the estimator configuration."""
    scenario = request.scenario
    if request.measurements is None:
        if request.steps is not None:
            scenario = scenario.truncated(request.steps)
        m, _ = simulate_measurements(scenario, request.seed, request.channel, progress)
        name = f"scenario {scenario.name!r}"
    else:
        m = read_measurements(request.measurements)
        name = str(request.measurements)
        m = m.truncated(request.steps) if request.steps is not None else m
    whose = "the estimator configuration's, --estimator" if request.estimator else "the scenario's"
    check_measurements(m, request.estimator_config, name, whose)
    if request.measurements is not None and m.truth is not None:
        other = truth_mismatch(scenario, m.truth)
        if other:
            warnings.warn(f"{name}: {other}; the metrics use the file's truth", stacklevel=2)
    if request.likelihood_table is not None:
        radio = measurement_radio(m, name, request.channel if request.measurements is None else None)
        mismatch = radio_mismatch(request.likelihood_table, radio)
        if mismatch:
            warnings.warn(f"{name}: {mismatch}", stacklevel=2)
    return m


def truth_mismatch(scenario: Scenario, truth: Truth) -> str | None:
    """Why a measurement file's truth is not the world of ``scenario`` (other landmarks, another
    start), or None: measurements of another scenario are usable but should not pass unnoticed."""
    ours = scenario.landmarks()
    world = f"scenario {scenario.name!r}"
    if [k for k, _ in truth.landmarks] != [k for k, _ in ours]:
        found = ", ".join(k for k, _ in truth.landmarks) or "none"
        return f"its truth has the landmarks {found}, {world} has {', '.join(k for k, _ in ours) or 'none'}"
    for j, ((kind, x), (_, y)) in enumerate(zip(truth.landmarks, ours, strict=True)):
        if not np.allclose(x, y, rtol=0, atol=1e-6):
            where = f"{np.asarray(x).tolist()}, {world} has it at {np.asarray(y).tolist()}"
            return f"its truth's landmark {j} ({kind}) is at {where}"
    return None


def measurement_radio(m: Measurements, name: str, simulated: str | None) -> str | None:
    """What made the measurements (``name``, for errors): ``table``, ``phy:<fingerprint>`` or
    None (unknown: a file without a ``channel`` block).  ``simulated`` is the channel they were
    just simulated with."""
    channel = m.channel
    if channel is None:
        return simulated if simulated == "table" else None
    if channel["kind"] == "table":
        return "table"
    from slam5g.model.fields import Place
    from slam5g.phy.config import parse_phy, phy_fingerprint

    radio = phy_fingerprint(
        parse_phy(channel["phy"], Place(name).at("channel").at("phy")), channel.get("estimator")
    )
    return f"{channel['kind']}:{radio}"


def radio_mismatch(table: LikelihoodTable, radio: str | None) -> str | None:
    """Why ``table`` does not fit measurements made by ``radio``, or None
    (docs/calibration.md §Provenance)."""
    made = table.provenance
    if made is None or radio is None:
        return None
    calibrated = "table" if made.channel == "table" else f"{made.channel}:{made.phy}"
    if calibrated == radio:
        return None
    describe = {"table": "the Table I generator"}
    return (
        f"the likelihood table {table.file} was calibrated on {describe.get(calibrated, calibrated)}, "
        f"these measurements come from {describe.get(radio, radio)}"
    )


def most_clusters(measurements: Measurements) -> int:
    """The most clusters of any step: what a filter's memory grows with (docs/particles.md §Memory)."""
    return max((len(step.clusters) for step in measurements.steps), default=0)


def run_filter(
    request: RunRequest,
    measurements: Measurements,
    likelihood: str,
    progress: bool = False,
    processes: int = 1,
) -> Estimate:
    """The filter run of one likelihood variant: the PMBM map filter along the true trajectory
    (``known_vehicle``, an oracle) or the particle SLAM filter (``request.islands`` islands in
    up to ``processes`` processes), on the estimator stream of the variant; with the truth and
    its bound attached when the measurements carry the truth."""
    estimator = request.estimator_config
    params = PmbmParams.from_config(estimator, likelihood)
    check_memory(
        1 if request.known_vehicle else request.particles, most_clusters(measurements), "--particles"
    )
    config: dict[str, Any] = {
        "scenario": request.scenario_label,
        "seed": request.seed,
        "steps": len(measurements.steps),
        "measurements": str(request.measurements) if request.measurements else "simulated",
        "channel": None if request.measurements else request.channel,
        "likelihood_table": request.likelihood_table.file if request.likelihood_table else None,
        "estimator_stream": ESTIMATOR_STREAM[likelihood],
        "known_blockage": [list(r) for r in estimator.known_los_blocked],
        "estimator": estimator_to_dict(estimator),  # what the estimators assumed, whole
        "version": __version__,
    }
    if request.known_vehicle:
        if measurements.truth is None:
            raise UsageError("--known-vehicle needs the true trajectory, and the measurements carry no truth")
        estimate = filter_known_vehicle(
            measurements,
            params,
            measurements.truth.trajectory,
            {**config, "proposal": "none (known vehicle)"},
        )
    else:
        estimate = filter_slam(
            measurements,
            estimator,
            params,
            ParticleParams(particles=request.particles, threads=request.threads, islands=request.islands),
            seed_stream(request.seed, ESTIMATOR_STREAM[likelihood]),
            config,
            progress=progress,
            selection=request.hypotheses,
            processes=processes,
        )
    return with_truth(estimate, measurements, request.scenario, estimator)


def with_truth(
    estimate: Estimate,
    measurements: Measurements,
    scenario: Scenario,
    estimator: EstimatorConfig | None = None,
    bound: Bound | None = None,
) -> Estimate:
    """The estimate with the measurements' truth and the bound of its backend attached (the
    estimate unchanged when the measurements carry no truth).

    The bound of a filter is that of :func:`~slam5g.backend.bound.filter_bound` (the vehicle with
    the true map, the BS seen where the scenario's line of sight is free) or, with a known
    vehicle, the landmark bound alone; that of a smoother the batch bound of :func:`smoother_bound`
    (``bound``, when given, is it already computed: it does not depend on the hypothesis).
    ``estimator`` (default: the scenario's) gives the p_D, Q, prior and likelihood table.
    """
    truth = measurements.truth
    if truth is None:
        return estimate
    estimator = estimator or scenario.estimator
    if bound is None and estimate.backend in ("smoother", "smoother-hybrid"):
        bound = smoother_bound(GraphModel.from_config(estimator, estimate.likelihood), measurements)
    elif bound is None and estimate.known_vehicle:
        bound = known_vehicle_bound(measurements, estimator.likelihood, estimate.likelihood)
    elif bound is None:
        visible = [scenario.sensor.los_visible(k) for k in range(1, len(measurements.steps) + 1)]
        bound = filter_bound(measurements, estimator, estimate.likelihood, visible)
    return attach_truth(estimate, truth, bound)


def smoother_bound(model: GraphModel, measurements: Measurements) -> Bound | None:
    """The batch bound of :func:`cramer_rao` when the truth and every source label are known."""
    if measurements.truth is None:
        return None
    if not labelled(measurements):
        warnings.warn(
            "smoother: the bound needs every cluster's source label; it is omitted",
            RuntimeWarning,
            stacklevel=2,
        )
        return None
    return cramer_rao(model, measurements)


def run_smoother(request: RunRequest, measurements: Measurements, filtered: Estimate) -> list[Estimate]:
    """The smoother of the filter run ``filtered``, one estimate per selected hypothesis, heaviest
    first; with ``associations = "truth"`` the one hypothesis of the source labels (an oracle;
    initial values from the filter).  The truth and the batch bound are attached to each.

    Each ranked result's config carries its pair's ``log_weight``, and ``copies`` and
    ``log_mass`` (the filter's pairs with the same associations, and the log of their summed
    weight).  The online (``steps``) block of rank 1 follows each step's best pair
    (docs/smoother.md §Online).  A lower-ranked pair was not the best at earlier steps, so its online
    block follows its own associations up to each step — data up to k, but associations chosen
    with all the data (config ``online``): its per-step metrics flatter it against rank 1.
    """
    estimator = request.estimator_config
    model = GraphModel.from_config(estimator, filtered.likelihood, request.robust)
    config = {**filtered.config, "associations": request.associations}
    steps = len(measurements.steps)
    bound = smoother_bound(model, measurements)  # the same graph at the truth for every rank

    def scored(estimate: Estimate) -> Estimate:
        return with_truth(estimate, measurements, request.scenario, estimator, bound)

    if request.associations == "truth":
        final = from_truth(measurements, estimator.likelihood, filtered.final.trajectory)
        return [scored(smooth(model, final, [final] * steps, measurements, config))]
    if filtered.filter_run is None:
        raise UsageError(
            "the smoother needs a particle-filter run (a known-vehicle run has nothing to smooth)"
        )
    per_step = filtered.filter_run.best  # each step's best pair, taken before resampling
    selected = filtered.filter_run.selected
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
            "log_weight": hyp.log_weight,
            "copies": hyp.copies,
            "log_mass": hyp.log_mass,
            "online": "each step's best pair" if rank == 1 else "this pair's associations up to each step",
        }
        online = per_step if rank == 1 else [hyp] * steps
        out.append(scored(smooth(model, hyp, online, measurements, ranked, rank=rank)))
    return out


def run_hybrid(request: RunRequest, measurements: Measurements, filtered: Estimate) -> Estimate:
    """The hybrid smoother (docs/hybrid.md §Batch) of the filter run's best hypothesis (or, with
    ``associations = "truth"``, of the source labels' associations), its online block following
    each step's best pair (``hybrid_online``; otherwise the batch estimate stands in at every
    step); with the truth and the batch bound attached."""
    estimator = request.estimator_config
    model = HybridModel.from_config(estimator, filtered.likelihood, request.outliers, request.max_leaves)
    config = {**filtered.config, "associations": request.associations}
    steps = len(measurements.steps)
    if request.associations == "truth":
        final = from_truth(measurements, estimator.likelihood, filtered.final.trajectory)
        per_step: Any = [final] * steps
    elif filtered.filter_run is None:
        raise UsageError(
            "the hybrid smoother needs a particle-filter run (a known-vehicle run has nothing to smooth)"
        )
    else:
        final, per_step = filtered.filter_run.selected[0], filtered.filter_run.best
    config["hybrid_online"] = request.hybrid_online
    estimate = smooth_hybrid(model, final, per_step if request.hybrid_online else None, measurements, config)
    return with_truth(
        estimate, measurements, request.scenario, estimator, smoother_bound(model.graph, measurements)
    )


def run(request: RunRequest, progress: bool = False) -> list[dict[str, Any]]:
    """Everything ``slam5g run`` does; returns the metrics of each result (when truth is known).
    ``progress`` shows a progress bar over the steps of each SLAM run.  The smoother refines the
    filter's hypothesis, so the filter runs whenever either backend is asked for; with a known
    vehicle there is nothing to smooth and only the filter runs.  The outputs (results,
    ``metrics.json``, plots) replace those of ``request.out`` together or not at all
    (:func:`slam5g.publish.staged`): a failing or interrupted run leaves the folder as it was."""
    for backend in request.backends:
        if backend not in BACKENDS_AVAILABLE:
            raise UsageError(f"--backend: found {backend!r}, expected one of {', '.join(BACKENDS_AVAILABLE)}")
    smoothers = {"smoother", "hybrid"} & set(request.backends)
    if request.known_vehicle and smoothers and "filter" not in request.backends:
        name = "smoother" if "smoother" in smoothers else "hybrid"
        raise UsageError(
            f"--backend {name} needs an unknown vehicle: with --known-vehicle there is nothing to smooth"
        )
    if request.associations == "truth" and not smoothers:
        raise UsageError(
            "--associations truth applies to the smoothers: add --backend smoother, hybrid or both"
        )
    if request.robust is not None and ("smoother" not in request.backends or request.known_vehicle):
        raise UsageError(
            "--robust applies to the fixed-type smoother: add --backend smoother or both "
            "(and an unknown vehicle)"
        )
    if request.hypotheses != BEST:
        flag = f"--hypotheses {request.hypotheses}"
        if "smoother" not in request.backends:
            raise UsageError(f"{flag} chooses what the smoother refines: add --backend smoother or both")
        if request.known_vehicle:
            raise UsageError(
                f"{flag} needs an unknown vehicle: with --known-vehicle there is nothing to smooth"
            )
        if request.associations == "truth":
            raise UsageError(f"{flag} chooses among the filter's hypotheses: it needs --associations filter")
    if request.known_blockage and request.estimator is not None and request.estimator.known_los_blocked:
        raise UsageError(
            "--known-blockage: the estimator configuration given with --estimator has its own "
            f"known_los_blocked {[list(r) for r in request.estimator.known_los_blocked]}; use one of them"
        )
    check_out(request.out)  # before any work: a folder that cannot be published is refused now
    measurements = load_measurements(request, progress)
    if request.associations == "truth" and (measurements.truth is None or not labelled(measurements)):
        raise UsageError(
            "--associations truth needs the measurements' truth and a source label on every cluster"
        )
    estimates, metrics = [], []
    with staged(request.out) as folder:
        for likelihood, runs in zip(
            request.likelihoods, estimate_all(request, measurements, progress), strict=True
        ):
            for estimate in runs:
                name = result_name(estimate.backend, likelihood, estimate.rank or 1)
                write_result(estimate, folder / name)
                estimates.append(estimate)
                if estimate.truth is not None:
                    metrics.append(evaluate(estimate, str(request.out / name)))
        if metrics:
            write_metrics(metrics, folder / "metrics.json")
            draw(metrics, estimates, folder)
    return metrics


def estimate_all(
    request: RunRequest, measurements: Measurements, progress: bool = False
) -> list[list[Estimate]]:
    """The estimates of every requested likelihood variant (:func:`estimate_variant`), in the
    order of ``request.likelihoods``.

    With ``request.workers`` >= 2 and more than one variant, the variants run at the same time
    in up to ``workers`` forked processes (each variant's filter, smoothers and bounds in one
    process; the request and the measurements are inherited, the estimates come back as plain
    data); otherwise, or where processes cannot be forked, one after another in this process,
    each filter's ``request.islands`` islands then in up to ``workers`` processes (so that no
    more than ``workers`` processes compute at once; docs/particles.md §Islands).
    The filter runs with ``request.threads`` threads (docs/particles.md §Speed).  Each variant
    has its own seed stream, each island its own, and the threads do not change a number, so the
    estimates are the same whatever ``workers`` and ``threads``; only the times differ.
    """
    variants = request.likelihoods
    processes = min(request.workers, len(variants))
    if processes <= 1 or "fork" not in mp.get_all_start_methods():
        return [estimate_variant(request, measurements, v, progress, request.workers) for v in variants]
    particles = 1 if request.known_vehicle else request.particles
    check_memory(
        particles * processes, most_clusters(measurements), f"--particles with --workers {processes}"
    )
    pool = mp.get_context("fork").Pool(processes, initializer=_inherit, initargs=(request, measurements))
    try:  # a Ctrl-C (or an error) stops the children at once instead of waiting for them
        jobs = [
            pool.apply_async(_estimate_inherited, (v, progress and i == 0)) for i, v in enumerate(variants)
        ]
        return [job.get() for job in jobs]
    finally:
        pool.terminate()
        pool.join()


#: The request and measurements of :func:`estimate_all`'s worker processes, set in each worker by
#: :func:`_inherit` (a forked child's copy of its arguments: the request holds read-only mappings
#: that do not pickle).
_INHERITED: list[tuple[RunRequest, Measurements]] = []


def _inherit(request: RunRequest, measurements: Measurements) -> None:
    """A worker's start: its inputs, and SIGINT ignored (the parent handles a Ctrl-C and stops
    it; its own ``KeyboardInterrupt`` would print a traceback)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _INHERITED[:] = [(request, measurements)]


def _estimate_inherited(likelihood: str, progress: bool) -> list[Estimate]:
    request, measurements = _INHERITED[0]
    return estimate_variant(request, measurements, likelihood, progress)


def estimate_variant(
    request: RunRequest,
    measurements: Measurements,
    likelihood: str,
    progress: bool = False,
    processes: int = 1,
) -> list[Estimate]:
    """The estimates of one likelihood variant: the filter run (its islands in up to
    ``processes`` processes; when the filter is asked for), then the smoother's ranks and the
    hybrid smoother of its hypothesis (unless the vehicle is known)."""
    filtered = run_filter(request, measurements, likelihood, progress, processes)
    runs = []
    if "filter" in request.backends:
        runs.append(filtered)
    if "smoother" in request.backends and not request.known_vehicle:
        runs.extend(run_smoother(request, measurements, filtered))
    if "hybrid" in request.backends and not request.known_vehicle:
        runs.append(run_hybrid(request, measurements, filtered))
    return runs


def write_metrics(metrics: list[dict[str, Any]], path: Path) -> Path:
    return write_atomic(path, json.dumps({"results": metrics}, indent=1, allow_nan=False))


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
    if not all(e.known_vehicle for e in estimates):
        paths.append(plot_vehicle_errors(metrics, estimates, out / "vehicle-errors.png"))
        paths.append(plot_vehicle_mae(metrics, out / "vehicle-mae.png"))
    return paths


def summary(metrics: list[dict[str, Any]]) -> str:
    return table_text([summary_row(m) for m in metrics])
