"""Hostile inputs: a few hundred generated bad or edge-case files and flags, each run as a
``slam5g`` command in its own process under a time and a memory cap (docs/files.md §Ranges).

Every case says what it expects: ``refuse`` (nonsense: the command must exit 1 or 2 with one
line), ``accept`` (a legitimate edge case: exit 0) or ``any`` (either, but cleanly).  A case
fails when the command prints a traceback, hangs past the time cap, dies by a signal (the
memory cap included), prints more than one error line, ends in an internal error (exit 3), or
exits 0 on nonsense (silently accepted).  Prints one table by input kind and the failures; exits
1 when there is any.

    python benchmarks/hostile.py [--sample N] [--jobs J] [--timeout S] [--memory-gib G]

``--sample N`` runs N cases drawn with a fixed seed (the CI smoke run); the whole set by
default.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import random
import resource
import subprocess
import sys
import tempfile
import time
import tomllib
from collections import Counter
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from slam5g.model.estimator import ESTIMATOR_FORMAT, estimator_to_dict
from slam5g.model.scenario import read_scenario
from slam5g.model.toml_writer import dumps

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "slam5g" / "scenarios" / "paper.toml"
KIM = ROOT / "slam5g" / "scenarios" / "kim2020.toml"
#: Values no numeric field may hold, and values that are edge cases of some fields.
NONSENSE = (math.nan, math.inf, -math.inf, 1e300, -1e300, "x", True, [], {})
EDGES = (0, -1, 1e-300, 2**63)
SMALL_RUN = ["--particles", "20", "--steps", "3"]
#: The problems the table counts in columns of their own.
COUNTED = ("traceback", "hang (time cap)", "internal error", "nonsense accepted")


@dataclass(frozen=True)
class Case:
    """One hostile input: the files to create, the command's arguments, what it expects."""

    kind: str
    name: str
    args: tuple[str, ...]
    expect: str  # refuse | accept | any
    files: dict[str, bytes] = field(default_factory=dict)


@dataclass(frozen=True)
class Outcome:
    case: Case
    status: int | None  # None: timed out
    stderr: str
    seconds: float

    @property
    def problem(self) -> str | None:
        """What went wrong, or None."""
        if self.status is None:
            return "hang (time cap)"
        if "Traceback (most recent call last)" in self.stderr:
            return "traceback"
        if self.status < 0:
            return f"killed by signal {-self.status}"
        if self.status == 3:
            return "internal error"
        if self.status not in (0, 1, 2):
            return f"exit {self.status}"
        lines = [line for line in self.stderr.splitlines() if line.strip()]
        errors = [line for line in lines if ": warning: " not in line]
        if len(errors) > 1 or (errors and not errors[0].startswith("slam5g")):
            return f"{len(errors)} lines on stderr" if len(errors) > 1 else "an error line not from slam5g"
        if self.case.expect == "refuse" and self.status == 0:
            return "nonsense accepted"
        if self.case.expect == "accept" and self.status != 0:
            return "edge case refused"
        if self.status != 0 and not errors:
            return "failure without an error line"
        return None


# -- writing documents with values no writer would produce ---------------------------------------

_LITERALS = {"__nan__": "nan", "__inf__": "inf", "__-inf__": "-inf", "__{}__": "{}"}


def _tomlable(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return "__nan__" if math.isnan(x) else "__inf__" if x > 0 else "__-inf__"
    if isinstance(x, dict):
        return {k: _tomlable(v) for k, v in x.items()} if x else "__{}__"
    if isinstance(x, list):
        return [_tomlable(v) for v in x]
    return x


def toml_bytes(doc: dict[str, Any]) -> bytes:
    """TOML with NaN and infinities as TOML writes them (``nan``, ``inf``); empty tables inline."""
    text = dumps(_tomlable(doc))
    for marker, literal in _LITERALS.items():
        text = text.replace(f'"{marker}"', literal)
    return text.encode()


def json_bytes(doc: Any) -> bytes:
    """JSON with NaN and infinities as Python writes them (``NaN``, ``Infinity``)."""
    return json.dumps(doc, allow_nan=True).encode()


def leaves(doc: Any, path: tuple = ()) -> Iterator[tuple]:
    """Paths to every number (and bool) of a document."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from leaves(v, (*path, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from leaves(v, (*path, i))
    elif isinstance(doc, int | float) and not isinstance(doc, bool):
        yield path


def with_value(doc: Any, path: tuple, value: Any) -> Any:
    out = copy.deepcopy(doc)
    target = out
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    return out


def rotation(values: tuple, i: int, n: int) -> list:
    """``n`` of ``values`` for the ``i``-th field, spread so that every value meets every kind of
    field over the whole set."""
    step = max(1, len(values) // n)
    return [values[(i + j * step) % len(values)] for j in range(n)]


def label(path: tuple) -> str:
    return ".".join(str(p) for p in path)


# -- the cases -----------------------------------------------------------------------------------


def scenario_cases() -> list[Case]:
    """Every number of the two shipped scenarios replaced by nonsense and by edge values; the
    scenario is checked, and (for the edge values of the paper scenario) run."""
    out = []
    for source, per_leaf in ((PAPER, 3), (KIM, 2)):
        doc = tomllib.loads(source.read_text())
        for i, path in enumerate(leaves(doc)):
            for value in rotation(NONSENSE, i, per_leaf):
                mutated = toml_bytes(with_value(doc, path, value))
                name = f"{source.stem}:{label(path)}={value!r}"
                out.append(Case("scenario", name, ("check", "s.toml"), "refuse", {"s.toml": mutated}))
            if source == PAPER:
                (value,) = rotation(EDGES, i, 1)
                mutated = toml_bytes(with_value(doc, path, value))
                name = f"{source.stem}:{label(path)}={value!r} (run)"
                args = ("run", "s.toml", *SMALL_RUN, "--likelihood", "specular", "--out", "o")
                out.append(Case("scenario run", name, args, "any", {"s.toml": mutated}))
    paper = tomllib.loads(PAPER.read_text())
    structural: list[tuple[str, Callable[[dict], None], str]] = [
        ("no surfaces", lambda d: d.pop("surfaces"), "accept"),
        ("no clutter", lambda d: d["sensor"].update(clutter_rate=0.0), "accept"),
        ("p_D = 1", lambda d: d["sensor"].update(detection_probability=1.0), "accept"),
        ("LOS blocked throughout", lambda d: d["sensor"].update(los_blocked=[[1, 40]]), "accept"),
        ("one step", lambda d: d.update(steps=1), "accept"),
        ("a surface twice", lambda d: d["surfaces"].append(dict(d["surfaces"][0])), "refuse"),
        (
            "1000 surfaces",
            lambda d: d.update(
                surfaces=[dict(d["surfaces"][1], virtual_anchor=[0.0, 200.0 + i, 40.0]) for i in range(1001)]
            ),
            "refuse",
        ),
        ("an unknown field", lambda d: d.update(colour="red"), "refuse"),
        ("no vehicle", lambda d: d.pop("vehicle"), "refuse"),
        ("a VA at the BS", lambda d: d["surfaces"][0].update(virtual_anchor=[0.0, 0.0, 40.0]), "refuse"),
        (
            "a scatterer at the BS",
            lambda d: d.update(
                scatterers=[{"position": [0.0, 0.0, 40.0]}], sensor={**d["sensor"], "visibility_radius": 50.0}
            ),
            "refuse",
        ),
        (
            "truth noise 1e300",
            lambda d: d["vehicle"].update(
                truth_process_noise=True, process_noise_std=[1e300, 1e300, 1.0, 1.0]
            ),
            "refuse",
        ),
        (
            "a vehicle through the BS",
            lambda d: (
                d["base_station"].update(position=[0.0, 0.0, 0.0]),
                d["vehicle"].update(initial_state=[-10.0, 0.0, 0.0, 0.0, 10.0, 0.0, 300.0]),
            ),
            "refuse",
        ),
    ]
    for name, edit, expect in structural:
        mutated = copy.deepcopy(paper)
        edit(mutated)
        steps = () if name == "one step" else ("--steps", "3")
        args = ("run", "s.toml", "--particles", "20", *steps, "--out", "o")
        out.append(Case("scenario run", name, args, expect, {"s.toml": toml_bytes(mutated)}))
    raw = PAPER.read_bytes()
    for name, data, expect in [
        ("a byte-order mark", b"\xef\xbb\xbf" + raw, "accept"),
        ("empty", b"", "refuse"),
        ("binary", bytes(range(256)) * 4, "refuse"),
        ("truncated", raw[: len(raw) // 2], "refuse"),
        ("a key twice", raw + b"\nsteps = 3\n", "refuse"),
        ("Latin-1", raw.replace(b"paper", "papér".encode("latin-1")), "refuse"),
    ]:
        out.append(Case("scenario", name, ("check", "s.toml"), expect, {"s.toml": data}))
    return out


def _simulated(tmp: Path, scenario: str = "paper", steps: int = 3) -> dict[str, Any]:
    path = tmp / f"{scenario}.json"
    subprocess.run(
        [sys.executable, "-m", "slam5g", "simulate", scenario, "--steps", str(steps), "--out", str(path)],
        check=True,
        capture_output=True,
    )
    return json.loads(path.read_text())


def measurement_cases(tmp: Path) -> list[Case]:
    doc = _simulated(tmp)
    targets = [("dt",), ("base_station", 0), ("steps", 0, "k")]
    targets += [("steps", 1, "clusters", 0, "paths", 0, j) for j in range(5)]
    targets += [("truth", "trajectory", 0, j) for j in range(7)]
    targets += [("truth", "landmarks", 1, "virtual_anchor", 0)]
    out = []
    for i, path in enumerate(targets):
        for value in rotation(NONSENSE, i, 3):
            name = f"{label(path)}={value!r}"
            data = json_bytes(with_value(doc, path, value))
            out.append(Case("measurements", name, ("check", "m.json"), "refuse", {"m.json": data}))
    run = ("run", "paper", "--measurements", "m.json", "--particles", "20", "--out", "o")
    structural: list[tuple[str, Any, str]] = [
        ("no clusters in a step", with_value(doc, ("steps", 1, "clusters"), []), "accept"),
        ("no steps", with_value(doc, ("steps",), []), "refuse"),
        ("a cluster without paths", with_value(doc, ("steps", 1, "clusters", 0, "paths"), []), "refuse"),
        (
            "1001 clusters",
            with_value(doc, ("steps", 1, "clusters"), doc["steps"][1]["clusters"][:1] * 1001),
            "refuse",
        ),
        ("another dt", with_value(doc, ("dt",), 1.0), "refuse"),
        ("no truth", {k: v for k, v in doc.items() if k != "truth"}, "accept"),
    ]
    for name, mutated, expect in structural:
        out.append(Case("measurements run", name, run, expect, {"m.json": json_bytes(mutated)}))
    out.append(
        Case(
            "measurements run",
            "of another scenario",
            run,
            "accept",
            {"m.json": json_bytes(_simulated(tmp, "kim2020"))},
        )
    )
    raw = json_bytes(doc)
    for name, data, expect in [
        ("a byte-order mark", b"\xef\xbb\xbf" + raw, "accept"),
        ("a key twice", raw[:-1] + b', "dt": 0.5}', "refuse"),
        ("nested too deeply", b"[" * 100_000, "refuse"),
        ("1e400", raw.replace(b'"dt": 0.5', b'"dt": 1e400'), "refuse"),
        ("truncated", raw[: len(raw) // 2], "refuse"),
    ]:
        out.append(Case("measurements", name, ("check", "m.json"), expect, {"m.json": data}))
    return out


def likelihood_cases() -> list[Case]:
    doc = {
        "format": "slam5g-likelihood/1",
        "likelihood": {
            "MR": {"min_paths": 2, "geometric_p": 0.5, "diffuse_mean": 0.6, "diffuse_std": 0.4},
            "VR": {
                "first_path_bias": [0.0, 0.0, 0.0, 0.0, 0.0],
                "first_path_std": [0.1, 0.01, 0.01, 0.01, 0.01],
            },
        },
    }
    out = []
    for i, path in enumerate(leaves(doc)):
        for value in rotation((*NONSENSE, 0, -1, 1e-300, 10**6), i, 4):
            data = toml_bytes(with_value(doc, path, value))
            spread = any(p in ("first_path_std", "diffuse_std", "geometric_p") for p in path)
            expect = "any" if value in (0, -1) or (value == 1e-300 and not spread) else "refuse"
            out.append(
                Case("likelihood", f"{label(path)}={value!r}", ("check", "l.toml"), expect, {"l.toml": data})
            )
    return out


def estimator_cases() -> list[Case]:
    """Every number of the paper scenario's estimator configuration (a ``slam5g-estimator/1``
    file) replaced by nonsense (checked) and by edge values (run with it)."""
    config = read_scenario(PAPER).estimator
    doc = {"format": ESTIMATOR_FORMAT, **estimator_to_dict(config)}
    out = []
    for i, path in enumerate(leaves(doc)):
        for value in rotation(NONSENSE, i, 2):
            data = toml_bytes(with_value(doc, path, value))
            out.append(
                Case("estimator", f"{label(path)}={value!r}", ("check", "e.toml"), "refuse", {"e.toml": data})
            )
        (value,) = rotation(EDGES, i, 1)
        data = toml_bytes(with_value(doc, path, value))
        args = ("run", "paper", "--estimator", "e.toml", *SMALL_RUN, "--likelihood", "specular", "--out", "o")
        out.append(Case("estimator run", f"{label(path)}={value!r} (run)", args, "any", {"e.toml": data}))
    return out


def result_cases(tmp: Path) -> list[Case]:
    out_dir = tmp / "r"
    run = "run paper --particles 20 --steps 3 --likelihood specular --backend filter --out".split()
    subprocess.run([sys.executable, "-m", "slam5g", *run, str(out_dir)], check=True, capture_output=True)
    doc = json.loads((out_dir / "result-filter-specular.json").read_text())
    out = []
    targets = [
        ("steps", 0, "vehicle", 0),
        ("steps", 1, "vehicle_cov", 0, 0),
        ("steps", 1, "vehicle_cov", 0, 1),
        ("final", "trajectory", 2, 6),
        ("runtime", "total_s"),
    ]
    for i, path in enumerate(targets):
        for value in rotation(NONSENSE, i, 4):
            data = json_bytes(with_value(doc, path, value))
            out.append(
                Case(
                    "result",
                    f"{label(path)}={value!r}",
                    ("evaluate", "r.json", "--out", "m.json"),
                    "refuse",
                    {"r.json": data},
                )
            )
    indefinite = copy.deepcopy(doc)
    indefinite["steps"][1]["vehicle_cov"][2][2] = -1.0
    evaluate = ("evaluate", "r.json", "--out", "m.json")
    for name, document, expect in (
        ("an indefinite covariance", indefinite, "refuse"),
        ("a valid result", doc, "accept"),
    ):
        out.append(Case("result", name, evaluate, expect, {"r.json": json_bytes(document)}))
    return out


def flag_cases() -> list[Case]:
    run = ("run", "paper", "--steps", "3")
    cases: list[tuple[tuple[str, ...], str]] = [
        ((*run, "--particles", v), "refuse") for v in ("0", "-1", "abc", "1e3", "1000000000")
    ]
    cases += [
        (("run", "paper", "--particles", "20", "--steps", v), "refuse")
        for v in ("0", "-1", "41", "1000000000", "x")
    ]
    cases += [((*run, "--particles", "20", "--seed", v), "refuse") for v in ("-1", "abc", "1.5")]
    cases += [((*run, "--particles", "20", "--seed", "100000000000000000000"), "any")]
    cases += [((*run, "--particles", "20", "--out", v), "refuse") for v in ("", ".")]
    cases += [((*run, "--particles", "20", "--backend", v), "refuse") for v in ("", "x", "filter,")]
    cases += [((*run, "--particles", "20", "--likelihood", v), "refuse") for v in ("", "x")]
    cases += [((*run, "--particles", "20", "--hypotheses", v), "refuse") for v in ("0", "-1", "x")]
    cases += [
        ((*run, "--particles", "20", "--likelihood-table", v), "refuse") for v in ("", "nope.toml", "nope")
    ]
    cases += [
        (("run", "nope"), "refuse"),
        (("run", ""), "refuse"),
        (("check",), "refuse"),
        (("check", "nope.json"), "refuse"),
    ]
    cases += [
        (("sweep", "paper", "--seeds", v, "--out", "sw"), "refuse") for v in ("5:1", "x", "", "-1:2", "1:1")
    ]
    cases += [(("sweep", "paper", "--seeds", "0:1", "--backend", "", "--out", "sw"), "refuse")]
    cases += [
        (("calibrate", "paper", "--seeds", "0:1", "--out", v), "refuse") for v in ("t.txt", "", ".toml")
    ]
    cases += [
        (("report", "nowhere"), "refuse"),
        (("evaluate", "nope.json"), "refuse"),
        (("compare", "--out", "c"), "refuse"),
    ]
    cases += [
        (("simulate", "paper", "--steps", "3", "--out", v), "refuse") for v in ("", "no/such/dir/m.json")
    ]
    cases += [
        (
            ("simulate", "paper", "--steps", "2", "--plot-step", "5", "--plot", "p.png", "--out", "m.json"),
            "refuse",
        )
    ]
    return [Case("flags", " ".join(args), args, expect) for args, expect in cases]


def all_cases(tmp: Path) -> list[Case]:
    return (
        scenario_cases()
        + measurement_cases(tmp)
        + likelihood_cases()
        + estimator_cases()
        + result_cases(tmp)
        + flag_cases()
    )


# -- running them --------------------------------------------------------------------------------


def _limits(memory_bytes: int) -> Callable[[], None]:
    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))
        os.setsid()  # its own process group, so that a timeout can stop it whole

    return apply


def run_case(case: Case, timeout: float, memory_bytes: int) -> Outcome:
    with tempfile.TemporaryDirectory(prefix="hostile-") as tmp:
        for name, data in case.files.items():
            (Path(tmp) / name).write_bytes(data)
        start = time.perf_counter()
        process = subprocess.Popen(
            [sys.executable, "-m", "slam5g", *case.args],
            cwd=tmp,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=_limits(memory_bytes),
        )
        try:
            _, err = process.communicate(timeout=timeout)
            status: int | None = process.returncode
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, 9)
            _, err = process.communicate()
            status = None
        return Outcome(case, status, err, time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sample", type=int, default=None, help="run N cases drawn with a fixed seed")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--timeout", type=float, default=120.0, help="time cap per case [s]")
    parser.add_argument("--memory-gib", type=float, default=4.0, help="memory cap per case [GiB]")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="hostile-inputs-") as tmp:
        cases = all_cases(Path(tmp))
    if args.sample is not None and args.sample < len(cases):
        cases = random.Random(0).sample(cases, args.sample)
    memory = int(args.memory_gib * 2**30)
    start = time.perf_counter()
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        outcomes = list(pool.map(lambda c: run_case(c, args.timeout, memory), cases))
    wall = time.perf_counter() - start
    kinds = sorted({o.case.kind for o in outcomes})
    print(
        f"# Hostile inputs: {len(outcomes)} cases in {wall:.0f} s ({args.jobs} at a time, "
        f"caps {args.timeout:g} s and {args.memory_gib:g} GiB each)\n"
    )
    columns = ["input", "cases", "refused (exit 1/2)", "accepted (exit 0)", *COUNTED, "other problems"]
    print("| " + " | ".join(columns) + " |")
    print("|---" * len(columns) + "|")
    for kind in [*kinds, "all"]:
        group = [o for o in outcomes if kind in ("all", o.case.kind)]
        problems = Counter(o.problem for o in group)
        other = sum(n for p, n in problems.items() if p is not None and p not in COUNTED)
        cells = [kind, len(group), sum(o.status in (1, 2) for o in group), sum(o.status == 0 for o in group)]
        cells += [problems[p] for p in COUNTED] + [other]
        print("| " + " | ".join(str(c) for c in cells) + " |")
    failures = [o for o in outcomes if o.problem]
    slowest = max(outcomes, key=lambda o: o.seconds)
    print(f"\nslowest case: {slowest.case.kind}: {slowest.case.name} ({slowest.seconds:.1f} s)")
    for o in failures:
        last = o.stderr.strip().splitlines()[-1] if o.stderr.strip() else ""
        print(f"FAIL {o.problem}: {o.case.kind}: {o.case.name} (exit {o.status}): {last[:300]}")
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
