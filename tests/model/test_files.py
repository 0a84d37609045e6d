import copy
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from slam5g.model.environment import Scatterer
from slam5g.model.fields import FormatError, Place
from slam5g.model.likelihood import TABLE_I, FragmentModel
from slam5g.model.likelihood_file import (
    overrides_to_tables,
    parse_likelihood,
    parse_likelihood_file,
    parse_likelihood_tables,
    read_likelihood,
)
from slam5g.model.measurements import (
    measurements_to_dict,
    parse_measurements,
    read_measurements,
    write_measurements,
)
from slam5g.model.scenario import parse_scenario, read_scenario, scenario_to_dict, write_scenario
from slam5g.model.simulate import seed_stream, simulate
from slam5g.model.toml_writer import dumps

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "slam5g" / "scenarios" / "paper.toml"
KIM = ROOT / "slam5g" / "scenarios" / "kim2020.toml"


def test_paper_scenario_has_the_spec_defaults():
    s = read_scenario(PAPER)
    assert (s.name, s.steps, s.dt, s.base_station) == ("paper", 40, 0.5, (0.0, 0.0, 40.0))
    assert s.vehicle.initial_state == (70.7285, 0.0, 0.0, math.pi / 2, 22.22, math.pi / 10, 300.0)
    assert s.vehicle.process_noise_std == (0.2, 0.2, 0.001, 0.2)
    assert s.vehicle.prior_offset == (0.9, 0.9, 0.09, 0.9) and s.vehicle.prior_std == (0.3, 0.3, 0.03, 0.3)
    assert s.sensor.detection_probability == 0.9 and s.sensor.clutter.rate == 1.0
    assert s.sensor.clutter.toa_range == (0.0, 600.0)
    assert [(x.type, x.virtual_anchor) for x in s.surfaces] == [
        ("SM", (200.0, 0.0, 40.0)),
        ("MR", (0.0, 200.0, 40.0)),
        ("VR", (-200.0, 0.0, 40.0)),
        ("MR", (0.0, -200.0, 40.0)),
    ]
    assert s.scatterers == () and s.likelihood == TABLE_I


def test_kim2020_scenario():
    s = read_scenario(KIM)
    assert [x.type for x in s.surfaces] == ["SM"] * 4
    assert [x.position[:2] for x in s.scatterers] == [
        (65.0, 65.0),
        (-65.0, 65.0),
        (-65.0, -65.0),
        (65.0, -65.0),
    ]
    assert all(0 <= x.position[2] <= 40 for x in s.scatterers)
    assert s.sensor.visibility_radius == 50.0 and s.sensor.clutter.toa_range == (0.0, 200.0)
    for t in ("BS", "SM", "SP"):
        assert s.likelihood[t].first_path_std == (0.1, 0.01, 0.01, 0.01, 0.01)
    assert s.likelihood["MR"] == TABLE_I["MR"]


def test_scenario_round_trip(tmp_path):
    s = read_scenario(KIM)
    s = replace(
        s,
        sensor=replace(s.sensor, los_blocked=((15, 25), (30, 30))),
        vehicle=replace(s.vehicle, truth_process_noise=True),
        likelihood=s.likelihood.with_fields("VR", min_paths=3, diffuse_std=0.25),
        scatterers=(*s.scatterers, Scatterer((1e-05, -0.0, 123456.789125))),
    )
    write_scenario(s, tmp_path / "s.toml")
    assert read_scenario(tmp_path / "s.toml") == s


def test_toml_writer_round_trips_through_tomllib():
    import tomllib

    doc = {
        "a": 1,
        "b": 1e-300,
        "c": 'q"uo\\te\n',
        "d": [[1, 2], [3.5, -0.0]],
        "e": True,
        "t": {"x": [1.0], "u": {"deep": "y"}},
        "l": [{"p": 1}, {"p": 2, "q": {"r": 3}}],
    }
    assert tomllib.loads(dumps(doc)) == doc
    with pytest.raises(TypeError):
        dumps({"x": math.nan})


def test_measurements_round_trip(tmp_path):
    m = simulate(read_scenario(KIM), seed_stream(1, 0))
    write_measurements(m, tmp_path / "m.json")
    back = read_measurements(tmp_path / "m.json")
    assert measurements_to_dict(back) == measurements_to_dict(m)
    assert list(tmp_path.iterdir()) == [tmp_path / "m.json"], "no temporary file remains"
    first = m.steps[0].clusters[0].paths
    np.testing.assert_array_equal(back.steps[0].clusters[0].paths, first)


def test_reader_sorts_paths_and_wraps_azimuths():
    doc = {
        "format": "slam5g-measurements/1",
        "dt": 0.5,
        "base_station": [0, 0, 40],
        "steps": [{"k": 1, "clusters": [{"paths": [[20, 7.0, 0, -4.0, 0.1], [10, 0, 0, 0, 0]]}]}],
    }
    paths = parse_measurements(doc, "m.json").steps[0].clusters[0].paths
    np.testing.assert_allclose(paths[:, 0], [10, 20])
    np.testing.assert_allclose(paths[1, [1, 3]], [7.0 - 2 * np.pi, -4.0 + 2 * np.pi])


def test_likelihood_file(tmp_path):
    path = tmp_path / "l.toml"
    path.write_text(
        'format = "slam5g-likelihood/1"\n[likelihood.MR]\ngeometric_p = 0.4\n'
        "[likelihood.SM]\nfirst_path_std = [0.02, 0.003, 0.003, 0.003, 0.003]\n"
    )
    model, provenance = read_likelihood(path).model, read_likelihood(path).provenance
    assert model["MR"].geometric_p == 0.4 and model["MR"].min_paths == 2
    assert model["SM"].first_path_std[0] == 0.02 and model["VR"] == TABLE_I["VR"]
    assert provenance is None


def test_a_calibrated_likelihood_file_says_where_it_came_from(tmp_path):
    path = tmp_path / "l.toml"
    head = 'format = "slam5g-likelihood/1"\n[likelihood.MR]\ngeometric_p = 0.4\n[calibration]\n'
    fields = 'scenario = "paper"\nseeds = "0:20"\npositions = 0\nreport = "r.json"\nversion = "0.1"\n'
    path.write_text(head + fields + 'channel = "phy"\nphy = "8f5e5dc8708181bf"\n')
    provenance = read_likelihood(path).provenance
    assert provenance.channel == "phy" and provenance.phy == "8f5e5dc8708181bf" and provenance.seeds == "0:20"
    path.write_text(head + fields + 'channel = "sionna"\nphy = "8f5e5dc8708181bf"\n')
    traced = read_likelihood(path).provenance
    assert traced.channel == "sionna" and traced.phy == "8f5e5dc8708181bf"
    path.write_text(head + fields + 'channel = "phy"\nphy = "8f5e5dc8708181bf"\n')
    assert (
        parse_likelihood_file({"format": "slam5g-likelihood/1", "calibration": provenance.to_table()}, "x")[1]
        == provenance
    )
    for extra, message in (
        ('channel = "phy"\nphy = "xyz"\n', "calibration, phy: found 'xyz', expected 16 hexadecimal digits"),
        ('channel = "table"\nphy = "8f5e5dc8708181bf"\n', "expected no radio fingerprint for the table"),
        ('channel = "ray"\n', "calibration, channel: found 'ray', expected one of table, phy, sionna"),
    ):
        path.write_text(head + fields + extra)
        with pytest.raises(FormatError, match=message):
            read_likelihood(path)


def _scenario_doc():
    import tomllib

    return tomllib.loads(KIM.read_text())


def _measurement_doc():
    return measurements_to_dict(simulate(replace(read_scenario(PAPER), steps=3), seed_stream(2, 0)))


def _error(fn, doc, name):
    with pytest.raises(FormatError) as e:
        fn(doc, name)
    return str(e.value)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda d: d.update(format="slam5g-scenario/2"),
            "s.toml: format: found 'slam5g-scenario/2', expected \"slam5g-scenario/1\"",
        ),
        (lambda d: d.pop("dt"), "s.toml: dt: found nothing, expected this required field"),
        (
            lambda d: d["sensor"].update(detection_probability=1.5),
            "s.toml: sensor, detection_probability: found 1.5, expected a finite number in [0.001, 1]",
        ),
        (
            lambda d: d["sensor"].update(clutter_rte=1.0),
            "s.toml: sensor, clutter_rte: found 'clutter_rte', expected no unknown field",
        ),
        (lambda d: d["sensor"].pop("toa_range"), "sensor, toa_range: found None, expected a TOA range"),
        (
            lambda d: d["sensor"].pop("visibility_radius"),
            "expected a visibility radius when the scenario has scatterers",
        ),
        (
            lambda d: d["sensor"].update(los_blocked=[[5, 41]]),
            "sensor, los_blocked[0][1]: found 41, expected a whole number in 5..40",
        ),
        (
            lambda d: d["surfaces"][1].update(type="XX"),
            "surfaces[1], type: found 'XX', expected one of SM, MR, VR",
        ),
        (
            lambda d: d["surfaces"][0].update(virtual_anchor=[0.5, 0, 40]),
            "expected a virtual anchor at least 1 m from the base station",
        ),
        (
            lambda d: d["vehicle"].update(prior_std=[0.3, 0.0, 0.03, 0.3]),
            "vehicle, prior_std, y: found 0.0, expected a finite number >= 1e-06",
        ),
        (
            lambda d: d["vehicle"].update(initial_state=[1, 2, 3]),
            "vehicle, initial_state: found [1, 2, 3], expected a list of 7 items",
        ),
        (lambda d: d.update(steps=True), "steps: found True, expected a whole number in 1..1000000"),
        (
            lambda d: d["likelihood"]["SP"].update(min_paths=2),
            "likelihood, SP, min_paths: found 2, expected 1 (a SP cluster has exactly one path)",
        ),
        (
            lambda d: d["likelihood"]["SM"].update(diffuse_mean=0.4),
            "likelihood, SM, diffuse_mean: found 0.4, expected no diffuse parameters",
        ),
        (lambda d: d["likelihood"].update(XX={}), "likelihood, XX: found 'XX', expected no unknown field"),
    ],
)
def test_scenario_errors_name_the_place(edit, message):
    doc = _scenario_doc()
    edit(doc)
    assert message in _error(parse_scenario, doc, "s.toml")


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda d: d["steps"][1]["clusters"][0]["paths"][0].__setitem__(2, 2.0),
            "m.json: step 2, cluster 0, path 0, aoa_el: found 2.0, expected an elevation in [-pi/2, pi/2]",
        ),
        (
            lambda d: d["steps"][0]["clusters"][1]["paths"][0].__setitem__(0, "1"),
            "m.json: step 1, cluster 1, path 0, tau: found '1', expected a finite number",
        ),
        (lambda d: d["steps"][2].update(k=2), "m.json: step 3, k: found 2, expected a whole number in 3..3"),
        (lambda d: d["steps"][0]["clusters"][0].update(source="MR:9"), "expected a landmark index below 4"),
        (lambda d: d["steps"][0]["clusters"][0].update(source="wall"), "found 'wall', expected a source"),
        (
            lambda d: d["steps"][0]["clusters"][0].update(paths=[]),
            "paths: found [], expected a list of at least 1 item",
        ),
        (lambda d: d["truth"]["trajectory"].pop(), "truth, trajectory: found"),
        (
            lambda d: d["truth"]["landmarks"][0].update(position=[0, 0, 0]),
            "truth, landmarks[0], position: found 'position', expected no unknown field",
        ),
        (lambda d: d.update(base_station=[0, 0]), "base_station: found [0, 0], expected a list of 3 items"),
    ],
)
def test_measurement_errors_name_the_place(edit, message):
    doc = _measurement_doc()
    edit(doc)
    assert message in _error(parse_measurements, doc, "m.json")


def test_measurement_source_type_must_match_truth():
    doc = _measurement_doc()
    cluster = next(c for c in doc["steps"][0]["clusters"] if c["source"] == "SM:0")
    cluster["source"] = "VR:0"
    assert "expected type SM (truth landmark 0)" in _error(parse_measurements, doc, "m.json")


def test_json_nan_and_garbage_are_errors(tmp_path):
    doc = _measurement_doc()
    text = json.dumps(doc).replace(str(doc["dt"]), "NaN", 1)
    (tmp_path / "nan.json").write_text(text)
    with pytest.raises(FormatError, match="malformed JSON"):
        read_measurements(tmp_path / "nan.json")
    (tmp_path / "bad.json").write_bytes(b"\xff\xfe{")
    with pytest.raises(FormatError, match=r"bad\.json"):
        read_measurements(tmp_path / "bad.json")
    with pytest.raises(FormatError, match="cannot be read"):
        read_measurements(tmp_path / "missing.json")
    (tmp_path / "bad.toml").write_text("steps = = 3")
    with pytest.raises(FormatError, match="malformed TOML"):
        read_scenario(tmp_path / "bad.toml")


def test_likelihood_document_errors():
    doc = {"format": "slam5g-likelihood/1", "likelihood": {"VR": {"geometric_p": 0.0}}}
    assert "likelihood, VR, geometric_p: found 0.0, expected a finite number in [0.001, 1]" in _error(
        parse_likelihood, doc, "l.toml"
    )
    doc = {"format": "slam5g-likelihood/1", "likelihood": {"SM": {"min_paths": 2}}}
    assert "likelihood, SM, diffuse_mean: found None, expected a value" in _error(
        parse_likelihood, doc, "l.toml"
    )


def test_fragments_row_round_trip(tmp_path):
    """A ``[likelihood.fragments]`` row is read over the default (none), written back by
    overrides_to_tables only when it differs, and carried by a scenario's likelihood into its
    estimator configuration."""
    fragments = {"rate": 0.7, "geometric_p": 0.2, "excess_delay_mean": 12.0, "toa_range": [150.0, 450.0]}
    doc = {"format": "slam5g-likelihood/1", "likelihood": {"fragments": fragments}}
    model = parse_likelihood(doc, "l.toml")
    assert model.fragments == FragmentModel(0.7, 0.2, 12.0, (150.0, 450.0))
    assert dict(model.rows) == dict(TABLE_I.rows) and model != TABLE_I
    assert overrides_to_tables(model) == {"fragments": fragments}
    assert overrides_to_tables(TABLE_I) == {}
    assert parse_likelihood({**doc, "likelihood": overrides_to_tables(model)}, "l.toml") == model
    partial = parse_likelihood_tables({"fragments": {"geometric_p": 0.5}}, Place("s"), model)
    assert partial.fragments == FragmentModel(0.7, 0.5, 12.0, (150.0, 450.0))
    scenario = _scenario_doc()
    scenario["likelihood"] = {"fragments": fragments}
    assert parse_scenario(scenario, "s.toml").estimator.likelihood.fragments == model.fragments


def test_fragments_of_a_landmark_round_trip():
    """``landmark_rate`` (docs/likelihood.md §Fragments of a landmark) is read per surface type with
    diffuse paths, written back as a table, and merged over a base without it."""
    rates = {"MR": 0.05, "VR": 0.4}
    doc = {"format": "slam5g-likelihood/1", "likelihood": {"fragments": {"landmark_rate": rates}}}
    model = parse_likelihood(doc, "l.toml")
    assert model.fragments == FragmentModel(landmark_rate=(("VR", 0.4), ("MR", 0.05)))
    assert model.fragments.rate_of("VR") == 0.4 and model.fragments.rate_of("SM") == 0.0
    assert overrides_to_tables(model) == {"fragments": {**FragmentModel().to_table(), "landmark_rate": rates}}
    assert parse_likelihood({**doc, "likelihood": overrides_to_tables(model)}, "l.toml") == model


@pytest.mark.parametrize(
    ("fragments", "message"),
    [
        (
            {"rate": 0.5},
            "toa_range: found None, expected a TOA range [min, max] when rate > 0",
        ),
        ({"rate": -1.0}, "rate: found -1.0, expected a finite number in [0, 100]"),
        (
            {"geometric_p": 2.0},
            "geometric_p: found 2.0, expected a finite number in [0.001, 1]",
        ),
        (
            {"excess_delay_mean": 0.0},
            "excess_delay_mean: found 0.0, expected a finite number in",
        ),
        (
            {"toa_range": [5.0, 1.0]},
            "toa_range: found [5.0, 1.0], expected [min, max] with max > min",
        ),
        ({"size": 3}, "size: found 'size', expected no unknown field"),
        (
            {"landmark_rate": {"VR": -0.1}},
            "landmark_rate, VR: found -0.1, expected a finite number in [0, 100]",
        ),
        ({"landmark_rate": {"BS": 0.1}}, "landmark_rate, BS: found 'BS', expected no unknown field"),
        (
            {"landmark_rate": {"SM": 0.1}},
            "landmark_rate, SM: found 0.1, expected 0 (a SM row without diffuse paths has no d̂ law",
        ),
    ],
)
def test_fragments_row_errors(fragments, message):
    doc = {"format": "slam5g-likelihood/1", "likelihood": {"fragments": fragments}}
    assert f"l.toml: likelihood, fragments, {message}" in _error(parse_likelihood, doc, "l.toml")


def test_documents_are_not_mutated_by_parsing():
    doc = _scenario_doc()
    before = copy.deepcopy(doc)
    parse_scenario(doc, "s.toml")
    assert doc == before
    assert scenario_to_dict(parse_scenario(doc, "s.toml"))["name"] == "kim2020"


def test_a_bs_row_of_several_paths_round_trip():
    """``[likelihood.BS]`` with ``geometric_p`` < 1 and ``excess_delay_mean`` (docs/likelihood.md
    §A BS cluster of several paths) is read, written back and read equal."""
    doc = {
        "format": "slam5g-likelihood/1",
        "likelihood": {"BS": {"geometric_p": 0.6, "excess_delay_mean": 2.5}},
    }
    model = parse_likelihood(doc, "l.toml")
    row = model["BS"]
    assert (row.min_paths, row.geometric_p, row.excess_delay_mean) == (1, 0.6, 2.5)
    assert row.first_path_std == TABLE_I["BS"].first_path_std
    assert parse_likelihood({**doc, "likelihood": overrides_to_tables(model)}, "l.toml") == model


@pytest.mark.parametrize(
    ("row", "message"),
    [
        (
            {"geometric_p": 0.6},
            "BS, excess_delay_mean: found None, expected 1 (min_paths), and excess_delay_mean",
        ),
        ({"min_paths": 2, "excess_delay_mean": 1.0}, "BS, min_paths: found 2, expected 1 (min_paths)"),
        (
            {"excess_delay_mean": 1.0},
            "BS, excess_delay_mean: found 1.0, expected no value for a one-path BS row",
        ),
        (
            {"geometric_p": 0.6, "excess_delay_mean": 1.0, "diffuse_std": 1.0},
            "BS, diffuse_std: found 1.0, expected no diffuse parameters for the BS",
        ),
    ],
)
def test_bs_row_errors(row, message):
    doc = {"format": "slam5g-likelihood/1", "likelihood": {"BS": row}}
    assert f"l.toml: likelihood, {message}" in _error(parse_likelihood, doc, "l.toml")


def test_only_the_bs_row_takes_an_excess_delay_law():
    doc = {"format": "slam5g-likelihood/1", "likelihood": {"MR": {"excess_delay_mean": 1.0}}}
    assert "MR, excess_delay_mean: found 1.0, expected no value (only the BS row" in _error(
        parse_likelihood, doc, "l.toml"
    )
