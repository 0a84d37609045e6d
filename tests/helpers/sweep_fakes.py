"""Fake sweep trials for the tests of the sweep machinery (tests/slam5g/test_sweep_resilience.py).

They live here, on the tests' ``pythonpath``, so Dask's worker processes (which inherit the path)
can unpickle them.  A fake trial logs every start in its folder's ``runs.log`` and, when it ends
well, writes ``done.json``.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from slam5g.model.documents import write_atomic
from slam5g.sweep import TRIALS


@dataclass(frozen=True)
class FakeTrial:
    name: str
    behaviour: str = "ok"  # ok | exit (kills its worker) | hang
    seconds: float = 0.0  # how long an ok trial works


def run_fake(trial: FakeTrial, out: str) -> dict[str, Any]:
    folder = Path(out) / TRIALS / trial.name
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "runs.log", "a", encoding="utf-8") as log:
        log.write(f"{os.getpid()}@{time.time():.2f}\n")
    if trial.behaviour == "exit":
        os._exit(1)
    if trial.behaviour == "hang":
        time.sleep(3600)
    time.sleep(trial.seconds)
    write_atomic(folder / "done.json", json.dumps({"trial": trial.name}))
    return {"trial": trial.name, "ok": True}


def fake_finished(trial: FakeTrial, out: Path) -> bool:
    return (out / TRIALS / trial.name / "done.json").exists()


def runs(out: Path, trial: FakeTrial) -> int:
    """How often the trial was started."""
    log = out / TRIALS / trial.name / "runs.log"
    return len(log.read_text(encoding="utf-8").split()) if log.exists() else 0
