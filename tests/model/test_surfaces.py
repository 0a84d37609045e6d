"""A surface's optional physics in a scenario: roughness, extent and diffuse points are read,
written back only when set, and refused with the place when wrong."""

from __future__ import annotations

import copy
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from slam5g.model.environment import Surface
from slam5g.model.fields import FormatError
from slam5g.model.scenario import parse_scenario, read_scenario, scenario_to_dict, write_scenario

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "slam5g" / "scenarios" / "paper.toml"
#: The MR wall y = 100 of the paper scenario (VA (0, 200, 40), BS (0, 0, 40)), surfaces[1].
WALL = {"corner": [-100.0, 100.0, 0.0], "edges": [[200.0, 0.0, 0.0], [0.0, 0.0, 80.0]]}


def _doc() -> dict:
    return tomllib.loads(PAPER.read_text())


def _with(**fields) -> dict:
    doc = _doc()
    doc["surfaces"][1].update(copy.deepcopy(fields))
    return doc


def test_the_optional_fields_are_read():
    s = parse_scenario(
        _with(roughness={"S": 0.3, "R": 0.5, "alpha_R": 7}, extent=WALL, diffuse_points=64), "s"
    )
    wall = s.surfaces[1]
    assert wall == Surface(
        "MR",
        (0.0, 200.0, 40.0),
        (0.3, 0.5, 7.0),
        ((-100.0, 100.0, 0.0), (200.0, 0.0, 0.0), (0.0, 0.0, 80.0)),
        64,
    )
    assert all(isinstance(x, float) for x in wall.roughness)
    assert isinstance(wall.diffuse_points, int)
    others = [x for i, x in enumerate(s.surfaces) if i != 1]
    assert all(x.roughness is None and x.extent is None and x.diffuse_points is None for x in others)


def test_a_tilted_extent_within_the_tolerance_is_accepted():
    """A wall at 30° to the axes, its corner and edges rounded to 7 significant digits."""
    doc = _doc()
    n = np.array([np.cos(np.pi / 6), np.sin(np.pi / 6), 0.0])
    bs = np.array(doc["base_station"]["position"])
    va = bs + 2 * 120.0 * n
    x_e = bs + 120.0 * n
    e1 = np.array([-n[1], n[0], 0.0]) * 150.0
    e2 = np.array([0.0, 0.0, 60.0])
    corner = x_e - e1 / 2 - e2 / 2

    def rounded(v):
        return [float(f"{x:.7g}") for x in v]

    doc["surfaces"][0].update(
        virtual_anchor=rounded(va), extent={"corner": rounded(corner), "edges": [rounded(e1), rounded(e2)]}
    )
    extent = parse_scenario(doc, "s").surfaces[0].extent
    np.testing.assert_allclose(extent[0], corner, rtol=1e-6)


def test_the_fields_round_trip_and_are_written_only_when_set(tmp_path):
    s = parse_scenario(_with(roughness={"S": 0.25, "R": 0.75, "alpha_R": 0}, extent=WALL), "s")
    s = replace(s, surfaces=(replace(s.surfaces[0], diffuse_points=3), *s.surfaces[1:]))
    write_scenario(s, tmp_path / "s.toml")
    back = read_scenario(tmp_path / "s.toml")
    assert back == s
    written = scenario_to_dict(s)["surfaces"]
    assert written[0] == {"type": "SM", "virtual_anchor": [200.0, 0.0, 40.0], "diffuse_points": 3}
    assert written[1]["roughness"] == {"S": 0.25, "R": 0.75, "alpha_R": 0.0}
    assert written[1]["extent"] == WALL
    assert set(written[2]) == {"type", "virtual_anchor"}
    # a scenario without the fields writes what it wrote before
    plain = read_scenario(PAPER)
    assert all(set(x) == {"type", "virtual_anchor"} for x in scenario_to_dict(plain)["surfaces"])


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        (
            {"roughness": {"S": 1.5, "R": 0.0, "alpha_R": 1}},
            "s.toml: surfaces[1], roughness, S: found 1.5, expected a finite number in [0, 1]",
        ),
        (
            {"roughness": {"S": 0.2, "R": -0.1, "alpha_R": 1}},
            "surfaces[1], roughness, R: found -0.1, expected a finite number in [0, 1]",
        ),
        (
            {"roughness": {"S": 0.6, "R": 0.6, "alpha_R": 4}},
            "surfaces[1], roughness: found {'S': 0.6, 'R': 0.6, 'alpha_R': 4}, "
            "expected power fractions with S + R <= 1",
        ),
        (
            {"roughness": {"S": 0.4, "R": 0.6, "alpha_R": 1001}},
            "surfaces[1], roughness, alpha_R: found 1001, expected a finite number in [0, 1000]",
        ),
        (
            {"roughness": {"S": 0.4, "R": 0.6}},
            "surfaces[1], roughness, alpha_R: found nothing, expected this required field",
        ),
        (
            {"roughness": {"S": 0.4, "R": 0.6, "alpha_R": 4, "T": 1}},
            "surfaces[1], roughness, T: found 'T', expected no unknown field",
        ),
        ({"roughness": 0.4}, "surfaces[1], roughness: found 0.4, expected a table of fields"),
        (
            {"extent": {**WALL, "corner": [-100.0, 100.5, 0.0]}},
            "surfaces[1], extent, corner: found [-100.0, 100.5, 0.0], expected a point on the surface plane",
        ),
        (
            {"extent": {**WALL, "edges": [[200.0, 0.0, 0.0], [0.0, 0.01, 80.0]]}},
            "surfaces[1], extent, edges[1]: found [0.0, 0.01, 80.0], expected an edge in the surface plane",
        ),
        (
            {"extent": {**WALL, "edges": [[200.0, 0.0, 0.0], [1.0, 0.0, 80.0]]}},
            "surfaces[1], extent, edges: found [[200.0, 0.0, 0.0], [1.0, 0.0, 80.0]], "
            "expected two orthogonal edges",
        ),
        (
            {"extent": {**WALL, "edges": [[0.0, 0.0, 0.0], [0.0, 0.0, 80.0]]}},
            "surfaces[1], extent, edges[0]: found [0.0, 0.0, 0.0], expected an edge 0.001 m to 1e+07 m long",
        ),
        (
            {"extent": {**WALL, "edges": [[200.0, 0.0, 0.0]]}},
            "surfaces[1], extent, edges: found [[200.0, 0.0, 0.0]], expected a list of 2 items",
        ),
        (
            {"extent": {**WALL, "edges": [[200.0, 0.0], [0.0, 0.0, 80.0]]}},
            "surfaces[1], extent, edges[0]: found [200.0, 0.0], expected a list of 3 items",
        ),
        (
            {"extent": {"edges": WALL["edges"]}},
            "surfaces[1], extent, corner: found nothing, expected this required field",
        ),
        (
            {"extent": {**WALL, "corner": [0.0, 1e308, 0.0]}},
            "surfaces[1], extent, corner: found [0.0, 1e+308, 0.0], expected a position with coordinates",
        ),
        (
            {"diffuse_points": 0},
            "surfaces[1], diffuse_points: found 0, expected a whole number in 1..100000",
        ),
        (
            {"diffuse_points": 64.0},
            "surfaces[1], diffuse_points: found 64.0, expected a whole number in 1..100000",
        ),
        ({"rougness": {}}, "surfaces[1], rougness: found 'rougness', expected no unknown field"),
    ],
)
def test_bad_fields_are_refused_with_the_place(fields, message):
    with pytest.raises(FormatError) as e:
        parse_scenario(_with(**fields), "s.toml")
    assert message in str(e.value)


def test_the_corner_tolerance_is_relative():
    """1e-7 relative off the plane passes, 1e-5 does not."""
    ok = {**WALL, "corner": [-100.0, 100.0 + 2e-5, 0.0]}
    parse_scenario(_with(extent=ok), "s")
    bad = {**WALL, "corner": [-100.0, 100.0 + 2e-3, 0.0]}
    with pytest.raises(FormatError, match="extent, corner"):
        parse_scenario(_with(extent=bad), "s")
