import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from slam5g.catalog import load_scenario, shipped_names
from slam5g.cli import main
from slam5g.model.measurements import read_measurements

ROOT = Path(__file__).resolve().parents[2]


def test_shipped_scenarios_are_package_data():
    assert set(shipped_names()) >= {"paper", "kim2020"}
    assert load_scenario("paper").name == "paper" and load_scenario("kim2020").name == "kim2020"


def test_simulate_writes_measurements_and_a_picture(tmp_path, capsys):
    out, png = tmp_path / "m.json", tmp_path / "m.png"
    assert (
        main(["simulate", "paper", "--seed", "1", "--steps", "5", "--out", str(out), "--plot", str(png)]) == 0
    )
    m = read_measurements(out)
    assert len(m.steps) == 5 and m.truth is not None and len(m.truth.landmarks) == 4
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    printed = capsys.readouterr().out
    assert "5 steps of scenario 'paper', seed 1" in printed and "clutter" in printed


def test_simulate_is_reproducible_by_seed(tmp_path):
    for name, seed in (("a", "3"), ("b", "3"), ("c", "4")):
        assert (
            main(["simulate", "--seed", seed, "--steps", "4", "--out", str(tmp_path / f"{name}.json")]) == 0
        )
    a, b, c = (json.loads((tmp_path / f"{n}.json").read_text()) for n in "abc")
    assert a == b and a != c


def test_simulate_a_scenario_file(tmp_path):
    path = ROOT / "tests" / "data" / "scenarios" / "six_surfaces.toml"
    assert (
        main(["simulate", str(path), "--out", str(tmp_path / "m.json"), "--plot", str(tmp_path / "p.png")])
        == 0
    )
    assert len(read_measurements(tmp_path / "m.json").truth.landmarks) == 6


def test_check_reports_each_file(tmp_path, capsys):
    main(["simulate", "--steps", "2", "--out", str(tmp_path / "m.json")])
    bad = tmp_path / "bad.toml"
    bad.write_text(
        (ROOT / "slam5g" / "scenarios" / "paper.toml").read_text().replace("dt = 0.5", "dt = -0.5")
    )
    lik = tmp_path / "l.toml"
    lik.write_text('format = "slam5g-likelihood/1"\n[likelihood.VR]\ngeometric_p = 0.3\n')
    capsys.readouterr()
    files = [
        str(tmp_path / "m.json"),
        str(ROOT / "slam5g" / "scenarios" / "kim2020.toml"),
        str(lik),
        str(bad),
    ]
    assert main(["check", *files]) == 1
    out, err = capsys.readouterr()
    assert out.count("valid") == 3 and "slam5g-likelihood/1" in out
    assert err.strip() == f"slam5g check: {bad}: dt: found -0.5, expected a finite number in (0, 3600]"
    assert main(["check", *files[:3]]) == 0


def test_check_rejects_an_unknown_format(tmp_path, capsys):
    path = tmp_path / "x.json"
    path.write_text('{"format": "slam5g-result/9"}')
    assert main(["check", str(path)]) == 1
    assert "format: found 'slam5g-result/9', expected one of slam5g-scenario/1" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["simulate", "nowhere", "--out", "x.json"],
            "SCENARIO: found 'nowhere', expected a TOML file or one of",
        ),
        (
            ["simulate", "missing/file.toml", "--out", "x.json"],
            "missing/file.toml: found a file that cannot be read",
        ),
        (["simulate", "--steps", "41", "--out", "x.json"], "--steps is 41, expected 1..40"),
        (["simulate", "--out", "no/such/dir/x.json"], "No such file or directory"),
    ],
)
def test_errors_are_one_line(args, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(args) != 0
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_bad_arguments_exit_with_usage(capsys):
    with pytest.raises(SystemExit) as e:
        main(["simulate", "--seed", "-3", "--out", "x.json"])
    assert e.value.code == 2
    assert "expected a non-negative whole number" in capsys.readouterr().err.strip().splitlines()[-1]


def test_python_dash_m_is_the_same_command(tmp_path):
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "slam5g",
            "simulate",
            "kim2020",
            "--steps",
            "2",
            "--out",
            str(tmp_path / "m.json"),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    assert "2 steps of scenario 'kim2020'" in run.stdout


@pytest.mark.parametrize(
    ("raised", "status", "words"),
    [
        (np.linalg.LinAlgError("Matrix is not positive definite"), 3, "internal error: LinAlgError: Matrix"),
        (RuntimeError("Indeterminant linear system\ndetected while working near variable x3"), 3, "x3"),
        (KeyError("hypotheses"), 3, "internal error: KeyError: 'hypotheses'"),
        (KeyboardInterrupt(), 130, "slam5g run: interrupted"),
    ],
)
def test_failures_that_are_not_the_users_are_internal_errors(monkeypatch, capsys, raised, status, words):
    """A numerical failure (LinAlgError is a ValueError) is not a usage error; one line each."""
    import slam5g.pipeline

    def fail(*args, **kwargs):
        raise raised

    monkeypatch.setattr(slam5g.pipeline, "run", fail)
    monkeypatch.delenv("SLAM5G_DEBUG", raising=False)
    assert main(["run", "--steps", "2"]) == status
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert (words in err) if status == 130 else (words in err and "SLAM5G_DEBUG=1" in err)
    monkeypatch.setenv("SLAM5G_DEBUG", "1")
    with pytest.raises(type(raised)):
        main(["run", "--steps", "2"])


def test_user_errors_found_late_are_still_usage_errors(tmp_path, capsys):
    """Errors that only the measurements or the estimator file reveal: one line, exit 2, and
    nothing run or written first."""
    from dataclasses import replace

    from slam5g.model.estimator import write_estimator
    from slam5g.model.measurements import Cluster, Measurements, Step, write_measurements

    scenario = load_scenario("paper")
    estimator = tmp_path / "e.toml"
    write_estimator(replace(scenario.estimator, dt=0.25), estimator)
    out = tmp_path / "out"
    assert main(["run", "--estimator", str(estimator), "--steps", "2", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "scenario 'paper': dt: found 0.5, expected 0.25 (the estimator configuration's" in err
    assert not out.exists()
    main(["simulate", "--steps", "2", "--out", str(tmp_path / "m.json")])
    m = read_measurements(tmp_path / "m.json")
    blind = Measurements(
        m.dt, m.base_station, tuple(Step(s.k, tuple(Cluster(c.paths) for c in s.clusters)) for s in m.steps)
    )
    write_measurements(blind, tmp_path / "blind.json")
    capsys.readouterr()
    argv = [
        "run",
        "--measurements",
        str(tmp_path / "blind.json"),
        "--associations",
        "truth",
        "--out",
        str(out),
    ]
    assert main([*argv, "--backend", "smoother"]) == 2
    assert "--associations truth needs the measurements' truth and a source label" in capsys.readouterr().err
    assert not out.exists()


def test_data_the_filter_cannot_explain_is_a_data_error(tmp_path, capsys, monkeypatch):
    """No clutter and only smooth walls: the rough walls' multi-path clusters have no
    explanation (a FilterError), which is the data's or the configuration's fault, not a bug."""
    monkeypatch.delenv("SLAM5G_DEBUG", raising=False)
    doc = (Path(__file__).parents[2] / "slam5g" / "scenarios" / "paper.toml").read_text()
    path = tmp_path / "s.toml"
    path.write_text(doc + '\n[estimator]\nclutter_rate = 0.0\ntypes = ["SM"]\n')
    assert main(["run", str(path), "--known-vehicle", "--steps", "2", "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert "no association of its" in err and "internal error" not in err and len(err.splitlines()) == 1


def test_slam5g_debug_0_is_off(monkeypatch, capsys):
    monkeypatch.setenv("SLAM5G_DEBUG", "0")
    assert main(["run", "--steps", "99"]) == 2
    assert "Traceback" not in capsys.readouterr().err
