"""``slam5g calibrate``: a likelihood table fitted to labelled channel-estimator output
(docs/calibration.md §Runs; paper §V-B, Figs. 3-5, Table I).

A *run* is one seed of a scenario through a channel (``phy``, the physical layer; ``sionna``, the
same on ray-traced paths; or ``table``, the Table I generator: the round trip): the seed's true
trajectory and its steps, then ``positions`` random vehicle states in the trajectory's area
(numbered after the last step, so no LOS blockage applies), all on the simulator stream of the
seed.  Each run's records
(:mod:`slam5g.phy.statistics`) are written as JSON by a Dask worker, atomically, under
``WORK/trials/<run>/records.json`` with the run's identity (a hash of the scenario document,
channel, positions, seed and version): an interrupted calibration resumes, and a record of
another identity is redone, and said.  The fits (:mod:`slam5g.phy.fit`) pool the runs; their
intervals resample runs.
"""

from __future__ import annotations

import json
import math
import os
import re
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from threadpoolctl import threadpool_limits

from slam5g import __version__
from slam5g.model.documents import load_json, write_atomic
from slam5g.model.fields import FormatError, UsageError
from slam5g.model.likelihood import TABLE_I, LikelihoodModel
from slam5g.model.likelihood_file import FRAGMENT_SOURCES, LIKELIHOOD_FORMAT, Provenance
from slam5g.model.measurements import Step
from slam5g.model.scenario import Scenario, parse_scenario, scenario_to_dict
from slam5g.model.simulate import (
    SIMULATOR_STREAM,
    SimulatorParams,
    seed_stream,
    simulate_step,
    true_trajectory,
)
from slam5g.model.toml_writer import dumps
from slam5g.phy.fit import (
    FragmentFit,
    TypeFit,
    as_plain,
    bootstrap_intervals,
    fit_fragments,
    fit_type,
    fragment_quantities,
    type_quantities,
)
from slam5g.phy.labels import LabelParams
from slam5g.phy.statistics import TYPES, RunRecords, run_records
from slam5g.sweep import ERROR_FILE, TRIALS, content_identity, run_sweep

if TYPE_CHECKING:
    from slam5g.phy.clusters import ClusterParams
    from slam5g.phy.estimator import EspritParams
    from slam5g.phy.simulate import PhyStep

REPORT_FORMAT = "slam5g-calibration-report/1"
RECORDS = "records.json"
#: The layout of a run's records; a run recorded in another is recorded again.
RECORDS_FORMAT = 3
#: Types whose rows stay one-path whatever the sizes (a point scatterer's cluster is one path).
ONE_PATH = ("SP",)


@dataclass(frozen=True)
class CalibrationRun:
    """One seed of a calibration; ``scenario`` is the scenario's TOML document (plain data)."""

    scenario_name: str
    scenario: dict[str, Any]
    seed: int
    channel: str
    positions: int

    @property
    def name(self) -> str:
        safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", self.scenario_name)
        return f"{safe}-{self.channel}-p{self.positions}-seed{self.seed}"

    @property
    def identity(self) -> str:
        """SHA-256 of what the run's records depend on."""
        return content_identity(
            {
                "scenario": self.scenario,
                "channel": self.channel,
                "positions": self.positions,
                "seed": self.seed,
                "version": __version__,
                "records": RECORDS_FORMAT,
            }
        )

    def records_file(self, work: Path) -> Path:
        return work / TRIALS / self.name / RECORDS


def random_states(
    scenario: Scenario, trajectory: np.ndarray, count: int, rng: np.random.Generator
) -> np.ndarray:
    """``count`` vehicle states (7,) uniform in the trajectory's x-y bounding box at its height,
    with a uniform heading and the initial speed, turn rate and clock bias."""
    if count == 0:
        return np.zeros((0, 7))
    low, high = trajectory[:, 0:2].min(axis=0), trajectory[:, 0:2].max(axis=0)
    states = np.repeat(np.asarray(scenario.vehicle.initial_state, dtype=float)[None], count, axis=0)
    states[:, 0:2] = rng.uniform(low, high, size=(count, 2))
    states[:, 2] = trajectory[0, 2]
    states[:, 3] = rng.uniform(-math.pi, math.pi, count)
    return states


def labelled_steps(
    scenario: Scenario,
    channel: str,
    seed: int,
    positions: int,
    on_step: Callable[[PhyStep, np.ndarray], None] | None = None,
    estimation: EspritParams | None = None,
    clustering: ClusterParams | None = None,
) -> list[tuple[Step, np.ndarray]]:
    """The run's labelled steps with their true states (module docstring): for the ``phy``
    (``sionna``) channel the same steps ``slam5g simulate --channel phy`` (``sionna``) makes of
    the seed, for ``table`` those of the Table I generator.  ``on_step`` sees every
    physical-layer step with its true state (a diagnostic, e.g.
    :func:`~slam5g.phy.breakdown.surface_breakdown`); ``estimation`` and ``clustering`` change
    the physical layer's estimator and grouping (experiments; ``None``: the defaults)."""
    rng = seed_stream(seed, SIMULATOR_STREAM)
    trajectory = true_trajectory(scenario, rng)
    if channel in ("phy", "sionna"):
        from slam5g.phy.config import phy_config
        from slam5g.phy.simulate import phy_step

        phy = phy_config(scenario)
        purity = LabelParams().min_purity
        options: dict[str, Any] = {"estimation": estimation, "clustering": clustering}
        if channel == "sionna":
            from slam5g.phy.raytrace import raytrace_config, raytrace_source

            scenario, options["paths_of"] = raytrace_source(scenario, phy, raytrace_config(scenario))

        def make(k: int, state: np.ndarray) -> tuple[Step, np.ndarray, tuple[bool, ...]]:
            done = phy_step(scenario, phy, k, state, rng, **options)
            if on_step is not None:
                on_step(done, state)
            return done.step(), state, tuple(p >= purity for p in done.purity)
    elif channel == "table":
        params = SimulatorParams()

        def make(k: int, state: np.ndarray) -> tuple[Step, np.ndarray, tuple[bool, ...]]:
            step = simulate_step(k, state, scenario, rng, params)
            return step, state, (True,) * len(step.clusters)
    else:
        raise UsageError(f"--channel: found {channel!r}, expected phy, sionna or table")
    out = []
    with threadpool_limits(limits=1, user_api="blas"):  # see slam5g.phy.simulate
        for k, state in enumerate(trajectory, start=1):
            out.append(make(k, state))
        extra = random_states(scenario, trajectory, positions, rng)
        for i, state in enumerate(extra):
            out.append(make(scenario.steps + i + 1, state))
    return out


def run_calibration(run: CalibrationRun, work: str) -> dict[str, Any]:
    """Run one seed in a worker and write its records; never raises (an error is recorded in
    the run's folder and returned)."""
    path = run.records_file(Path(work))
    path.parent.mkdir(parents=True, exist_ok=True)
    error = path.parent / ERROR_FILE
    try:
        scenario = parse_scenario(run.scenario, f"{run.scenario_name}.toml")
        records = run_records(scenario, labelled_steps(scenario, run.channel, run.seed, run.positions))
        doc = {"identity": run.identity, "run": run.name, "records": records.to_dict()}
        write_atomic(path, json.dumps(doc, allow_nan=False))
        error.unlink(missing_ok=True)
        return {"trial": run.name, "ok": True}
    except Exception as e:  # a failing run is recorded, and the others go on
        write_atomic(error, traceback.format_exc())
        return {"trial": run.name, "ok": False, "error": f"{type(e).__name__}: {e}"}


def read_records(run: CalibrationRun, work: Path) -> RunRecords | None:
    """The run's records, or None when missing, unreadable or of another identity."""
    path = run.records_file(work)
    if not path.exists():
        return None
    try:
        doc = load_json(path)
        if doc.get("identity") != run.identity:
            return None
        return RunRecords.from_dict(doc["records"])
    except (FormatError, KeyError, TypeError, ValueError):
        return None


def records_finished(run: CalibrationRun, work: Path) -> bool:
    """Whether the run's records are there and of this run (a stale or corrupt file is removed)."""
    if read_records(run, work) is not None:
        return True
    run.records_file(work).unlink(missing_ok=True)
    return False


@dataclass(frozen=True, eq=False)
class Calibration:
    """The fitted table and everything the report holds."""

    model: LikelihoodModel
    fits: dict[str, TypeFit]
    intervals: dict[str, dict[str, tuple[float, float]]]
    runs: int
    steps: int
    clutter_rate: float
    split_rate: float
    fragments: FragmentFit


def calibrate(
    runs: Sequence[RunRecords],
    resamples: int,
    rng: np.random.Generator,
    types: Sequence[str],
    estimate: str = "moments",
) -> Calibration:
    """Fit every type of ``types`` to the pooled runs, with bootstrap intervals over runs; the
    rows' Gaussians by ``estimate`` (:meth:`~slam5g.phy.fit.TypeFit.row`)."""
    pooled = RunRecords.concatenate(runs)
    fits = {}
    for kind in types:
        records = pooled.types[kind]
        if len(records.size) < 2:
            raise UsageError(
                f"calibrate: {len(records.size)} clusters of type {kind} in {len(runs)} runs, expected at "
                "least 2 (more seeds, or --positions)"
            )
        try:
            fits[kind] = fit_type(records)
        except ValueError as e:  # a fit that refuses its records
            raise UsageError(f"calibrate: type {kind}: {e} (more seeds, or --positions)") from None
    rows = {k: f.row(one_path=k in ONE_PATH, estimate=estimate) for k, f in fits.items()}
    # the surface types whose rows have a d̂ law may have fragments of their own
    sources = [k for k, row in rows.items() if k in FRAGMENT_SOURCES and row.multipath]

    def quantities(sample: RunRecords) -> dict[str, float]:
        out = {}
        for k in types:
            for name, v in type_quantities(fit_type(sample.types[k]), estimate).items():
                out[f"{k}.{name}"] = v
        out["clutter_rate"] = sample.clutter / sample.steps
        for name, v in fragment_quantities(
            fit_fragments(sample.fragments, sample.steps, {k: sample.types[k] for k in sources})
        ).items():
            out[f"fragments.{name}"] = v
        return out

    flat = bootstrap_intervals(runs, quantities, resamples, rng)
    intervals: dict[str, dict[str, tuple[float, float]]] = {}
    for key, interval in flat.items():
        kind, _, name = key.partition(".")
        intervals.setdefault(kind if name else "scene", {})[name or kind] = interval
    fragments = fit_fragments(pooled.fragments, pooled.steps, {k: pooled.types[k] for k in sources})
    return Calibration(
        model=TABLE_I.with_rows(rows).with_fragments(fragments.model),
        fits=fits,
        intervals=intervals,
        runs=len(runs),
        steps=pooled.steps,
        clutter_rate=pooled.clutter / pooled.steps,
        split_rate=pooled.splits / pooled.steps,
        fragments=fragments,
    )


def report_document(
    result: Calibration, provenance: Provenance, source: dict[str, Any], scenario: Scenario
) -> dict[str, Any]:
    """The calibration report: counts, fits with intervals, Table I beside them, and what made
    the clusters (``source``: the radio record ``phy``, None for the table channel, and for the
    physical layer the estimator's options ``estimator``)."""
    types = {}
    for kind, fit in result.fits.items():
        types[kind] = {
            "clusters": fit.size.count,
            "merged": fit.merged,
            "visible": fit.visible,
            "detection": fit.detection,
            "size": as_plain(fit.size),
            "first_path": as_plain(fit.first),
            "diffuse": as_plain(fit.diffuse),
            "excess": as_plain(fit.excess),
            "intervals": as_plain(result.intervals.get(kind, {})),
            "row": result.model[kind].to_table(),
            "table_i": TABLE_I[kind].to_table() if kind in TABLE_I.rows else None,
        }
    return as_plain(
        {
            "format": REPORT_FORMAT,
            "calibration": provenance.to_table(),
            "runs": result.runs,
            "steps": result.steps,
            "clutter_rate": result.clutter_rate,
            "clutter_rate_interval": result.intervals.get("scene", {}).get("clutter_rate"),
            "split_rate": result.split_rate,
            "fragments": {
                **as_plain(result.fragments),
                "intervals": as_plain(result.intervals.get("fragments", {})),
                "row": result.model.fragments.to_table(),
            },
            "types": types,
            **source,
            "surfaces": scenario_to_dict(scenario).get("surfaces", []),
        }
    )


def table_document(result: Calibration, provenance: Provenance) -> dict[str, Any]:
    """The ``slam5g-likelihood/1`` document of the fitted rows and their provenance."""
    return {
        "format": LIKELIHOOD_FORMAT,
        "likelihood": {
            **{k: result.model[k].to_table() for k in result.fits},
            **({"fragments": result.model.fragments.to_table()} if result.fragments.count else {}),
        },
        "calibration": provenance.to_table(),
    }


def write_calibration(
    result: Calibration,
    provenance: Provenance,
    source: dict[str, Any],
    scenario: Scenario,
    table_path: Path,
    report_path: Path,
) -> None:
    """Write the table (TOML) and the report (JSON), each atomically."""
    header = (
        f"# Calibrated by slam5g {__version__} on {result.runs} runs of scenario {scenario.name!r} "
        f"({provenance.channel} channel, seeds {provenance.seeds}); report: {provenance.report}\n"
    )
    write_atomic(table_path, header + dumps(table_document(result, provenance)))
    write_atomic(
        report_path,
        json.dumps(report_document(result, provenance, source, scenario), indent=1, allow_nan=False),
    )


def scenario_types(scenario: Scenario) -> tuple[str, ...]:
    """The types a scenario's clusters can have: the BS and those of its landmarks."""
    present = {kind for kind, _ in scenario.landmarks()}
    return ("BS", *(t for t in TYPES[1:] if t in present))


@dataclass(frozen=True)
class CalibrationRequest:
    """What ``slam5g calibrate`` was asked to do."""

    scenario_name: str
    scenario: Scenario
    seeds: range
    channel: str
    positions: int
    table: Path
    report: Path
    work: Path
    workers: int = 2
    scheduler: str | None = None
    resamples: int = 200
    estimate: str = "moments"


def run_calibrate(
    request: CalibrationRequest, progress: bool = False
) -> tuple[Calibration | None, dict[str, Any]]:
    """Run the missing runs on Dask, then fit and write the table and the report.

    Returns the calibration (None when a run failed: nothing is written then) and the sweep's
    summary, with ``stale``: runs whose records were of another identity and were redone."""
    if len(request.seeds) < 2:
        raise UsageError(
            f"--seeds: {len(request.seeds)} seed, expected at least 2 (intervals resample seeds)"
        )
    doc = scenario_to_dict(request.scenario)
    types = scenario_types(request.scenario)
    if request.channel == "sionna":  # the workers parse the document: the scene by its full path
        from slam5g.phy.raytrace import raytrace_config, raytraced_scenario

        config = raytrace_config(request.scenario)
        if config.scene is not None:
            doc["raytrace"] = {**doc["raytrace"], "scene": os.path.abspath(config.scene)}
            types = scenario_types(raytraced_scenario(request.scenario, config)[0])
    runs = [
        CalibrationRun(request.scenario_name, doc, seed, request.channel, request.positions)
        for seed in request.seeds
    ]
    stale = sum(
        1 for r in runs if r.records_file(request.work).exists() and read_records(r, request.work) is None
    )
    summary = run_sweep(
        runs,
        request.work,
        request.workers,
        request.scheduler,
        progress=progress,
        trial_function=run_calibration,
        finished=records_finished,
    )
    summary["stale"] = stale
    if summary["failed"]:
        return None, summary
    records = [read_records(r, request.work) for r in runs]
    missing = [r.name for r, rec in zip(runs, records, strict=True) if rec is None]
    if missing:
        raise RuntimeError(f"calibrate: records of {', '.join(missing)} are missing after the runs")
    source: dict[str, Any] = {"phy": None}
    fingerprint = None
    if request.channel in ("phy", "sionna"):
        from slam5g.phy.config import phy_config, phy_fingerprint, phy_record
        from slam5g.phy.simulate import estimator_record

        config, estimator = phy_config(request.scenario), estimator_record()
        source = {"phy": phy_record(config), "estimator": estimator}
        fingerprint = phy_fingerprint(config, estimator)
    provenance = Provenance(
        scenario=request.scenario.name,
        channel=request.channel,
        seeds=f"{request.seeds.start}:{request.seeds.stop}",
        positions=request.positions,
        phy=fingerprint,
        report=request.report.name,
        version=__version__,
        estimate=request.estimate,
    )
    rng = np.random.default_rng(np.random.SeedSequence(request.seeds.start, spawn_key=(0xCA11,)))
    result = calibrate(
        [r for r in records if r is not None],
        request.resamples,
        rng,
        types,
        request.estimate,
    )
    write_calibration(result, provenance, source, request.scenario, request.table, request.report)
    return result, summary


def summary_table(result: Calibration) -> str:
    """The fitted rows beside Table I, one line per type and field, with the intervals."""
    lines = [f"{'type':4} {'field':22} {'calibrated':>11} {'95 % interval':>24} {'Table I':>9}"]
    names = ("toa", "aoa_az", "aoa_el", "aod_az", "aod_el")
    for kind, fit in result.fits.items():
        row = result.model[kind]
        paper = TABLE_I.rows.get(kind)
        ci = result.intervals.get(kind, {})
        fields: list[tuple[str, float, float | None]] = [
            ("min_paths", row.min_paths, paper.min_paths if paper else None),
            ("geometric_p", row.geometric_p, paper.geometric_p if paper else None),
            ("detection", fit.detection, None),
        ]
        fields += [
            (f"first_path_bias.{n}", row.first_path_bias[i], paper.first_path_bias[i] if paper else None)
            for i, n in enumerate(names)
        ]
        fields += [
            (f"first_path_std.{n}", row.first_path_std[i], paper.first_path_std[i] if paper else None)
            for i, n in enumerate(names)
        ]
        if row.diffuse_mean is not None:
            fields += [
                ("diffuse_mean", row.diffuse_mean, paper.diffuse_mean if paper else None),
                ("diffuse_std", row.diffuse_std, paper.diffuse_std if paper else None),
            ]
        if row.excess_delay_mean is not None:
            fields += [("excess_delay_mean", row.excess_delay_mean, None)]
        for name, value, reference in fields:
            lo, hi = ci.get(name, (math.nan, math.nan))
            ref = "-" if reference is None else f"{reference:.4g}"
            lines.append(f"{kind:4} {name:22} {value:11.4g} {f'[{lo:.4g}, {hi:.4g}]':>24} {ref:>9}")
    merged = ", ".join(f"{k} {f.merged}" for k, f in result.fits.items())
    lines.append(
        f"clutter clusters per step {result.clutter_rate:.3g}, splits per step {result.split_rate:.3g}, "
        f"merged clusters (not fitted): {merged}"
    )
    f, (lo, hi) = result.fragments, result.intervals.get("fragments", {}).get("rate", (math.nan, math.nan))
    if f.toa_range is None:
        lines.append("fragments (false clusters of >= 2 paths): none")
    else:
        lines.append(
            f"fragments (false clusters of >= 2 paths) per step {f.rate:.3g} [{lo:.3g}, {hi:.3g}]: "
            f"|Z| - 2 ~ Geo({f.geometric_p:.3g}), excess delay mean {f.excess_delay_mean:.3g} m, "
            f"first TOA in [{f.toa_range[0]:.4g}, {f.toa_range[1]:.4g}] m"
        )
    ci = result.intervals.get("fragments", {})
    for kind, rate in f.landmark_rate:
        lo, hi = ci.get(f"landmark_rate.{kind}", (math.nan, math.nan))
        lines.append(f"fragments of a {kind} landmark per visible step {rate:.3g} [{lo:.3g}, {hi:.3g}]")
    return "\n".join(lines)
