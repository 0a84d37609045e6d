"""Physical values and work get ranges, refused where they are read (issue 16, item 5;
docs/files.md §Ranges)."""

import copy
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from slam5g.cli import EXIT_FILE_ERROR, EXIT_USAGE, main
from slam5g.frontend.memory import BASE_BYTES, PAIR_BYTES, check_memory, peak_bytes
from slam5g.model import limits
from slam5g.model.fields import FormatError, UsageError
from slam5g.model.likelihood_file import parse_likelihood_file
from slam5g.model.measurements import measurements_to_dict, parse_measurements
from slam5g.model.scenario import parse_scenario, read_scenario
from slam5g.model.simulate import seed_stream, simulate, true_trajectory

PAPER = Path(__file__).resolve().parents[2] / "slam5g" / "scenarios" / "paper.toml"
DOC = tomllib.loads(PAPER.read_text())


def edited(edit) -> dict:
    doc = copy.deepcopy(DOC)
    edit(doc)
    return doc


def surfaces(n: int) -> list[dict]:
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return [{"type": "MR", "virtual_anchor": [300 * np.cos(a), 300 * np.sin(a), 40.0]} for a in angles]


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.update(dt=1e300), "dt: found 1e+300, expected a finite number in (0, 3600]"),
        (
            lambda d: d["surfaces"][2].update(virtual_anchor=[1e300, 0.0, 40.0]),
            "surfaces[2], virtual_anchor: found [1e+300, 0.0, 40.0], expected a position with coordinates "
            "within ±1e+06 m",
        ),
        (
            lambda d: d["sensor"].update(detection_probability=1e-300),
            "sensor, detection_probability: found 1e-300, expected a finite number in [0.001, 1]",
        ),
        (
            lambda d: d["sensor"].update(clutter_rate=1e9),
            "sensor, clutter_rate: found 1000000000.0, expected a finite number in [0, 100]",
        ),
        (
            lambda d: d["vehicle"].update(initial_state=[70.0, 0.0, 0.0, 1.57, 1e300, 0.31, 300.0]),
            "vehicle, initial_state, speed: found 1e+300, expected a finite number in [-150, 150]",
        ),
        (
            lambda d: d["vehicle"].update(
                process_noise_std=[1e300, 0.2, 0.001, 0.2], truth_process_noise=True
            ),
            "vehicle, process_noise_std, x: found 1e+300, expected a standard deviation of at most 10000",
        ),
        (
            lambda d: d.update(likelihood={"MR": {"geometric_p": 1e-300}}),
            "likelihood, MR, geometric_p: found 1e-300, expected a finite number in [0.001, 1]",
        ),
        (
            lambda d: d.update(likelihood={"MR": {"min_paths": 1000000}}),
            "likelihood, MR, min_paths: found 1000000, expected a whole number in 1..1000",
        ),
        (
            lambda d: d.update(surfaces=surfaces(1001)),
            "surfaces: found '1001 surfaces and scatterers', expected at most 1000 landmarks",
        ),
        (
            lambda d: d["surfaces"].append(dict(d["surfaces"][1])),
            "surfaces[4], virtual_anchor: found [0.0, 200.0, 40.0], expected a virtual anchor at least "
            "0.001 m from virtual anchor 1 (the same one twice)",
        ),
        (
            lambda d: d.update(
                scatterers=[{"position": [0.0, 0.0, 40.2]}], sensor={**d["sensor"], "visibility_radius": 50.0}
            ),
            "scatterers[0], position: found [0.0, 0.0, 40.2], expected a scatterer at least 1 m from the "
            "base station",
        ),
        (
            lambda d: d["vehicle"].update(prior_std=[0.3, 0.3, 1e-300, 0.3]),
            "vehicle, prior_std, heading: found 1e-300, expected a finite number >= 1e-06",
        ),
        (
            lambda d: d["vehicle"].update(initial_state=[70.0, 0.0, 0.0, 1e300, 22.2, 0.31, 300.0]),
            "vehicle, initial_state, heading: found 1e+300, expected a finite number in [-12.5664, 12.5664]",
        ),
        (
            lambda d: d.update(likelihood={"VR": {"first_path_std": [1e-300, 0.1, 0.1, 0.1, 0.1]}}),
            "likelihood, VR, first_path_std, tau: found 1e-300, expected a finite number >= 1e-09",
        ),
        (
            lambda d: d["sensor"].update(toa_range=[0.0, 1e300]),
            "sensor, toa_range: found [0.0, 1e+300], expected [min, max] within ±1e+07 m",
        ),
    ],
)
def test_nonsense_in_a_scenario_is_refused_where_it_is_read(edit, message):
    with pytest.raises(FormatError) as error:
        parse_scenario(edited(edit), "s.toml")
    assert str(error.value) == f"s.toml: {message}"


def test_a_vehicle_driving_through_the_base_station_is_refused():
    # a straight line from (-10, 0, 0) at 10 m/s passes the BS at the origin after 1 s
    doc = edited(
        lambda d: (
            d["base_station"].update(position=[0.0, 0.0, 0.0]),
            d["vehicle"].update(initial_state=[-10.0, 0.0, 0.0, 0.0, 10.0, 0.0, 300.0]),
        )
    )
    scenario = parse_scenario(doc, "s.toml")
    with pytest.raises(
        FormatError, match=r"at step 3, at the base station.*at least 0.1 m from the base station"
    ):
        true_trajectory(scenario, seed_stream(0, 0))


def test_a_measurement_file_with_too_much_in_a_step_is_refused():
    doc = measurements_to_dict(simulate(replace(read_scenario(PAPER), steps=2), seed_stream(0, 0)))
    many = copy.deepcopy(doc)
    many["steps"][0]["clusters"] = [many["steps"][0]["clusters"][0]] * (limits.MAX_CLUSTERS_PER_STEP + 1)
    with pytest.raises(
        FormatError, match=r"m.json: step 1, clusters: found '1001 clusters', expected at most 1000"
    ):
        parse_measurements(many, "m.json")
    far = copy.deepcopy(doc)
    far["steps"][1]["clusters"][0]["paths"][0][0] = 1e300
    with pytest.raises(FormatError, match=r"step 2, cluster 0, path 0, tau: found 1e\+300"):
        parse_measurements(far, "m.json")


def test_a_likelihood_file_is_held_to_the_same_ranges():
    doc = {"format": "slam5g-likelihood/1", "likelihood": {"VR": {"diffuse_std": 1e300}}}
    with pytest.raises(FormatError, match=r"l.toml: likelihood, VR, diffuse_std: found 1e\+300"):
        parse_likelihood_file(doc, "l.toml")


def test_the_memory_estimate_lies_above_the_measured_peaks():
    # (particles, clusters, traced peak [MiB]) measured on the paper scenario, 6 steps, all paths
    measured = [(100, 9, 4.8), (400, 9, 17.8), (1600, 9, 68.5), (400, 19, 66.9), (400, 39, 311.5)]
    for particles, clusters, mib in measured:
        ratio = peak_bytes(particles, clusters) / (mib * 2**20)
        assert 1.0 < ratio < 3.0, (particles, clusters, ratio)
    assert peak_bytes(2, 10) == 2 * (BASE_BYTES + PAIR_BYTES * 100)


def test_work_that_cannot_fit_is_refused_before_it_starts(tmp_path, capsys):
    with pytest.raises(UsageError, match=r"would need about 7\.9e\+04 GiB, and this machine has"):
        check_memory(10**9, 9, "--particles")
    assert main(["run", "paper", "--particles", "1000000000", "--out", str(tmp_path / "o")]) == EXIT_USAGE
    assert "use fewer particles" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_check_refuses_what_run_would_refuse(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(PAPER.read_text().replace("dt = 0.5", "dt = 1e300"))
    assert main(["check", str(path)]) == EXIT_FILE_ERROR
    assert "dt: found 1e+300" in capsys.readouterr().err
