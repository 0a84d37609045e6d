"""``slam5g sweep``: Monte-Carlo trials on Dask that never lose finished work (docs/files.md §Commands).

A trial is (scenario, seed, likelihood, particles, known vehicle, channel); it simulates the
seed's measurements (from the likelihood table or through the physical layer), runs the filter and
(when asked) the smoother, and writes ``DIR/trials/<trial>/result-<backend>-<likelihood>.json``
for every requested backend, each atomically (a temporary file renamed into place). A rerun skips
a trial whose result files all read back valid and redoes one with a missing or corrupt file; a
trial that raises writes its traceback to ``error.txt`` in its folder, and the others go on.
Trials carry the scenario as plain data (its TOML document), so workers on other machines need
only the installed library.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import re
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from slam5g.model.documents import write_atomic
from slam5g.model.fields import FormatError, UsageError
from slam5g.model.likelihood_file import LikelihoodTable, parse_likelihood_file
from slam5g.model.scenario import Scenario, parse_scenario, scenario_to_dict
from slam5g.pipeline import RunRequest, load_measurements, run_filter, run_hybrid, run_smoother
from slam5g.results import read_result, result_name, write_result

TRIALS = "trials"
#: The result files' backend name of a ``--backend`` name that differs from it.
RESULT_BACKEND = {"hybrid": "smoother-hybrid"}
ERROR_FILE = "error.txt"


@dataclass(frozen=True)
class Trial:
    """One Monte-Carlo trial; ``scenario`` is the scenario's TOML document (plain data)."""

    scenario_name: str
    scenario: dict[str, Any]
    seed: int
    likelihood: str
    particles: int
    known_vehicle: bool
    backends: tuple[str, ...]
    steps: int | None = None
    channel: str = "table"
    likelihood_table: dict[str, Any] | None = None
    likelihood_file: str | None = None
    hybrid_online: bool = True  # False: the hybrid smoother's batch stands in at every step

    @property
    def name(self) -> str:
        """The trial's folder name, made of its settings."""
        safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", self.scenario_name)
        vehicle = "known-vehicle" if self.known_vehicle else f"n{self.particles}"
        steps = f"-k{self.steps}" if self.steps is not None else ""
        channel = "" if self.channel == "table" else f"-{self.channel}"
        table = ""
        if self.likelihood_table is not None:
            text = json.dumps(self.likelihood_table, sort_keys=True, allow_nan=False)
            table = f"-lt{hashlib.sha256(text.encode()).hexdigest()[:8]}"
        batch = "" if self.hybrid_online or "hybrid" not in self.backends else "-hybrid-batch"
        return f"{safe}{channel}{table}-{self.likelihood}-{vehicle}{steps}{batch}-seed{self.seed}"

    def result_files(self, out: Path) -> list[Path]:
        folder = out / TRIALS / self.name
        backends = ("filter",) if self.known_vehicle else self.backends
        return [folder / result_name(RESULT_BACKEND.get(b, b), self.likelihood) for b in backends]


def make_trials(
    scenario_name: str,
    scenario: Scenario,
    seeds: Iterable[int],
    likelihoods: Iterable[str],
    particles: Iterable[int],
    backends: tuple[str, ...],
    known_vehicle: bool,
    steps: int | None,
    channel: str = "table",
    likelihood_file: str | None = None,
) -> list[Trial]:
    """The trials of a sweep; ``likelihood_file`` (a ``slam5g-likelihood/1`` file or a shipped
    table's name) travels as its document, read and validated here."""
    doc = scenario_to_dict(scenario)
    counts = (1,) if known_vehicle else tuple(particles)
    table = None
    if likelihood_file is not None:
        from slam5g.catalog import likelihood_document

        table, likelihood_file = likelihood_document(likelihood_file)
        parse_likelihood_file(table, likelihood_file)
    return [
        Trial(
            scenario_name,
            doc,
            seed,
            lik,
            n,
            known_vehicle,
            backends,
            steps,
            channel=channel,
            likelihood_table=table,
            likelihood_file=likelihood_file,
        )
        for lik in likelihoods
        for n in counts
        for seed in seeds
    ]


def parse_seeds(text: str) -> range:
    """``A:B`` (half-open) or a single seed."""
    match = re.fullmatch(r"(\d+):(\d+)", text) or re.fullmatch(r"(\d+)", text)
    if match is None:
        raise UsageError(f"--seeds: found {text!r}, expected A:B with whole numbers A < B, or one seed")
    a = int(match.group(1))
    b = int(match.group(2)) if match.lastindex == 2 else a + 1
    if b <= a:
        raise UsageError(f"--seeds: found {text!r}, expected A:B with A < B (the range is half-open)")
    return range(a, b)


def is_finished(trial: Trial, out: Path) -> bool:
    """Whether every result file of the trial exists and reads back valid; corrupt files are removed."""
    finished = True
    for path in trial.result_files(out):
        if not path.exists():
            finished = False
            continue
        try:
            read_result(path)
        except FormatError:
            path.unlink()
            finished = False
    return finished


def clean_temporary(out: Path) -> int:
    """Remove the temporary files an interrupted run may have left; returns how many."""
    removed = 0
    for path in (out / TRIALS).glob("*/.*.tmp*"):
        path.unlink(missing_ok=True)
        removed += 1
    return removed


def run_trial(trial: Trial, out: str) -> dict[str, Any]:
    """Run one trial in a worker and write its results; never raises (errors are recorded)."""
    folder = Path(out) / TRIALS / trial.name
    folder.mkdir(parents=True, exist_ok=True)
    error = folder / ERROR_FILE
    try:
        scenario = parse_scenario(trial.scenario, f"{trial.scenario_name}.toml")
        request = RunRequest(
            scenario=scenario,
            scenario_label=trial.scenario_name,
            out=folder,
            backends=trial.backends,
            likelihoods=(trial.likelihood,),
            particles=trial.particles,
            known_vehicle=trial.known_vehicle,
            steps=trial.steps,
            seed=trial.seed,
            channel=trial.channel,
            likelihood_table=None
            if trial.likelihood_table is None
            else LikelihoodTable(
                *parse_likelihood_file(trial.likelihood_table, str(trial.likelihood_file)),
                str(trial.likelihood_file),
            ),
            hybrid_online=trial.hybrid_online,
        )
        measurements = load_measurements(request)
        filtered = run_filter(request, measurements, trial.likelihood)
        if "filter" in trial.backends or trial.known_vehicle:
            write_result(filtered, folder / result_name("filter", trial.likelihood))
        if "smoother" in trial.backends and not trial.known_vehicle:
            (smoothed,) = run_smoother(request, measurements, filtered)  # the best pair only
            write_result(smoothed, folder / result_name("smoother", trial.likelihood))
        if "hybrid" in trial.backends and not trial.known_vehicle:
            hybrid = run_hybrid(request, measurements, filtered)
            write_result(hybrid, folder / result_name(hybrid.backend, trial.likelihood))
        error.unlink(missing_ok=True)
        return {"trial": trial.name, "ok": True}
    except Exception:  # a failing trial is recorded, and the others go on
        text = traceback.format_exc()
        write_atomic(error, text)
        return {"trial": trial.name, "ok": False, "error": text.strip().splitlines()[-1]}


def run_sweep(
    trials: Sequence[Any],
    out: Path,
    workers: int = 2,
    scheduler: str | None = None,
    progress: bool = False,
    trial_function: Callable[[Any, str], dict[str, Any]] = run_trial,
    processes: bool = True,
    finished: Callable[[Any, Path], bool] = is_finished,
) -> dict[str, Any]:
    """Run the unfinished trials on Dask: a local cluster of ``workers`` processes by default, or
    the scheduler at ``scheduler``.  Returns counts of done, skipped and failed trials.

    A trial is any object with a ``name`` (its folder under ``out/trials``) that
    ``trial_function(trial, out)`` runs (returning ``{"trial", "ok"[, "error"]}``) and
    ``finished(trial, out)`` recognises as done; the defaults are the SLAM trials above
    (calibration runs use the same machinery, docs/calibration.md §Runs)."""
    from dask.distributed import Client, LocalCluster, as_completed
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    (out / TRIALS).mkdir(exist_ok=True)
    clean_temporary(out)
    todo = [t for t in trials if not finished(t, out)]
    summary: dict[str, Any] = {
        "trials": len(trials),
        "skipped": len(trials) - len(todo),
        "done": 0,
        "failed": [],
    }
    if not todo:
        return summary
    cluster = None
    if scheduler is None:
        cluster = LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=processes, dashboard_address=None
        )
        client = Client(cluster)
    else:
        client = Client(scheduler)
    futures = []
    try:
        futures = [
            client.submit(trial_function, t, str(out), key=f"trial-{t.name}", pure=False) for t in todo
        ]
        with tqdm(total=len(futures), desc="trials", unit="trial", disable=not progress) as bar:
            for future in as_completed(futures):
                result = future.result()
                if result["ok"]:
                    summary["done"] += 1
                else:
                    summary["failed"].append(result)
                bar.update()
    finally:
        for f in futures:
            f.cancel()
        with contextlib.suppress(Exception):
            client.close()
        if cluster is not None:
            with contextlib.suppress(Exception):
                cluster.close()
        clean_temporary(out)
    return summary
