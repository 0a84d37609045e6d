"""``slam5g sweep``: Monte-Carlo trials on Dask that never lose finished work (docs/files.md §Sweeps).

A trial is (scenario, seed, likelihood, particles, known vehicle, channel); it simulates the
seed's measurements (from the likelihood table or through the physical layer), runs the filter and
(when asked) the smoother, and writes ``DIR/trials/<trial>/result-<backend>-<likelihood>.json``
for every requested backend, each atomically (a temporary file renamed into place).  Its folder
name is readable; its *identity* is a hash of its content (:attr:`Trial.identity`), recorded in
every result.  A rerun skips a trial whose result files all read back valid with its identity and
redoes one with a missing, corrupt or foreign file (and says so).  A trial that raises writes its
traceback to ``error.txt`` in its folder, and the others go on; so does a trial that kills its
worker on every retry, or outlives ``trial_timeout``.  A worker runs a trial holding the trial's
lock (:mod:`slam5g.locks`), so two sweeps into one folder never run one trial twice nor remove
each other's temporary files.  Trials carry the scenario as plain data (its TOML document), so
workers on other machines need only the installed library.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import re
import secrets
import signal
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from slam5g import __version__, quiet
from slam5g.locks import HOST, Lock, Locked, acquire, clear_stale, live_holder, read_lock, release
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
#: How often a local cluster reruns a trial whose worker died before it counts as failed.
WORKER_RETRIES = 2
#: [s] how often the sweep looks for trials past ``trial_timeout``.
POLL_S = 0.5
#: Why a trial's results were redone, by the kind ``finished`` returns (one line each).
REDONE = {
    "corrupt": "a result file that did not read back",
    "foreign": "results of other content (scenario, options, seed or version)",
    "unidentified": "results without a trial identity (an older slam5g)",
}


def content_identity(document: dict[str, Any]) -> str:
    """SHA-256 (64 hex digits) of a JSON document with sorted keys: the identity of what a trial's
    output depends on."""
    return hashlib.sha256(json.dumps(document, sort_keys=True, allow_nan=False).encode()).hexdigest()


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
    robust: tuple[str, float] | None = None  # the fixed-type smoother's kernel (run --robust)

    @property
    def name(self) -> str:
        """The trial's folder name, made of its settings."""
        safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", self.scenario_name)
        vehicle = "known-vehicle" if self.known_vehicle else f"n{self.particles}"
        steps = f"-k{self.steps}" if self.steps is not None else ""
        channel = "" if self.channel == "table" else f"-{self.channel}"
        table = ""
        if self.likelihood_table is not None:
            table = f"-lt{content_identity(self.likelihood_table)[:8]}"
        batch = "" if self.hybrid_online or "hybrid" not in self.backends else "-hybrid-batch"
        robust = "" if self.robust is None else f"-{self.robust[0]}{self.robust[1]:g}"
        return f"{safe}{channel}{table}-{self.likelihood}-{vehicle}{steps}{batch}{robust}-seed{self.seed}"

    @property
    def identity(self) -> str:
        """:func:`content_identity` of everything the trial's results depend on: the scenario
        document, seed, likelihood, particles, known vehicle, backends, steps, channel, the
        likelihood table's document, the hybrid mode (with the hybrid backend), the smoother's
        robust kernel (when there is one: the identities of trials without one are those of
        earlier versions) and the version; not the scenario's file name, nor the order of the
        backends."""
        backends = ("filter",) if self.known_vehicle else tuple(sorted(set(self.backends)))
        robust = {} if self.robust is None else {"robust": list(self.robust)}
        return content_identity(
            {
                **robust,
                "scenario": self.scenario,
                "seed": self.seed,
                "likelihood": self.likelihood,
                "particles": self.particles,
                "known_vehicle": self.known_vehicle,
                "backends": backends,
                "steps": self.steps,
                "channel": self.channel,
                "likelihood_table": self.likelihood_table,
                "hybrid_online": self.hybrid_online if "hybrid" in backends else None,
                "version": __version__,
            }
        )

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
    robust: tuple[str, float] | None = None,
) -> list[Trial]:
    """The trials of a sweep; ``likelihood_file`` (a ``slam5g-likelihood/1`` file or a shipped
    table's name) travels as its document, read and validated here; ``robust`` is the
    fixed-type smoother's kernel (``run --robust``), refused without that smoother."""
    if robust is not None and ("smoother" not in backends or known_vehicle):
        raise UsageError(
            "--robust applies to the fixed-type smoother: add --backend smoother (and an unknown vehicle)"
        )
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
            robust=robust,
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


def is_finished(trial: Trial, out: Path) -> bool | str:
    """Whether every result file of the trial exists, reads back valid and carries the trial's
    identity: True; False when one is missing; else why the others cannot stand (a key of
    :data:`REDONE`).  The files that cannot stand are removed, to be redone."""
    status: bool | str = True
    for path in trial.result_files(out):
        kind = _stale_kind(path, trial.identity)
        if kind is None:
            continue
        if kind == "missing":
            status = False if status is True else status
        else:
            status = kind
            path.unlink(missing_ok=True)
    return status


def _stale_kind(path: Path, identity: str) -> str | None:
    """None when the result file stands, else "missing" or a key of :data:`REDONE`."""
    if not path.exists():
        return "missing"
    try:
        found = read_result(path).config.get("identity")
    except FormatError:
        return "corrupt"
    return None if found == identity else "unidentified" if found is None else "foreign"


def clean_temporary(out: Path) -> int:
    """Remove the temporary files interrupted writers left in the trial folders; returns how
    many.  Each folder is cleaned holding its lock (:mod:`slam5g.locks`), so the files of a trial
    a live sweep is writing are left alone."""
    removed = 0
    for folder in {p.parent for p in (out / TRIALS).glob("*/.*.tmp*")}:
        try:
            lock = acquire(folder, "clean")
        except Locked:
            continue
        try:
            removed += _remove_temporary(folder)
        finally:
            release(folder, lock)
    return removed


def _remove_temporary(folder: Path) -> int:
    paths = list(folder.glob(".*.tmp*"))
    for path in paths:
        path.unlink(missing_ok=True)
    return len(paths)


def _stamped(estimate: Any, trial: Trial) -> Any:
    """The estimate with the trial's identity in its ``config`` (docs/files.md §Result)."""
    return dataclasses.replace(estimate, config={**estimate.config, "identity": trial.identity})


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
            robust=trial.robust,
        )
        measurements = load_measurements(request)
        filtered = run_filter(request, measurements, trial.likelihood)
        if "filter" in trial.backends or trial.known_vehicle:
            write_result(_stamped(filtered, trial), folder / result_name("filter", trial.likelihood))
        if "smoother" in trial.backends and not trial.known_vehicle:
            (smoothed,) = run_smoother(request, measurements, filtered)  # the best pair only
            write_result(_stamped(smoothed, trial), folder / result_name("smoother", trial.likelihood))
        if "hybrid" in trial.backends and not trial.known_vehicle:
            hybrid = run_hybrid(request, measurements, filtered)
            write_result(_stamped(hybrid, trial), folder / result_name(hybrid.backend, trial.likelihood))
        error.unlink(missing_ok=True)
        return {"trial": trial.name, "ok": True}
    except Exception:  # a failing trial is recorded, and the others go on
        text = traceback.format_exc()
        write_atomic(error, text)
        return {"trial": trial.name, "ok": False, "error": text.strip().splitlines()[-1]}


def attempt_trial(
    trial_function: Callable[[Any, str], dict[str, Any]],
    finished: Callable[[Any, Path], bool | str],
    trial: Any,
    out: str,
    sweep: str,
) -> dict[str, Any]:
    """Run ``trial_function`` on a worker holding the trial's lock; a trial another live sweep
    holds comes back ``{"skipped": "locked", "holder"}``, one it finished meanwhile ``{"skipped":
    "finished"}``.  Temporary files and the ``error.txt`` of an earlier attempt are removed first."""
    folder = Path(out) / TRIALS / trial.name
    folder.mkdir(parents=True, exist_ok=True)
    try:
        lock = acquire(folder, sweep, _worker_address())
    except Locked as e:
        return {"trial": trial.name, "skipped": "locked", "holder": e.holder.describe()}
    try:
        if finished(trial, Path(out)) is True:
            return {"trial": trial.name, "skipped": "finished"}
        _remove_temporary(folder)
        (folder / ERROR_FILE).unlink(missing_ok=True)
        return trial_function(trial, out)
    finally:
        release(folder, lock)


def _worker_address() -> str | None:
    from dask.distributed import get_worker

    try:
        return get_worker().address
    except ValueError:  # not on a worker (called directly)
        return None


def _fail(trial: Any, out: Path, error: str, detail: str) -> dict[str, Any]:
    """Record a trial the sweep gave up on (its worker died, or it timed out) in its error.txt."""
    write_atomic(out / TRIALS / trial.name / ERROR_FILE, f"{error}\n{detail}\n")
    return {"trial": trial.name, "ok": False, "error": error}


def _stop(client: Any, lock: Lock | None) -> None:
    """End the worker process running a timed-out trial (its nanny starts a fresh one): by its
    pid on this host, through the scheduler on another.  A worker in this process
    (``processes=False``) cannot be stopped and runs on."""
    if lock is None or (lock.host, lock.pid) == (HOST, os.getpid()):
        return
    with contextlib.suppress(Exception):  # gone already
        if lock.host == HOST:
            os.kill(lock.pid, signal.SIGKILL)
        elif lock.worker is not None:
            client.run(_exit_worker, workers=[lock.worker], wait=False)


async def _exit_worker() -> None:
    os._exit(1)


def run_sweep(
    trials: Sequence[Any],
    out: Path,
    workers: int = 2,
    scheduler: str | None = None,
    progress: bool = False,
    trial_function: Callable[[Any, str], dict[str, Any]] = run_trial,
    processes: bool = True,
    finished: Callable[[Any, Path], bool | str] = is_finished,
    trial_timeout: float | None = None,
    worker_retries: int = WORKER_RETRIES,
) -> dict[str, Any]:
    """Run the unfinished trials on Dask: a local cluster of ``workers`` processes by default, or
    the scheduler at ``scheduler``.

    A trial is any object with a ``name`` (its folder under ``out/trials``) that
    ``trial_function(trial, out)`` runs (returning ``{"trial", "ok"[, "error"]}``) and
    ``finished(trial, out)`` recognises as done (True; False: missing; a key of :data:`REDONE`:
    there but not standing); the defaults are the SLAM trials above (calibration runs use the
    same machinery, docs/calibration.md §Runs).  A trial whose worker dies while running it is
    rerun up to ``worker_retries`` times and then failed (a running scheduler's own
    ``allowed-failures`` reruns come first); one running longer than ``trial_timeout`` seconds is
    failed and its worker stopped.

    Returns counts: ``trials``, ``done``, ``skipped`` (finished before or meanwhile), ``failed``
    (``{"trial", "ok", "error"}`` each), ``redone`` ({kind: trials} of :data:`REDONE`),
    ``locked`` (``{"trial", "holder"}`` of trials a live other sweep runs), ``stale_errors``
    (``error.txt`` files of finished trials, removed) and ``reruns`` (of trials whose worker
    died)."""
    from dask.distributed import Client, LocalCluster
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    (out / TRIALS).mkdir(exist_ok=True)
    clean_temporary(out)
    summary: dict[str, Any] = {
        "trials": len(trials),
        "skipped": 0,
        "done": 0,
        "failed": [],
        "redone": {},
        "locked": [],
        "stale_errors": 0,
        "reruns": 0,
    }
    todo = [t for t in trials if _needs_run(t, out, finished, summary)]
    if not todo:
        return summary
    sweep = _Sweep(out, secrets.token_hex(8), trial_function, finished, trial_timeout, worker_retries)
    cluster = None
    if scheduler is None:
        import dask

        # every death of a worker reaches the sweep, which reruns only the trial that was running;
        # the workers ignore a terminal's Ctrl-C, the sweep's to handle (slam5g.quiet)
        settings = {
            "distributed.scheduler.allowed-failures": 0,
            "distributed.worker.preload": [quiet.PRELOAD],
        }
        with quiet.interrupts_ignored(), dask.config.set(settings):
            cluster = LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=processes, dashboard_address=None
            )
        client = Client(cluster)
    else:
        client = Client(scheduler)
    interrupted = False
    try:
        with tqdm(total=len(todo), desc="trials", unit="trial", disable=not progress) as bar:
            sweep.run(client, todo, summary, bar.update)
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        with quiet.hushed(interrupted):  # the workers it loses while stopping are no news
            for f in sweep.pending:
                f.cancel()
            with contextlib.suppress(Exception):
                client.close()
            if cluster is not None:
                with contextlib.suppress(Exception):
                    cluster.close()
        for t in todo:  # the locks of this sweep's killed attempts
            clear_stale(out / TRIALS / t.name)
        clean_temporary(out)
    return summary


def _needs_run(trial: Any, out: Path, finished: Callable[[Any, Path], bool | str], summary: dict) -> bool:
    """Whether the sweep must run the trial; counts it in ``summary`` otherwise, and the kind of
    stale results it had when it must."""
    folder = out / TRIALS / trial.name
    holder = live_holder(folder)
    if holder is not None:
        summary["locked"].append({"trial": trial.name, "holder": holder.describe()})
        return False
    status = finished(trial, out)
    if status is True:
        summary["skipped"] += 1
        clear_stale(folder)  # of an attempt killed after its last write
        if (folder / ERROR_FILE).exists():  # of an earlier attempt, beside good results
            (folder / ERROR_FILE).unlink()
            summary["stale_errors"] += 1
        return False
    if status is not False:
        summary["redone"][status] = summary["redone"].get(status, 0) + 1
    return True


@dataclass
class _Sweep:
    """One ``run_sweep`` call's trials in flight: submitted, rerun after a lost worker, stopped
    after their time limit."""

    out: Path
    token: str  # the sweep's, in its locks
    trial_function: Callable[[Any, str], dict[str, Any]]
    finished: Callable[[Any, Path], bool | str]
    trial_timeout: float | None
    worker_retries: int
    pending: dict[Any, Any] = dataclasses.field(default_factory=dict)  # future: trial
    losses: dict[str, int] = dataclasses.field(default_factory=dict)  # trial name: lost workers
    submitted: int = 0

    def submit(self, client: Any, trial: Any) -> None:
        self.submitted += 1
        future = client.submit(
            attempt_trial,
            self.trial_function,
            self.finished,
            trial,
            str(self.out),
            self.token,
            key=f"trial-{trial.name}-{self.token}-{self.submitted}",  # a rerun is a new task
            pure=False,
        )
        self.pending[future] = trial

    def run(self, client: Any, todo: Sequence[Any], summary: dict[str, Any], tick: Callable[[], Any]) -> None:
        from dask.distributed import KilledWorker, wait

        for t in todo:
            self.submit(client, t)
        while self.pending:
            try:
                poll = None if self.trial_timeout is None else POLL_S
                with client.as_current():  # wait() takes the default client: this sweep's
                    done, _ = wait(list(self.pending), timeout=poll, return_when="FIRST_COMPLETED")
            except TimeoutError:
                done = set()
            for future in done:
                trial = self.pending.pop(future)
                if future.status == "error":
                    error = future.exception()
                    if not isinstance(error, KilledWorker):
                        raise error  # not a trial's (those are recorded): the machinery's own
                    losses = self.losses.get(trial.name, 0)
                    if not self._lost(trial, error):
                        summary["reruns"] += self.losses.get(trial.name, 0) - losses
                        self.submit(client, trial)
                        continue
                    tries = self.worker_retries + 1
                    message = f"its worker died on each of {tries} tries (killed, out of memory or crashed)"
                    result = _fail(trial, self.out, message, f"KilledWorker: {error}")
                else:
                    try:
                        result = future.result(timeout=POLL_S)
                    except TimeoutError:  # its result was lost with its worker, and is being redone
                        self.pending[future] = trial
                        continue
                _count(summary, result)
                tick()
            for future in self._overdue():
                trial = self.pending.pop(future)
                future.cancel()
                lock = read_lock(self.out / TRIALS / trial.name)
                _stop(client, lock)
                if lock is not None:
                    release(self.out / TRIALS / trial.name, lock)
                error = f"timed out after {self.trial_timeout:g} s (--trial-timeout)"
                _count(summary, _fail(trial, self.out, error, "its worker was stopped"))
                tick()

    def _lost(self, trial: Any, error: Any) -> bool:
        """After a worker died with the trial assigned: whether the trial has lost its worker more
        than ``worker_retries`` times.  Only a trial that was running there (its lock names the
        worker) counts a loss; one queued behind it is just rerun."""
        lock = read_lock(self.out / TRIALS / trial.name)
        if lock is not None and lock.sweep == self.token and lock.worker == error.last_worker.address:
            self.losses[trial.name] = self.losses.get(trial.name, 0) + 1
        return self.losses.get(trial.name, 0) > self.worker_retries

    def _overdue(self) -> list[Any]:
        """The futures whose trial this sweep started more than ``trial_timeout`` seconds ago, on
        a worker still alive (a dead one's trial comes back as lost)."""
        if self.trial_timeout is None:
            return []
        now = time.time()
        late = []
        for future, trial in self.pending.items():
            lock = read_lock(self.out / TRIALS / trial.name)
            mine = lock is not None and lock.sweep == self.token
            if mine and now - lock.started > self.trial_timeout and lock.is_live():  # not a lost worker
                late.append(future)
        return late


def _count(summary: dict[str, Any], result: dict[str, Any]) -> None:
    if result.get("skipped") == "locked":
        summary["locked"].append({"trial": result["trial"], "holder": result["holder"]})
    elif result.get("skipped") == "finished":
        summary["skipped"] += 1
    elif result["ok"]:
        summary["done"] += 1
    else:
        summary["failed"].append(result)


def notes(summary: dict[str, Any]) -> list[str]:
    """One line per kind of redone, locked, rerun and cleaned trial of a sweep's summary."""

    def trials(n: int) -> str:
        return f"{n} trial{'s' if n != 1 else ''}"

    lines = [f"{trials(n)} had {REDONE[kind]}: redone" for kind, n in sorted(summary["redone"].items())]
    if summary["locked"]:
        holders = ", ".join(sorted({x["holder"] for x in summary["locked"]}))
        lines.append(f"{trials(len(summary['locked']))} run by another sweep ({holders}): left to it")
    if summary["reruns"]:
        n = summary["reruns"]
        lines.append(f"{n} rerun{'s' if n != 1 else ''} of a trial whose worker died")
    if summary["stale_errors"]:
        lines.append(f"{trials(summary['stale_errors'])} finished beside a stale {ERROR_FILE}: removed it")
    return lines
