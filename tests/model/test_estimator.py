"""The estimator configuration: defaults from the world, the ``[estimator]`` table, standalone
files, and clear errors."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest

from slam5g.catalog import load_scenario
from slam5g.model.estimator import (
    EstimatorConfig,
    estimator_to_dict,
    parse_estimator,
    read_estimator,
    write_estimator,
)
from slam5g.model.fields import FormatError
from slam5g.model.scenario import parse_scenario, scenario_to_dict
from slam5g.model.vehicle import ESTIMATED


def paper_document() -> dict:
    return scenario_to_dict(load_scenario("paper"))


def test_the_defaults_are_the_papers_settings_from_the_world():
    s = load_scenario("paper")
    e = s.estimator
    assert e == s.world_estimator
    np.testing.assert_array_equal(e.prior_state[ESTIMATED], s.vehicle.prior_mean[ESTIMATED])
    np.testing.assert_array_equal(e.prior_state, s.vehicle.prior_mean)  # known inputs of step 1
    assert e.prior_std == s.vehicle.prior_std and e.process_noise_std == s.vehicle.process_noise_std
    assert e.detection_probability == 0.9 and e.clutter == s.sensor.clutter
    assert e.types == ("SM", "MR", "VR") and e.likelihood == s.likelihood and e.known_los_blocked == ()
    assert load_scenario("kim2020").estimator.types == ("SM", "MR", "VR", "SP")


def test_the_estimator_follows_the_world_unless_its_table_says_otherwise():
    doc = paper_document()
    doc["estimator"] = {"detection_probability": 0.7, "likelihood": {"MR": {"geometric_p": 0.5}}}
    s = parse_scenario(doc, "s.toml")
    assert s.estimator.detection_probability == 0.7 and s.sensor.detection_probability == 0.9
    assert s.estimator.likelihood["MR"].geometric_p == 0.5 and s.likelihood["MR"].geometric_p == 0.55
    assert s.estimator.clutter == s.sensor.clutter  # not overridden: the world's
    # a changed world moves the defaults, not the overrides
    world = replace(s, sensor=replace(s.sensor, clutter=replace(s.sensor.clutter, rate=3.0)))
    assert world.estimator.clutter.rate == 3.0 and world.estimator.detection_probability == 0.7
    # written back, only the overrides stand in the table, and it reads back equal
    again = parse_scenario(load_toml_text(scenario_to_dict(s)), "again.toml")
    table = scenario_to_dict(s)["estimator"]
    assert set(table) == {"detection_probability", "likelihood"} and set(table["likelihood"]) == {"MR"}
    assert again.estimator == s.estimator


def load_toml_text(doc: dict) -> dict:
    import tomllib

    from slam5g.model.toml_writer import dumps

    return tomllib.loads(dumps(doc))


def test_a_los_blockage_of_the_world_is_not_known_to_the_estimator():
    doc = paper_document()
    doc["sensor"]["los_blocked"] = [[15, 25]]
    s = parse_scenario(doc, "s.toml")
    assert s.sensor.los_blocked == ((15, 25),) and s.estimator.known_los_blocked == ()
    doc["estimator"] = {"known_los_blocked": [[15, 25]]}
    told = parse_scenario(doc, "s.toml").estimator
    assert told.known_los_blocked == ((15, 25),) and told.los_known_blocked(20)
    assert not told.los_known_blocked(14)


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"detection_probability": 0.0}, "s.toml: estimator, detection_probability: found 0.0, expected"),
        ({"types": ["SM", "XX"]}, "estimator, types[1]: found 'XX', expected one of SM, MR, VR, SP"),
        ({"types": ["SM", "SM"]}, "estimator, types: found ['SM', 'SM'], expected distinct landmark types"),
        ({"types": ["SP"]}, "estimator, visibility_radius: found None, expected a visibility radius"),
        (
            {"prior_std": [0.3, 0.0, 0.03, 0.3]},
            "estimator, prior_std, y: found 0.0, expected a finite number >= 1e-06",
        ),
        ({"prior_mean": [1, 2, 3]}, "estimator, prior_mean: found [1, 2, 3], expected a list of 4 items"),
        (
            {"known_los_blocked": [[5, 2]]},
            "estimator, known_los_blocked[0][1]: found 2, expected a whole number >= 5",
        ),
        ({"dt": 0.25}, "estimator, dt: found 'dt', expected no unknown field"),
        (
            {"clutter_rate": 2.0, "toa_range": [5, 1]},
            "estimator, toa_range: found [5, 1], expected [min, max]",
        ),
        ({"likelihood": {"MR": {"geometric_p": 2}}}, "estimator, likelihood, MR, geometric_p: found 2"),
    ],
)
def test_bad_estimator_tables_are_refused_with_the_place(table, message):
    doc = paper_document()
    doc["estimator"] = table
    with pytest.raises(FormatError) as e:
        parse_scenario(doc, "s.toml")
    assert message in str(e.value)


def test_a_standalone_file_round_trips(tmp_path):
    e = replace(load_scenario("kim2020").estimator, known_los_blocked=((3, 4),))
    path = write_estimator(e, tmp_path / "e.toml")
    assert read_estimator(path) == e
    assert estimator_to_dict(e)["format"] == "slam5g-estimator/1"


def test_a_standalone_file_needs_what_a_scenario_takes_from_its_world(tmp_path):
    doc = estimator_to_dict(load_scenario("paper").estimator)
    for key in ("dt", "base_station", "prior_mean", "detection_probability"):
        broken = copy.deepcopy(doc)
        del broken[key]
        with pytest.raises(FormatError, match=rf"e\.toml: {key}: found nothing"):
            parse_estimator(broken, "e.toml")
    with pytest.raises(FormatError, match=r"e\.toml: format"):
        parse_estimator({**doc, "format": "slam5g-estimator/2"}, "e.toml")
    with pytest.raises(FormatError, match=r"e\.toml: dt: found -1, expected a finite number in \(0, 3600\]"):
        parse_estimator({**doc, "dt": -1}, "e.toml")
    with pytest.raises(FormatError, match=r"e\.toml: height: found 'high', expected a finite number"):
        parse_estimator({**doc, "height": "high"}, "e.toml")


def test_the_dataclass_refuses_nonsense():
    e = load_scenario("paper").estimator
    for change, message in [
        ({"dt": 0.0}, "dt"),
        ({"prior_std": (0.3, 0.3, 0.0, 0.3)}, "prior_std"),
        ({"types": ("SM", "BS")}, "types"),
        ({"detection_probability": 1.5}, "detection_probability"),
        ({"known_los_blocked": ((0, 3),)}, "known_los_blocked"),
    ]:
        with pytest.raises(ValueError, match=f"EstimatorConfig: {message}"):
            EstimatorConfig(**{**e.__dict__, **change})


def test_a_scenario_with_an_estimator_table_reads_back_equal():
    doc = paper_document()
    doc["estimator"] = {
        "detection_probability": 0.9,  # equal to the world's, but said: it stays
        "prior_std": [1, 1, 0.1, 1],
        "likelihood": {"MR": {"diffuse_std": 0.4}},
    }
    s = parse_scenario(doc, "s.toml")
    again = parse_scenario(load_toml_text(scenario_to_dict(s)), "again.toml")
    assert again == s and again.estimator == s.estimator
    assert s.estimator_table["prior_std"] == [1.0, 1.0, 0.1, 1.0]
    assert set(s.estimator_table) == {"detection_probability", "prior_std", "likelihood"}
    moved = replace(s, sensor=replace(s.sensor, detection_probability=0.5))
    assert moved.estimator.detection_probability == 0.9  # said in the table: not the world's


def test_a_bad_phy_table_is_refused_by_the_loaders(tmp_path):
    from slam5g.catalog import load_scenario as load
    from slam5g.cli import main

    doc = paper_document()
    doc["phy"] = {"subcarriers": 1}
    path = tmp_path / "s.toml"
    path.write_text(toml_text(doc))
    with pytest.raises(FormatError, match=r"s\.toml: phy, subcarriers: found 1"):
        load(str(path))
    assert main(["check", str(path)]) == 1


def toml_text(doc: dict) -> str:
    from slam5g.model.toml_writer import dumps

    return dumps(doc)
