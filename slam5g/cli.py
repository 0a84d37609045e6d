"""The ``slam5g`` command line (docs/files.md §Commands).

Errors in files end in one line on stderr (file, place, the value found, what was expected) and
exit status 1, bad arguments in one line and status 2; anything else (a numerical failure, a
GTSAM error, a bug) is an internal error, status 3, with a hint to set ``SLAM5G_DEBUG=1``, which
shows the traceback instead; Ctrl-C ends with one line and status 130.
"""

from __future__ import annotations

import _thread
import argparse
import math
import os
import signal
import sys
import threading
import warnings
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from types import FrameType
from typing import Any, NoReturn, TextIO

from slam5g import __version__
from slam5g.catalog import checked, load_likelihood_table, load_scenario, shipped_names
from slam5g.entry import EXIT_INTERRUPTED
from slam5g.frontend.parallel import default_cores
from slam5g.frontend.pmbm import FilterError
from slam5g.model.documents import load_document
from slam5g.model.estimator import ESTIMATOR_FORMAT, parse_estimator
from slam5g.model.fields import FormatError, Place, UsageError, text
from slam5g.model.likelihood_file import LIKELIHOOD_FORMAT, parse_likelihood_file
from slam5g.model.measurements import (
    MEASUREMENTS_FORMAT,
    Measurements,
    parse_measurements,
    parse_source,
    write_measurements,
)
from slam5g.model.scenario import SCENARIO_FORMAT, parse_scenario

EXIT_FILE_ERROR = 1
EXIT_USAGE = 2
EXIT_INTERNAL = 3


def _non_negative(value: str) -> int:
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"found {value!r}, expected a whole number") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"found {n}, expected a non-negative whole number")
    return n


def _positive(value: str) -> int:
    n = _non_negative(value)
    if n == 0:
        raise argparse.ArgumentTypeError("found 0, expected a positive whole number")
    return n


def _robust(value: str) -> tuple[str, float]:
    from slam5g.factors.kernels import parse_robust  # the factors package imports GTSAM

    try:
        return parse_robust(value)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _seconds(value: str) -> float:
    try:
        s = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"found {value!r}, expected a number of seconds") from None
    if not math.isfinite(s) or s <= 0:
        raise argparse.ArgumentTypeError(f"found {value!r}, expected a finite number of seconds > 0")
    return s


def _source_counts(m: Measurements) -> str:
    counts: Counter[str] = Counter()
    for step in m.steps:
        for cluster in step.clusters:
            counts[parse_source(cluster.source)[0] if cluster.source else "unlabelled"] += 1
    order = ["BS", "SM", "MR", "VR", "SP", "clutter", "unlabelled"]
    return ", ".join(f"{counts[k]} {k}" for k in order if counts[k])


def cmd_simulate(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if not out.name or out.is_dir():
        raise UsageError(f"--out: found {args.out!r}, expected the name of a measurement file to write")
    scenario = load_scenario(args.scenario)
    if args.steps is not None:
        scenario = scenario.truncated(args.steps)
    from slam5g.pipeline import simulate_measurements

    if args.plot and not 1 <= args.plot_step <= scenario.steps:
        raise UsageError(f"--plot-step is {args.plot_step}, expected 1..{scenario.steps}")
    m, kept = simulate_measurements(
        scenario, args.seed, args.channel, progress=sys.stderr.isatty(), keep_step=args.plot_step
    )
    write_measurements(m, args.out)
    n_clusters = sum(len(s.clusters) for s in m.steps)
    print(
        f"{args.out}: {len(m.steps)} steps of scenario {scenario.name!r}, seed {args.seed}, "
        f"{n_clusters} clusters ({_source_counts(m)})"
    )
    if args.plot:
        from slam5g.plots import plot_scenario

        picture = plot_scenario(scenario, m, args.plot_step, args.plot)
        print(f"{picture}: scenario picture, step {args.plot_step}")
        if kept is not None:
            from slam5g.phy.config import phy_config
            from slam5g.plots import plot_phy_step

            power = Path(args.plot).with_name(Path(args.plot).stem + "-phy.png")
            plot_phy_step(kept, phy_config(scenario), power)
            print(f"{power}: delay-angle power of step {args.plot_step}, estimated paths by cluster")
    return 0


def _choice(value: str, choices: tuple[str, ...], flag: str) -> tuple[str, ...]:
    if value == "both":
        return choices
    if value not in choices:
        raise UsageError(f"{flag}: found {value!r}, expected one of {', '.join((*choices, 'both'))}")
    return (value,)


def cmd_run(args: argparse.Namespace) -> int:
    from slam5g.frontend.hypotheses import Selection
    from slam5g.model.estimator import read_estimator
    from slam5g.pipeline import BACKENDS_AVAILABLE, BACKENDS_DEFAULT, RunRequest, run, summary

    table = args.likelihood_table  # "" is a name to refuse, not "no table"
    if args.islands > args.particles:
        raise UsageError(f"--islands: found {args.islands}, expected at most --particles ({args.particles})")

    request = RunRequest(
        scenario=load_scenario(args.scenario),
        scenario_label=args.scenario,
        out=Path(args.out),
        backends={"both": BACKENDS_AVAILABLE, None: BACKENDS_DEFAULT}.get(args.backend, (args.backend,)),
        likelihoods=_choice(args.likelihood, ("all-paths", "specular"), "--likelihood"),
        measurements=Path(args.measurements) if args.measurements is not None else None,
        particles=args.particles,
        known_vehicle=args.known_vehicle,
        associations=args.associations,
        hypotheses=Selection.parse(args.hypotheses),
        steps=args.steps,
        seed=args.seed,
        estimator=read_estimator(args.estimator) if args.estimator is not None else None,
        known_blockage=args.known_blockage,
        channel=args.channel,
        likelihood_table=None if table is None else load_likelihood_table(table),
        outliers=args.outliers,
        max_leaves=args.max_leaves,
        robust=args.robust,
        workers=args.workers,
        islands=args.islands,
    )
    metrics = run(request, progress=sys.stderr.isatty())
    print(f"{args.out}: results of scenario {request.scenario.name!r}, seed {args.seed}")
    if metrics:
        print(summary(metrics))
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from slam5g.metrics import evaluate
    from slam5g.pipeline import summary, write_metrics
    from slam5g.results import read_result

    metrics = [evaluate(read_result(path), path) for path in args.results]
    write_metrics(metrics, Path(args.out))
    print(f"{args.out}: metrics of {len(metrics)} result(s)")
    print(summary(metrics))
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from slam5g.metrics import compare_rows, evaluate, table_text
    from slam5g.model.documents import write_atomic
    from slam5g.pipeline import write_metrics
    from slam5g.plots import plot_final_errors, plot_gospa_overall, plot_gospa_per_type, plot_vehicle_errors
    from slam5g.publish import check_out, staged
    from slam5g.results import read_result

    out = check_out(Path(args.out))
    inside = [p for p in args.results if Path(p).resolve().parent == out.resolve()]
    if inside:
        raise UsageError(
            f"--out: {out} holds the compared result {inside[0]}; write the comparison to another folder"
        )
    estimates = [read_result(path) for path in args.results]
    metrics = [evaluate(e, path) for e, path in zip(estimates, args.results, strict=True)]
    table = table_text(compare_rows(metrics))
    with staged(out) as folder:
        write_metrics(metrics, folder / "metrics.json")
        write_atomic(folder / "compare.md", f"# Comparison of {len(metrics)} results\n\n{table}\n")
        plot_gospa_per_type(metrics, folder / "gospa-per-type.png")
        plot_gospa_overall(metrics, folder / "gospa-overall.png")
        if any(not e.known_vehicle for e in estimates):
            plot_vehicle_errors(metrics, estimates, folder / "errors.png")
            plot_final_errors(estimates, folder / "final-errors.png")
    print(f"{out}: comparison of {len(metrics)} results")
    print(table)
    return 0


def _list(value: str, choices: tuple[str, ...], flag: str) -> tuple[str, ...]:
    items = tuple(v.strip() for v in value.split(",") if v.strip())
    if not items:  # an empty selection would run nothing and report success
        raise UsageError(f"{flag}: found {value!r}, expected a comma-separated list of {', '.join(choices)}")
    for v in items:
        if v not in choices:
            raise UsageError(f"{flag}: found {v!r}, expected a comma-separated list of {', '.join(choices)}")
    return items


def cmd_sweep(args: argparse.Namespace) -> int:
    from slam5g.sweep import make_trials, notes, parse_seeds, run_sweep

    scenario = load_scenario(args.scenario)
    particles = []
    for item in args.particles.split(","):
        if not item.strip().isdigit() or int(item) < 1:
            raise UsageError(f"--particles: found {item!r}, expected comma-separated positive whole numbers")
        particles.append(int(item))
    if args.steps is not None:
        scenario.truncated(args.steps)  # validates --steps
    trials = make_trials(
        Path(args.scenario).stem if args.scenario.endswith(".toml") else args.scenario,
        scenario,
        parse_seeds(args.seeds),
        _list(args.likelihood, ("all-paths", "specular"), "--likelihood"),
        particles,
        _list(args.backend, ("filter", "smoother", "hybrid"), "--backend"),
        args.known_vehicle,
        args.steps,
        args.channel,
        args.likelihood_table,
        args.robust,
    )
    out = Path(args.out)
    try:
        summary = run_sweep(
            trials,
            out,
            args.workers,
            args.scheduler,
            progress=sys.stderr.isatty(),
            trial_timeout=args.trial_timeout,
        )
    except KeyboardInterrupt:
        print(
            f"slam5g sweep: interrupted; finished trials are kept in {out}, rerun to continue",
            file=sys.stderr,
        )
        return 130
    for line in notes(summary):
        print(f"slam5g sweep: {line}")
    print(
        f"{out}: {summary['trials']} trials, {summary['done']} run, {summary['skipped']} already finished, "
        f"{len(summary['failed'])} failed"
        + (f", {len(summary['locked'])} left to another sweep" if summary["locked"] else "")
    )
    for failure in summary["failed"]:
        print(f"  failed: {failure['trial']}: {failure['error']}", file=sys.stderr)
    return 1 if summary["failed"] else 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    from slam5g.calibrate import CalibrationRequest, run_calibrate, summary_table
    from slam5g.sweep import parse_seeds

    table = Path(args.out)
    if table.suffix != ".toml" or not table.stem:
        raise UsageError(f"--out: found {args.out!r}, expected a TOML file name (TABLE.toml)")
    request = CalibrationRequest(
        scenario_name=Path(args.scenario).stem if args.scenario.endswith(".toml") else args.scenario,
        scenario=load_scenario(args.scenario),
        seeds=parse_seeds(args.seeds),
        channel=args.channel,
        positions=args.positions,
        table=table,
        report=Path(args.report) if args.report else table.with_name("calibration-report.json"),
        work=Path(args.work) if args.work else table.with_name(f"{table.stem}-runs"),
        workers=args.workers,
        scheduler=args.scheduler,
        resamples=args.resamples,
        estimate=args.estimate,
    )
    table.parent.mkdir(parents=True, exist_ok=True)
    try:
        result, summary = run_calibrate(request, progress=sys.stderr.isatty())
    except KeyboardInterrupt:
        print(
            f"slam5g calibrate: interrupted; finished runs are kept in {request.work}, rerun to continue",
            file=sys.stderr,
        )
        return 130
    stale = f", {summary['stale']} redone (their records were of another scenario or version)"
    print(
        f"{request.work}: {summary['trials']} runs, {summary['done']} run, {summary['skipped']} already "
        f"finished{stale if summary['stale'] else ''}, {len(summary['failed'])} failed"
    )
    for failure in summary["failed"]:
        print(f"  failed: {failure['trial']}: {failure['error']}", file=sys.stderr)
    if result is None:
        print("slam5g calibrate: no table written (a run failed)", file=sys.stderr)
        return 1
    print(f"{table}: {request.channel} channel, {result.runs} runs, {result.steps} steps")
    print(f"{request.report}: the fits with their intervals")
    print(summary_table(result))
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from slam5g.report import report

    table = report(Path(args.dir))
    print(f"{args.dir}/report.md")
    print(table)
    return 0


def describe_file(path: str) -> str:
    """Validate one scenario, likelihood or measurement file and describe it in one line."""
    data = load_document(path)
    top = Place(path)
    if not isinstance(data, dict) or "format" not in data:
        top.at("format").fail(data.get("format") if isinstance(data, dict) else data, "a format field")
    from slam5g.results import RESULT_FORMAT, parse_result

    kind = text(
        data["format"],
        top.at("format"),
        (SCENARIO_FORMAT, LIKELIHOOD_FORMAT, MEASUREMENTS_FORMAT, RESULT_FORMAT, ESTIMATOR_FORMAT),
    )
    if kind == SCENARIO_FORMAT:
        s = checked(parse_scenario(data, path), path)
        return (
            f"{path}: valid {kind} {s.name!r}: {s.steps} steps, {len(s.surfaces)} surfaces, "
            f"{len(s.scatterers)} scatterers"
        )
    if kind == ESTIMATOR_FORMAT:
        e = parse_estimator(data, path)
        return f"{path}: valid {kind}: types {', '.join(e.types)}, p_D {e.detection_probability:g}"
    if kind == LIKELIHOOD_FORMAT:
        model, made = parse_likelihood_file(data, path)
        origin = ""
        if made is not None:
            radio = f", radio {made.phy}" if made.phy else ""
            origin = f", calibrated on {made.scenario!r} ({made.channel} channel{radio}, seeds {made.seeds})"
        fragments = f", fragments {model.fragments.rate:g} a step" if model.fragments.rate > 0 else ""
        return f"{path}: valid {kind}: rows {', '.join(model.rows)}{fragments}{origin}"
    if kind == RESULT_FORMAT:
        r = parse_result(data, path)
        return f"{path}: valid {kind}: {r.backend}, {r.likelihood}, {len(r.steps)} steps"
    m = parse_measurements(data, path)
    truth = "with truth" if m.truth is not None else "without truth"
    clusters = sum(len(s.clusters) for s in m.steps)
    from slam5g.pipeline import measurement_radio

    radio = measurement_radio(m, path, None)
    made = f", from radio {radio[4:]} (physical layer)" if radio and radio.startswith("phy:") else ""
    return f"{path}: valid {kind}: {len(m.steps)} steps, {clusters} clusters, {truth}{made}"


def cmd_check(args: argparse.Namespace) -> int:
    status = 0
    for path in args.files:
        try:
            print(describe_file(path))
        except FormatError as e:
            print(f"slam5g check: {e}", file=sys.stderr)
            status = EXIT_FILE_ERROR
    return status


def _add_robust_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--robust",
        type=_robust,
        metavar="KERNEL[:K]",
        help="fixed-type smoother: a robust kernel (huber, cauchy or tukey; K in standard deviations, "
        "default the 95 %% efficiency constant) on its measurement factors, one per diffuse path "
        "(default: Gaussian factors)",
    )


def _add_channel_option(parser: argparse.ArgumentParser) -> None:
    """``--channel``: what makes the simulated measurements."""
    parser.add_argument(
        "--channel",
        default="table",
        choices=("table", "phy", "sionna"),
        help="table: clusters drawn from the likelihood table (default); phy: the physical layer's "
        "signal and channel-parameter estimator; sionna: the same on Sionna RT's ray-traced paths "
        "(the raytrace extra)",
    )


def _add_dask_options(parser: argparse.ArgumentParser) -> None:
    """Where the trials run: a local cluster of W workers, or a running scheduler."""
    parser.add_argument("--workers", type=_positive, default=2, help="local cluster workers (default 2)")
    parser.add_argument(
        "--scheduler", metavar="ADDRESS", help="a running Dask scheduler, e.g. tcp://host:8786"
    )


class _Parser(argparse.ArgumentParser):
    """argparse with its errors in one line, like every other error of the command."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="slam5g",
        description="5G mmWave SLAM exploiting diffuse multipath: simulate, estimate and compare.",
    )
    parser.add_argument("--version", action="version", version=f"slam5g {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    scenario_help = f"a scenario TOML file or a shipped name ({', '.join(shipped_names())}); default: paper"

    sim = sub.add_parser("simulate", help="write a measurement file (and a picture of the scenario)")
    sim.add_argument("scenario", nargs="?", default="paper", metavar="SCENARIO", help=scenario_help)
    sim.add_argument("--seed", type=_non_negative, default=0, help="random seed (default 0)")
    sim.add_argument("--steps", type=_positive, help="truncate the scenario to its first K steps")
    sim.add_argument("--out", required=True, help="measurement JSON file to write")
    _add_channel_option(sim)
    sim.add_argument("--plot", metavar="PNG", help="also draw the scenario and one step's paths")
    sim.add_argument(
        "--plot-step", type=_positive, default=1, metavar="K", help="step drawn by --plot (default 1)"
    )
    sim.set_defaults(run=cmd_simulate)

    run = sub.add_parser(
        "run", help="estimate: simulate (or read) measurements, run the estimators, score them"
    )
    run.add_argument("scenario", nargs="?", default="paper", metavar="SCENARIO", help=scenario_help)
    run.add_argument("--measurements", metavar="F", help="read measurements instead of simulating them")
    run.add_argument(
        "--backend",
        default=None,
        choices=("filter", "smoother", "hybrid", "both"),
        help="estimator backend: the filter, the fixed-type smoother, the hybrid smoother "
        "(result-smoother-hybrid-<likelihood>.json) or both (all three); default: the filter and "
        "the fixed-type smoother",
    )
    run.add_argument(
        "--outliers",
        action="store_true",
        help="hybrid smoother: give every cluster that could be clutter an outlier mode",
    )
    run.add_argument(
        "--max-leaves",
        type=_positive,
        metavar="N",
        help="hybrid smoother: prune the discrete posterior to N leaves (default: exact)",
    )
    _add_robust_option(run)
    run.add_argument("--likelihood", default="both", help="all-paths, specular or both (default both)")
    run.add_argument(
        "--particles", type=_positive, default=2000, help="particles of the SLAM filter (default 2000)"
    )
    run.add_argument(
        "--known-vehicle", action="store_true", help="use the true vehicle states (mapping only)"
    )
    run.add_argument(
        "--associations",
        default="filter",
        choices=("filter", "truth"),
        help="the smoother's associations: the filter's hypothesis or the source labels",
    )
    run.add_argument(
        "--hypotheses",
        default="1",
        metavar="N|particles",
        help="hypotheses the smoother refines, each reported: the N heaviest distinct (particle, "
        "global hypothesis) pairs, or 'particles' for every particle's best (default 1); rank r >= 2 "
        "is written to result-smoother-<likelihood>-rank<r>.json, its online block following its "
        "own associations (chosen with all the data)",
    )
    run.add_argument(
        "--estimator",
        metavar="F",
        help="a slam5g-estimator/1 file: what the estimators assume, instead of the scenario's [estimator]",
    )
    run.add_argument(
        "--known-blockage",
        action="store_true",
        help="tell the filter the scenario's LOS-blockage schedule (an oracle; by default it is not told)",
    )
    _add_channel_option(run)
    run.add_argument(
        "--likelihood-table",
        metavar="F",
        help="a slam5g-likelihood/1 file or a shipped table's name (paper): the estimators' likelihood "
        "(rows it does not give: Table I)",
    )
    run.add_argument("--steps", type=_positive, help="truncate to the first K steps")
    run.add_argument("--seed", type=_non_negative, default=0, help="random seed (default 0)")
    run.add_argument(
        "--workers",
        type=_positive,
        default=default_cores(),
        help="processes: the likelihoods run at the same time, one per process; the results do not "
        f"depend on it (default {default_cores()}: this machine's cores, at most 2)",
    )
    run.add_argument(
        "--islands",
        type=_positive,
        default=1,
        help="the particle filter as W independent islands pooled by their evidence, in up to "
        "--workers processes when one likelihood runs (default 1: one filter)",
    )
    run.add_argument("--out", default="slam5g-out", help="output folder (default slam5g-out)")
    run.set_defaults(run=cmd_run)

    ev = sub.add_parser("evaluate", help="metrics of result files")
    ev.add_argument("results", nargs="+", metavar="RESULT")
    ev.add_argument("--out", default="metrics.json", help="metrics JSON to write (default metrics.json)")
    ev.set_defaults(run=cmd_evaluate)

    cmp = sub.add_parser("compare", help="side-by-side table and plots of result files")
    cmp.add_argument("results", nargs="+", metavar="RESULT")
    cmp.add_argument("--out", required=True, help="output folder")
    cmp.set_defaults(run=cmd_compare)

    sw = sub.add_parser("sweep", help="Monte-Carlo trials on Dask, resumable")
    sw.add_argument("scenario", nargs="?", default="paper", metavar="SCENARIO", help=scenario_help)
    sw.add_argument("--seeds", required=True, help="seeds A:B (half-open) or one seed")
    sw.add_argument("--likelihood", default="all-paths,specular", help="comma-separated (default both)")
    sw.add_argument(
        "--backend",
        default="filter,smoother",
        help="comma-separated filter, smoother, hybrid (default filter,smoother)",
    )
    sw.add_argument("--particles", default="2000", help="comma-separated particle counts (default 2000)")
    sw.add_argument("--known-vehicle", action="store_true", help="mapping with the true vehicle states")
    sw.add_argument("--steps", type=_positive, help="truncate to the first K steps")
    _add_channel_option(sw)
    _add_robust_option(sw)
    sw.add_argument(
        "--likelihood-table",
        metavar="F",
        help="a slam5g-likelihood/1 file: the estimators' likelihood (rows it does not give: Table I)",
    )
    _add_dask_options(sw)
    sw.add_argument(
        "--trial-timeout",
        type=_seconds,
        metavar="SECONDS",
        help="fail a trial that runs longer (its worker is restarted; default: no limit)",
    )
    sw.add_argument("--out", required=True, help="output folder")
    sw.set_defaults(run=cmd_sweep)

    cal = sub.add_parser("calibrate", help="fit a likelihood table to labelled channel-estimator output")
    cal.add_argument("scenario", nargs="?", default="paper", metavar="SCENARIO", help=scenario_help)
    cal.add_argument("--seeds", required=True, help="seeds A:B (half-open), at least two")
    cal.add_argument(
        "--positions", type=_non_negative, default=0, help="random vehicle positions per seed (default 0)"
    )
    cal.add_argument(
        "--channel",
        default="phy",
        choices=("phy", "sionna", "table"),
        help="phy: the physical layer (default); sionna: the same on ray-traced paths (the raytrace "
        "extra); table: the Table I generator (the round trip)",
    )
    cal.add_argument("--out", required=True, metavar="TABLE.toml", help="likelihood table to write")
    cal.add_argument(
        "--report", metavar="F", help="report JSON (default calibration-report.json beside TABLE)"
    )
    cal.add_argument("--work", metavar="DIR", help="the runs' records (default TABLE-runs beside TABLE)")
    cal.add_argument(
        "--resamples", type=_positive, default=200, help="bootstrap resamples of the seeds (default 200)"
    )
    cal.add_argument(
        "--estimate",
        default="moments",
        choices=("moments", "robust"),
        help="the Gaussians' location and scale: mean and std (default, the paper's) or median and "
        "1.4826 MAD (the core of heavy-tailed residuals)",
    )
    _add_dask_options(cal)
    cal.set_defaults(run=cmd_calibrate)

    rep = sub.add_parser("report", help="aggregate a sweep into tables and figures")
    rep.add_argument("dir", metavar="DIR")
    rep.set_defaults(run=cmd_report)

    check = sub.add_parser("check", help="validate scenario, likelihood, measurement and result files")
    check.add_argument("files", nargs="+", metavar="FILE")
    check.set_defaults(run=cmd_check)
    return parser


#: Set by the first Ctrl-C of a command: an error raised after it (an extension module turns an
#: interrupt during its import into ``ImportError``) is reported as the interruption it is.
INTERRUPTED = threading.Event()


def _interrupt_once(signum: int, frame: FrameType | None) -> None:
    """The first Ctrl-C raises :class:`KeyboardInterrupt`; later ones are ignored while the
    command cleans up (removes its staging folder, stops its workers), which a second
    interrupt would otherwise cut short with a traceback."""
    INTERRUPTED.set()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise KeyboardInterrupt


#: [s] after an unraisable first Ctrl-C, when it is delivered again (:func:`_redeliver`).
REDELIVERY_DELAY = 0.01


def _redeliver(default: Callable[[Any], object]) -> Callable[[Any], object]:
    """A ``sys.unraisablehook`` for the command: the first Ctrl-C's KeyboardInterrupt, when it
    was raised where Python can only print "Exception ignored" (inside a weakref callback or a
    ``__del__``, which the garbage collector runs at any moment), is delivered again to the main
    thread after the finaliser, so the command stops as from any other point; every other
    unraisable exception goes to ``default``."""

    def hook(unraisable: Any) -> None:
        if isinstance(unraisable.exc_value, KeyboardInterrupt) and INTERRUPTED.is_set():
            signal.signal(signal.SIGINT, _interrupt_once)
            # from another thread a moment later: the main thread takes it once the finaliser
            # has returned (should it land in another one, this hook delivers it again)
            timer = threading.Timer(REDELIVERY_DELAY, _thread.interrupt_main, args=(signal.SIGINT,))
            timer.daemon = True
            timer.start()
            return
        default(unraisable)

    return hook


def main(argv: Sequence[str] | None = None) -> int:
    """The ``slam5g`` command: one line and an exit status for every error and for Ctrl-C."""
    args = build_parser().parse_args(argv)
    handles = threading.current_thread() is threading.main_thread()
    previous = signal.getsignal(signal.SIGINT) if handles else None
    if previous in (None, signal.SIG_IGN):  # not ours to change, or started ignoring it
        return _run(args)
    INTERRUPTED.clear()
    signal.signal(signal.SIGINT, _interrupt_once)
    default_hook = sys.unraisablehook
    sys.unraisablehook = _redeliver(default_hook)
    try:
        return _run(args)
    finally:
        sys.unraisablehook = default_hook
        signal.signal(signal.SIGINT, previous)


def _run(args: argparse.Namespace) -> int:
    def show(
        message: Warning | str,
        category: type[Warning],
        filename: str,
        lineno: int,
        file: TextIO | None = None,
        line: str | None = None,
    ) -> None:
        print(f"slam5g {args.command}: warning: {message}", file=sys.stderr)

    debug = os.environ.get("SLAM5G_DEBUG", "") not in ("", "0")
    try:
        with warnings.catch_warnings():
            warnings.showwarning = show  # one line per warning; restored on exit
            return int(args.run(args))
    except BaseException as e:
        if debug or isinstance(e, SystemExit):
            raise
        status, message = _failure(e)
        print(f"slam5g {args.command}: {message}", file=sys.stderr)
        return status


def _failure(e: BaseException) -> tuple[int, str]:
    """The exit status and the one line of an exception that ended a command."""
    if isinstance(e, KeyboardInterrupt) or INTERRUPTED.is_set():
        return EXIT_INTERRUPTED, "interrupted"
    if isinstance(e, (FormatError, OSError, UsageError)):
        message = e.strerror + f": {e.filename}" if isinstance(e, OSError) and e.strerror else str(e)
        return (EXIT_USAGE if isinstance(e, UsageError) else EXIT_FILE_ERROR), f"error: {message}"
    if isinstance(e, FilterError):  # the data and the estimator configuration do not fit together
        return EXIT_FILE_ERROR, f"error: {e}"
    if not isinstance(e, Exception):
        raise e
    text = " ".join(str(e).split())  # numerical failures, GTSAM's RuntimeErrors (several lines), bugs
    text = text if len(text) <= 300 else text[:297] + "..."
    hint = "set SLAM5G_DEBUG=1 for the traceback, and please report it"
    return EXIT_INTERNAL, f"internal error: {type(e).__name__}: {text} ({hint})"


if __name__ == "__main__":
    raise SystemExit(main())
