"""Sweeps that reuse nothing stale or foreign, survive lost and stuck workers, and share a folder
(issue 16, items 2, 3 and 9's stale error.txt)."""

import json
import os
import shutil
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest
from sweep_fakes import FakeTrial, fake_finished, run_fake, runs

from slam5g.catalog import load_scenario
from slam5g.cli import main
from slam5g.locks import (
    HOST,
    LOCK_FILE,
    Lock,
    Locked,
    acquire,
    clear_stale,
    live_holder,
    read_lock,
    release,
)
from slam5g.model.scenario import parse_scenario
from slam5g.model.toml_writer import dumps
from slam5g.report import collect
from slam5g.results import read_result
from slam5g.sweep import ERROR_FILE, TRIALS, clean_temporary, is_finished, make_trials, notes, run_sweep

SCENARIO = load_scenario("paper")
ROOT = Path(__file__).resolve().parents[2]


def tiny(scenario=SCENARIO, seeds=range(1), name="paper"):
    return make_trials(name, scenario, seeds, ("all-paths",), [15], ("filter",), False, 3)


def dead_pid() -> int:
    """The pid of a process that has ended."""
    child = subprocess.Popen(["true"])
    child.wait()
    return child.pid


def test_a_trial_is_identified_by_its_content(tmp_path, capsys):
    """Item 2: an edited scenario, another scenario of the same file stem and a result copied
    from another seed were reused as finished; each is now redone, and said."""
    first = tiny(seeds=range(2))
    assert run_sweep(first, tmp_path, workers=1, processes=False)["done"] == 2
    zero, one = (t.result_files(tmp_path)[0] for t in first)
    assert read_result(zero).config["identity"] == first[0].identity != first[1].identity
    assert is_finished(first[0], tmp_path) is True
    # the identity is the content: not the backends' order, but every option and the scenario
    assert (
        replace(first[0], backends=("smoother", "filter")).identity
        == replace(first[0], backends=("filter", "smoother")).identity
    )
    for change in (
        {"particles": 16},
        {"steps": 4},
        {"channel": "phy"},
        {"likelihood": "specular"},
        {"likelihood_table": {"format": "slam5g-likelihood/1"}},
        {"robust": ("huber", 1.345)},
    ):
        assert replace(first[0], **change).identity != first[0].identity, change

    shutil.copy(one, zero)  # seed 1's result in seed 0's folder
    summary = run_sweep(first, tmp_path, workers=1, processes=False)
    assert (summary["done"], summary["skipped"], summary["redone"]) == (1, 1, {"foreign": 1})
    assert read_result(zero).config["seed"] == 0
    assert notes(summary) == [
        "1 trial had results of other content (scenario, options, seed or version): redone"
    ]

    doc = first[0].scenario
    edited = parse_scenario({**doc, "sensor": {**doc["sensor"], "detection_probability": 0.8}}, "s.toml")
    again = tiny(edited, range(2))
    assert [t.name for t in again] == [t.name for t in first]  # same folders, other content
    summary = run_sweep(again, tmp_path, workers=1, processes=False)
    assert (summary["done"], summary["redone"]) == (2, {"foreign": 2})
    assert all(read_result(t.result_files(tmp_path)[0]).config["identity"] == t.identity for t in again)

    # through the command line: another s.toml (more clutter) into the same sweep folder
    (tmp_path / "other").mkdir()
    (tmp_path / "s.toml").write_text(dumps(doc))
    (tmp_path / "other" / "s.toml").write_text(
        dumps({**doc, "sensor": {**doc["sensor"], "clutter_rate": 2.0}})
    )
    args = ["--seeds", "0:1", "--likelihood", "all-paths", "--backend", "filter", "--particles", "15"]
    args += ["--steps", "3", "--workers", "1", "--out", str(tmp_path / "cli")]
    s = load_scenario(str(tmp_path / "s.toml"))
    assert run_sweep(tiny(s, name="s"), tmp_path / "cli", workers=1, processes=False)["done"] == 1
    assert main(["sweep", str(tmp_path / "other" / "s.toml"), *args]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[-2:] == [
        "slam5g sweep: 1 trial had results of other content (scenario, options, seed or version): redone",
        f"{tmp_path / 'cli'}: 1 trials, 1 run, 0 already finished, 0 failed",
    ]


def test_results_without_identity_or_unreadable_are_redone(tmp_path):
    (trial,) = tiny()
    run_sweep([trial], tmp_path, workers=1, processes=False)
    (path,) = trial.result_files(tmp_path)
    doc = json.loads(path.read_text())
    del doc["config"]["identity"]  # as an older slam5g wrote it
    path.write_text(json.dumps(doc))
    assert is_finished(trial, tmp_path) == "unidentified" and not path.exists()
    assert is_finished(trial, tmp_path) is False
    doc["config"]["identity"] = "not a hash"
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"config, identity: found 'not a hash', expected 64 hex digits"):
        read_result(path)
    assert is_finished(trial, tmp_path) == "corrupt" and not path.exists()


def test_a_stale_error_file_beside_good_results_is_not_a_failure(tmp_path):
    """Item 9: an error.txt of an earlier attempt beside the finished trial's results was
    counted as a failed trial by the report."""
    (trial,) = tiny()
    run_sweep([trial], tmp_path, workers=1, processes=False)
    (path,) = trial.result_files(tmp_path)
    error = path.parent / ERROR_FILE
    error.write_text("Traceback ...\nRuntimeError: an earlier attempt\n")
    before = path.stat().st_mtime - 60
    os.utime(error, (before, before))
    assert collect(tmp_path)[2] == []  # older than the results: stale
    os.utime(error, None)
    assert collect(tmp_path)[2] == [trial.name]  # newer than the results: this attempt failed
    # and the lock of an attempt killed after its last write
    (path.parent / LOCK_FILE).write_text(json.dumps(Lock(HOST, dead_pid(), "x", "y", 0.0).__dict__))
    summary = run_sweep([trial], tmp_path, workers=1, processes=False)
    assert (summary["skipped"], summary["stale_errors"]) == (1, 1) and not error.exists()
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]
    assert notes(summary) == [f"1 trial finished beside a stale {ERROR_FILE}: removed it"]


def test_lost_and_stuck_workers_fail_their_trial_and_the_others_go_on(tmp_path):
    """Item 3: a trial that killed its worker aborted the sweep with KilledWorker (the others
    unrun, no error.txt), and one that never ended blocked it forever."""
    trials = [
        FakeTrial("ok-0", seconds=0.2),
        FakeTrial("killer", "exit"),
        FakeTrial("stuck", "hang"),
        FakeTrial("ok-1", seconds=0.2),
    ]
    t0 = time.monotonic()
    summary = run_sweep(
        trials,
        tmp_path,
        workers=2,
        trial_function=run_fake,
        finished=fake_finished,
        trial_timeout=2.0,
        worker_retries=1,
    )
    assert time.monotonic() - t0 < 60
    failed = {f["trial"]: f["error"] for f in summary["failed"]}
    # an ok trial whose result was lost with a dying worker is rerun and found finished: skipped
    assert summary["done"] + summary["skipped"] == 2 and sorted(failed) == ["killer", "stuck"]
    assert failed["killer"] == "its worker died on each of 2 tries (killed, out of memory or crashed)"
    assert failed["stuck"] == "timed out after 2 s (--trial-timeout)"
    assert runs(tmp_path, trials[1]) == 2  # retried once, then failed
    assert summary["reruns"] == 1 and "1 rerun of a trial whose worker died" in notes(summary)
    for name in ("killer", "stuck"):
        assert (tmp_path / TRIALS / name / ERROR_FILE).read_text().startswith(failed[name])
    assert not list((tmp_path / TRIALS).rglob(".*"))  # no lock or temporary file remains


def test_a_lock_is_exclusive_and_a_stale_one_is_broken(tmp_path):
    lock = acquire(tmp_path, "sweep-a")
    assert read_lock(tmp_path) == lock and live_holder(tmp_path) == lock
    with pytest.raises(Locked, match=f"locked by pid {os.getpid()} on {HOST}"):
        acquire(tmp_path, "sweep-b")
    release(tmp_path, replace(lock, attempt="another"))  # never another attempt's lock
    assert read_lock(tmp_path) == lock
    assert not clear_stale(tmp_path)  # live
    release(tmp_path, lock)
    assert read_lock(tmp_path) is None and not clear_stale(tmp_path)
    for stale in (
        json.dumps({**Lock(HOST, dead_pid(), "x", "y", 0.0).__dict__}),  # its process was killed
        "{partial",  # unreadable
    ):
        (tmp_path / LOCK_FILE).write_text(stale)
        assert live_holder(tmp_path) is None
        assert clear_stale(tmp_path) and not (tmp_path / LOCK_FILE).exists()
        (tmp_path / LOCK_FILE).write_text(stale)
        mine = acquire(tmp_path, "sweep-b")
        assert read_lock(tmp_path) == mine
        release(tmp_path, mine)
    elsewhere = Lock("another-host", 1, "x", "y", 0.0)  # cannot be checked: live
    (tmp_path / LOCK_FILE).write_text(json.dumps(elsewhere.__dict__))
    with pytest.raises(Locked):
        acquire(tmp_path, "sweep-b")
    assert [p.name for p in tmp_path.iterdir()] == [LOCK_FILE]


def test_a_sweep_leaves_a_live_sweeps_trials_and_temporary_files_alone(tmp_path):
    """Item 3: a second sweep into the folder ran the first one's trials again, and its start
    and end removed the first one's temporary files mid-write."""
    busy, idle = FakeTrial("busy"), FakeTrial("idle")
    folders = [tmp_path / TRIALS / t.name for t in (busy, idle)]
    for folder in folders:
        folder.mkdir(parents=True)
        (folder / ".done.json.tmp4242").write_text("partial")
    other = acquire(folders[0], "another-sweep")  # a live sweep runs "busy"
    (folders[1] / LOCK_FILE).write_text(json.dumps(Lock(HOST, dead_pid(), "dead", "z", 0.0).__dict__))
    assert clean_temporary(tmp_path) == 1 and (folders[0] / ".done.json.tmp4242").exists()
    summary = run_sweep(
        [busy, idle], tmp_path, 1, trial_function=run_fake, finished=fake_finished, processes=False
    )
    assert summary["locked"] == [{"trial": "busy", "holder": other.describe()}] and summary["done"] == 1
    assert notes(summary) == [f"1 trial run by another sweep ({other.describe()}): left to it"]
    assert runs(tmp_path, busy) == 0 and (folders[0] / ".done.json.tmp4242").exists()
    assert sorted(p.name for p in folders[1].iterdir()) == ["done.json", "runs.log"]


def test_two_concurrent_sweeps_run_every_trial_once(tmp_path):
    trials = [FakeTrial(f"t{i}", seconds=0.3) for i in range(8)]
    summaries, errors = [], []

    def sweep():
        try:
            summary = run_sweep(
                trials, tmp_path, 2, trial_function=run_fake, finished=fake_finished, processes=False
            )
            summaries.append(summary)
        except Exception as e:
            errors.append(e)

    threads = [threading.Thread(target=sweep) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert errors == [] and [runs(tmp_path, t) for t in trials] == [1] * 8
    assert sum(s["done"] for s in summaries) == 8 and all(not s["failed"] for s in summaries)
    for s in summaries:  # each trial: run here, or finished or run by the other sweep
        assert s["done"] + s["skipped"] + len(s["locked"]) == 8
    assert not list((tmp_path / TRIALS).rglob(".*"))


def test_trial_timeout_argument(tmp_path, capsys):
    for bad in ("0", "-1", "inf", "soon"):
        with pytest.raises(SystemExit) as e:
            main(["sweep", "--seeds", "0:1", "--trial-timeout", bad, "--out", str(tmp_path)])
        assert e.value.code == 2
        assert f"--trial-timeout: found '{bad}', expected a" in capsys.readouterr().err


@pytest.mark.slow
def test_the_kill_resume_experiments(tmp_path):
    """benchmarks/resilience.py at a small size: a sweep interrupted by SIGINT and SIGKILL, one
    whose workers are killed and two at once into one folder each end with every trial present
    once and equal to a clean run."""
    script = ROOT / "benchmarks" / "resilience.py"
    args = ["--seeds", "0:3", "--steps", "2", "--particles", "10", "--repeats", "1", "--out", str(tmp_path)]
    run = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=1200)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "4/4 experiments: every trial present once, equal to the clean run." in run.stdout
