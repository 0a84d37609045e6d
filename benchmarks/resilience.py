"""Kill/resume experiments on ``slam5g sweep`` (issue 16): nothing lost, nothing stale, never a hang.

A small sweep runs once cleanly (the reference).  Then, each ``--repeats`` times, into a fresh
folder:

- **SIGINT** (Ctrl-C) or **SIGKILL** to the sweep at a random moment, then a rerun to completion;
- **worker kills**: SIGKILL to a random Dask worker process of a running sweep, twice, at random
  moments (the sweep reruns the lost trial and finishes on its own);
- **two concurrent sweeps** of the same trials into one folder (between them they must run each
  trial once).

Every outcome must hold each trial's result files once, nothing else (no ``error.txt``, lock or
temporary file), and results equal to the reference's (JSON equal, ignoring the timing fields
``steps[].time_s`` and ``runtime``).  The moments come from a seeded RNG (``--seed``), uniform
over the clean run's trial phase (from its first trial's start to its last result), counted from
the moment the experiment's sweep starts its first trial.  Printed: one row per experiment and repetition, and
the totals; ``--out DIR`` keeps the sweeps and writes the table to ``DIR/resilience.md``.  The
exit code is 1 when any outcome is wrong.

    python benchmarks/resilience.py [--seeds 0:6] [--particles 20] [--steps 4] [--repeats 3]
        [--workers 2] [--seed 16] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from slam5g.locks import LOCK_FILE
from slam5g.results import read_result
from slam5g.sweep import TRIALS, parse_seeds

BACKENDS = ("filter", "smoother")


def sweep_command(args: argparse.Namespace, out: Path) -> list[str]:
    flags = (
        f"--seeds {args.seeds} --likelihood all-paths --backend {','.join(BACKENDS)} "
        f"--particles {args.particles} --steps {args.steps} --workers {args.workers}"
    )
    return [sys.executable, "-m", "slam5g", "sweep", "paper", *flags.split(), "--out", str(out)]


def start(args: argparse.Namespace, out: Path) -> subprocess.Popen:
    return subprocess.Popen(
        sweep_command(args, out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def finish(proc: subprocess.Popen, timeout: float = 600) -> tuple[int, str]:
    """The exit code and the sweep's summary: its notes and its last line, without the folder."""
    stdout, stderr = proc.communicate(timeout=timeout)
    lines = (stdout.strip() or stderr.strip() or "-").splitlines()
    notes = [line.removeprefix("slam5g sweep: ") for line in lines if line.startswith("slam5g sweep: ")]
    return proc.returncode, "; ".join([*notes, lines[-1].split(": ", 1)[-1]])


def comparable(path: Path) -> dict[str, Any]:
    """A result document without its timing fields."""
    doc = json.loads(path.read_text())
    doc.pop("runtime")
    for step in doc["steps"]:
        step.pop("time_s")
    return doc


def outcome(out: Path, reference: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """How a sweep folder compares with the reference: trials present with exactly their result
    files, results equal to the reference's, and the files that should not be there."""
    folders = sorted(p for p in (out / TRIALS).iterdir()) if (out / TRIALS).exists() else []
    files = {f"{p.parent.name}/{p.name}": p for f in folders for p in f.iterdir()}
    results = {k: p for k, p in files.items() if k.split("/")[1].startswith("result-")}
    extra = sorted(set(files) - set(results))
    equal = sum(1 for k, p in results.items() if k in reference and comparable(p) == reference[k])
    return {
        "present": len(results) == len(reference) and set(results) == set(reference),
        "equal": equal,
        "extra": extra,
        "ok": set(results) == set(reference) and equal == len(reference) and not extra,
    }


def torn(out: Path) -> int:
    """Result files of an interrupted sweep that do not read back (must be 0: writes are atomic)."""
    bad = 0
    for path in (out / TRIALS).glob("*/result-*.json") if (out / TRIALS).exists() else []:
        try:
            read_result(path)
        except ValueError:
            bad += 1
    return bad


def workers_of(pid: int) -> list[int]:
    """The Dask worker processes (spawned children) of a sweep process."""
    children = []
    for task in Path(f"/proc/{pid}/task").glob("*"):  # the cluster's threads spawn them
        try:
            children += (task / "children").read_text().split()
        except OSError:
            continue
    found = []
    for child in children:
        try:
            cmd = Path(f"/proc/{child}/cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        if "spawn_main" in cmd and "resource_tracker" not in cmd:
            found.append(int(child))
    return found


def running(out: Path, proc: subprocess.Popen, timeout: float = 600) -> float:
    """Wait until the sweep runs its first trial (a trial lock appears); returns when, from now."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout and proc.poll() is None:
        if list((out / TRIALS).glob(f"*/{LOCK_FILE}")) if (out / TRIALS).exists() else []:
            break
        time.sleep(0.05)
    return time.monotonic() - t0


def interrupted(args, out, reference, sig, moment) -> dict[str, Any]:
    proc = start(args, out)
    started = running(out, proc)
    time.sleep(moment)
    proc.send_signal(sig)
    code, _ = finish(proc)
    before = len(list((out / TRIALS).glob("*/result-*.json"))) if (out / TRIALS).exists() else 0
    partial = torn(out)
    rerun, summary = finish(start(args, out))
    return {
        "signal": f"{signal.Signals(sig).name} at {started:.1f} + {moment:.1f} s",
        "exit": f"{code}, rerun {rerun}",
        "before": before,
        "torn": partial,
        "summary": summary,
        **outcome(out, reference),
    }


def worker_kills(args, out, reference, moments) -> dict[str, Any]:
    proc = start(args, out)
    running(out, proc)
    t0 = time.monotonic()
    killed = []
    for moment in moments:
        time.sleep(max(0.0, moment - (time.monotonic() - t0)))
        pids = workers_of(proc.pid)
        if pids and proc.poll() is None:
            victim = pids[len(killed) % len(pids)]
            os.kill(victim, signal.SIGKILL)
            killed.append(f"+{time.monotonic() - t0:.1f}")
    code, summary = finish(proc)
    return {
        "signal": f"SIGKILL to a worker at {', '.join(killed) or '-'} s",
        "exit": str(code),
        "before": "-",
        "torn": 0,
        "summary": summary,
        **outcome(out, reference),
    }


def concurrent(args, out, reference, trials) -> dict[str, Any]:
    """Two sweeps at once; between them they must run every trial once."""
    procs = [start(args, out), start(args, out)]
    done = [finish(p) for p in procs]
    ran = sum(int(m.group(1)) for _, s in done if (m := re.search(r"(\d+) run,", s)))
    result = outcome(out, reference)
    return {
        "signal": f"two sweeps at once: {ran} trial runs in all",
        "exit": ", ".join(str(c) for c, _ in done),
        "before": "-",
        "torn": 0,
        "summary": " / ".join(s for _, s in done),
        **result,
        "ok": result["ok"] and ran == trials,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0:6")
    parser.add_argument("--particles", type=int, default=20)
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=16, help="seed of the random moments")
    parser.add_argument("--out", help="keep the sweeps and the table here")
    args = parser.parse_args()
    trials = len(parse_seeds(args.seeds))
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="slam5g-resilience-"))
    shutil.rmtree(root, ignore_errors=True)
    root.mkdir(parents=True)
    rng = np.random.default_rng(args.seed)

    t0 = time.monotonic()
    proc = start(args, root / "clean")
    first = running(root / "clean", proc)
    first_at = time.time()
    code, summary = finish(proc)
    clean_s = time.monotonic() - t0
    if code != 0:
        print(f"resilience: the clean sweep failed ({code}): {summary}", file=sys.stderr)
        return 1
    written = list((root / "clean" / TRIALS).glob("*/result-*.json"))
    reference = {f"{p.parent.name}/{p.name}": comparable(p) for p in written}
    # the trials' part of the run, from the first trial's start to the last result: the moments
    span = max(p.stat().st_mtime for p in written) - first_at
    rows = []
    for r in range(args.repeats):
        for sig in (signal.SIGINT, signal.SIGKILL):
            moment = float(rng.uniform(0.0, span))
            name = f"{signal.Signals(sig).name.lower()}-{r}"
            rows.append((name, interrupted(args, root / name, reference, sig, moment)))
        moments = sorted(float(m) for m in rng.uniform(0.0, span, size=2))
        rows.append((f"worker-{r}", worker_kills(args, root / f"worker-{r}", reference, moments)))
        rows.append((f"concurrent-{r}", concurrent(args, root / f"concurrent-{r}", reference, trials)))

    lines = [
        f"Sweep: paper, seeds {args.seeds} ({trials} trials x {len(BACKENDS)} backends = "
        f"{len(reference)} result files), {args.particles} particles, {args.steps} steps, "
        f"{args.workers} workers; clean run {clean_s:.1f} s, its first trial at {first:.1f} s; moments "
        f"(seeded {args.seed}) uniform over the trials' {span:.1f} s, after the first trial starts.",
        "",
        "| experiment | what | exit codes | results before rerun | torn | trials present once | "
        "equal to clean | other files | last summary |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, row in rows:
        lines.append(
            f"| {name} | {row['signal']} | {row['exit']} | {row['before']} | {row['torn']} | "
            f"{'yes' if row['present'] else 'NO'} | {row['equal']}/{len(reference)} | "
            f"{', '.join(row['extra']) or '-'} | {row['summary']} |"
        )
    good = sum(1 for _, row in rows if row["ok"] and row["torn"] == 0)
    lines += ["", f"{good}/{len(rows)} experiments: every trial present once, equal to the clean run."]
    text = "\n".join(lines)
    print(text)
    if args.out:
        (root / "resilience.md").write_text(text + "\n")
    else:
        shutil.rmtree(root, ignore_errors=True)
    return 0 if good == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
