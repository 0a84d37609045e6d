"""Sionna RT as a path source (docs/raytrace.md §Path source): geometry and labels against the model, diffuse
power against the geometric rough-surface model, materials and the environment's discovery."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from slam5g.model.channel import los_channel, surface_channel
from slam5g.model.fields import FormatError, Place
from slam5g.model.scenario import read_scenario
from slam5g.phy.config import phy_config
from slam5g.phy.geometric import diffuse_points
from slam5g.phy.paths import BS_SOURCE, DIFFUSE, LOS, MULTI, SPECULAR
from slam5g.phy.raytrace import (
    UNMODELLED,
    Material,
    RaytraceConfig,
    material,
    parse_raytrace,
    specular_points,
    triangle_planes,
)
from slam5g.phy.sionna_env import (
    RaytraceUnavailable,
    configure_llvm,
    find_llvm,
    llvm_major,
    raytrace_available,
)

PAPER = os.path.join(os.path.dirname(__file__), "..", "..", "slam5g", "scenarios", "paper.toml")
AVAILABLE, REASON = raytrace_available()
needs_sionna = pytest.mark.skipif(not AVAILABLE, reason=f"the ray tracer is not available: {REASON}")


@pytest.fixture(scope="module")
def paper():
    return read_scenario(PAPER)


@pytest.fixture(scope="module")
def tracer(paper):
    from slam5g.phy.raytrace import RayTracer, scenario_objects

    config = RaytraceConfig(depth=2, samples=20_000)
    return RayTracer(scenario_objects(paper, config), paper.bs, phy_config(paper), config)


def _states(paper):
    s = np.asarray(paper.vehicle.initial_state, dtype=float)
    other = s.copy()
    other[0:4] = [-30.0, 52.0, 0.0, 2.2]
    return [s, other]


@needs_sionna
def test_los_and_specular_reproduce_the_model(paper, tracer):
    va = np.array([x.virtual_anchor for x in paper.surfaces])
    for state in _states(paper):
        paths = tracer.paths(state, seed=1)
        los = paths.select(paths.kind == LOS)
        assert len(los) == 1 and los.source[0] == BS_SOURCE
        spec = paths.select(paths.kind == SPECULAR)
        # SM and both MR walls reflect; VR (S_a = 1) has no specular path in Sionna
        assert sorted(spec.source) == [0, 1, 3]
        for got, want in (
            (los.z, los_channel(state, paper.bs)[0][None]),
            (spec.z, surface_channel(va[spec.source], state, paper.bs)[0]),
        ):
            np.testing.assert_allclose(got[:, 0], want[:, 0], atol=1e-4)
            np.testing.assert_allclose(got[:, 1:], want[:, 1:], atol=1e-6)
        # powers: free space, R of the wall, for isotropic elements
        lam = phy_config(paper).wavelength
        d = np.linalg.norm(va[spec.source] - state[0:3], axis=-1)
        r = np.array([0.8, 0.6, 0.0, 0.6])[spec.source]
        np.testing.assert_allclose(spec.power, r * (lam / (4 * math.pi * d)) ** 2, rtol=2e-3)  # |Γ|² = 0.9988
        # diffuse paths: off the rough walls only, their points on the wall they are labelled with
        diffuse = paths.select(paths.kind == DIFFUSE)
        assert set(np.unique(diffuse.source)) == {1, 2, 3}
        n = (va[diffuse.source] - paper.bs) / np.linalg.norm(
            va[diffuse.source] - paper.bs, axis=-1, keepdims=True
        )
        on_plane = np.sum(n * (diffuse.point - 0.5 * (va[diffuse.source] + paper.bs)), axis=-1)
        np.testing.assert_allclose(on_plane, 0.0, atol=1e-3)


@needs_sionna
def test_the_same_solve_gives_the_same_paths_in_the_same_order(paper, tracer):
    """Sionna lists its paths in an order that changes between solves; the path set is put in a
    canonical order (TOA first), so two solves of one state and seed give the same paths in the
    same order.  Sionna's parallel traversal is not bit-reproducible, though: a solve may lose or
    gain a path or two of its ~4500 (seen in about one solve in five, shifting the order of the
    later paths) and a gain may differ in its last float32 digit (3e-7 relative).  So: at least
    99.9 % of each solve's paths are the other's (the same delay and angles to the bit, the same
    source and kind, the gain to float32 rounding), and a solve with no lost path is the other
    in the same order."""
    state = _states(paper)[1]
    first, again = tracer.paths(state, 7), tracer.paths(state, 7)
    assert len(first) > 10 and np.all(np.diff(first.toa) >= 0)
    keys = ("toa", "aoa_az", "aoa_el", "aod_az", "aod_el", "source", "kind")

    def rows(paths):
        return {tuple(float(getattr(paths, k)[i]) for k in keys): paths.gain[i] for i in range(len(paths))}

    a, b = rows(first), rows(again)
    shared = set(a) & set(b)
    assert len(shared) >= 0.999 * max(len(a), len(b))
    gains = np.array([[a[key], b[key]] for key in shared])
    np.testing.assert_allclose(gains[:, 0], gains[:, 1], rtol=2e-6, atol=0)
    if len(shared) == len(a) == len(b):
        for name in keys:
            np.testing.assert_array_equal(getattr(first, name), getattr(again, name), err_msg=name)


@needs_sionna
def test_double_reflections_are_multi_with_the_image_geometry(paper, tracer):
    state = _states(paper)[0]
    paths = tracer.paths(state, seed=2)
    multi = paths.select(paths.kind == MULTI)
    assert len(multi) > 0 and np.all(multi.source == UNMODELLED)
    # the corner path SM then MR(y=+100): VA of the VA, b mirrored in x = 100 then y = 100
    image = np.array([200.0, 200.0, 40.0])
    expect = np.linalg.norm(image - state[0:3]) + state[6]
    assert np.min(np.abs(multi.toa - expect)) < 1e-4


@needs_sionna
def test_diffuse_power_per_wall_matches_the_geometric_model(paper, tracer):
    """Both receive polarisations summed against the scalar ER model (docs/raytrace.md §Power)."""
    phy = phy_config(paper)
    state = _states(paper)[0]
    rng = np.random.default_rng(3)
    traced = [tracer.paths(state, seed=s) for s in (4, 5)]
    for j in (1, 2, 3):
        ours = np.mean(
            [
                diffuse_points(paper.surfaces[j], state[0:3], paper.bs, 50_000, phy.wavelength, rng)[1].sum()
                for _ in range(2)
            ]
        )
        theirs = np.mean([p.power[(p.kind == DIFFUSE) & (p.source == j)].sum() for p in traced])
        assert abs(10 * np.log10(theirs / ours)) < 0.5, (j, 10 * np.log10(theirs), 10 * np.log10(ours))


def test_image_method_points_are_on_the_planes_with_equal_angles():
    # two perpendicular mirrors x = 100 and y = 100; a path b -> x1 -> x2 -> p
    faces = np.array([[0, 1, 2]], dtype=np.uint32)
    n1, c1 = triangle_planes(np.array([[100.0, 0, 0], [100, 1, 0], [100, 0, 1]]), faces)
    n2, c2 = triangle_planes(np.array([[0, 100.0, 0], [0, 100, 1], [1, 100, 0]]), faces)
    normal = np.stack([n1, n2])
    offset = np.stack([c1, c2])
    b, p = np.array([0.0, 0.0, 40.0]), np.array([-30.0, -20.0, 0.0])
    x = specular_points(normal, offset, np.array([2]), b, p)[:, 0]
    np.testing.assert_allclose([x[0, 0], x[1, 1]], [100.0, 100.0], atol=1e-9)
    length = np.linalg.norm(x[0] - b) + np.linalg.norm(x[1] - x[0]) + np.linalg.norm(p - x[1])
    np.testing.assert_allclose(length, np.linalg.norm(np.array([200.0, 200.0, 40.0]) - p), rtol=1e-12)


def test_materials_give_the_power_fractions():
    for s, r, alpha, pattern in (
        (0.0, 0.8, 100.0, "lambertian"),
        (0.4, 0.6, 4.0, "directive"),
        (0.8, 0.0, 0.0, "lambertian"),
    ):
        m = material((s, r, alpha))
        assert m.pattern == pattern
        # specular (1 - S_a²)|Γ|² = R and diffuse S_a²|Γ|² = S, with |Γ| = amplitude
        np.testing.assert_allclose(
            [
                (1 - m.scattering_coefficient**2) * m.amplitude**2,
                m.scattering_coefficient**2 * m.amplitude**2,
            ],
            [r, s],
            atol=1e-12,
        )
    assert material((0.3, 0.5, 3.0)) == Material(math.sqrt(0.3 / 0.8), "directive", 3, math.sqrt(0.8))
    with pytest.raises(ValueError, match=r"surfaces\[2\]: alpha_R 2.5"):
        material((0.3, 0.5, 2.5), "surfaces[2]")


def test_raytrace_table_is_validated():
    config = parse_raytrace(
        {"depth": 2, "ground": -1.5, "materials": {"brick": "MR"}}, Place("s.toml").at("raytrace")
    )
    assert (config.depth, config.ground, dict(config.materials)) == (2, -1.5, {"brick": "MR"})
    with pytest.raises(FormatError, match="raytrace, depth"):
        parse_raytrace({"depth": 0}, Place("s.toml").at("raytrace"))
    with pytest.raises(FormatError, match="raytrace, materials, brick"):
        parse_raytrace({"materials": {"brick": "rough"}}, Place("s.toml").at("raytrace"))
    with pytest.raises(FormatError, match="colour"):
        parse_raytrace({"colour": 1}, Place("s.toml").at("raytrace"))


def test_llvm_discovery_takes_the_newest_usable_library(tmp_path, monkeypatch):
    for name in ("libLLVM-14.so", "libLLVM-15.so.1", "libLLVM.so.18.1", "libLLVM-19.so"):
        (tmp_path / name).write_text("")
    assert [llvm_major(str(tmp_path / n)) for n in ("libLLVM-14.so", "libLLVM.so.18.1")] == [14, 18]
    assert llvm_major("/usr/lib/llvm-17/lib/libLLVM.so") == 17
    assert find_llvm((str(tmp_path / "libLLVM*"),)) == str(tmp_path / "libLLVM-19.so")
    (tmp_path / "libLLVM-19.so").unlink()
    (tmp_path / "libLLVM.so.18.1").unlink()
    assert find_llvm((str(tmp_path / "libLLVM*"),)) is None  # 14 and 15 are too old
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(tmp_path / "missing.so"))
    with pytest.raises(RaytraceUnavailable, match="apt-get install libllvm19"):
        configure_llvm()


@needs_sionna
def test_scene_file_round_trip(paper, tmp_path):
    """A scene written from a scenario and read back gives the same surfaces (VAs to 1 mm, types,
    extents), its scatterer back as a point scatterer, and its ground unmodelled."""
    from dataclasses import replace

    from slam5g.model.environment import Scatterer
    from slam5g.phy.geometric import surface_extent
    from slam5g.phy.scene_file import read_scene, write_scene

    world = replace(paper, scatterers=(Scatterer((20.0, -30.0, 2.0)),))
    config = RaytraceConfig(ground=-1.0)
    path = str(tmp_path / "scene.xml")
    write_scene(world, path, config)
    read = read_scene(path, world.bs, config)
    assert [s.type for s in read.surfaces] == [s.type for s in world.surfaces]
    np.testing.assert_allclose(
        [s.virtual_anchor for s in read.surfaces], [s.virtual_anchor for s in world.surfaces], atol=1e-3
    )
    for got, want in zip(read.surfaces, world.surfaces, strict=True):
        corners = {tuple(np.round(c, 3)) for c in _corners(got.extent)}
        assert corners == {tuple(np.round(c, 3)) for c in _corners(surface_extent(want, world.bs))}
    np.testing.assert_allclose(read.scatterers[0].position, (20.0, -30.0, 2.0), atol=1e-6)
    landmarks = {o.name: set(o.landmark.tolist()) for o in read.objects}
    assert {UNMODELLED} in landmarks.values() and {4} in landmarks.values()
    assert any("point scatterer" in n for n in read.notes) and any("unmodelled" in n for n in read.notes)


def _corners(extent):
    c, e1, e2 = (np.asarray(v) for v in extent)
    return [c, c + e1, c + e2, c + e1 + e2]


def test_a_missing_scene_file_is_one_clear_error(tmp_path):
    from slam5g.phy.scene_file import read_scene

    with pytest.raises(FileNotFoundError, match="no such scene file"):
        read_scene(str(tmp_path / "none.xml"), np.zeros(3), RaytraceConfig())


@needs_sionna
def test_the_ground_is_unmodelled_and_a_scatterer_scatters(paper):
    """A ground plane at z = −1 m gives a specular path off it, as long as b's image in it, with
    source −2; a point scatterer's cube gives paths labelled with its landmark."""
    from dataclasses import replace

    from slam5g.model.environment import Scatterer
    from slam5g.phy.paths import SCATTERED
    from slam5g.phy.raytrace import RayTracer, scenario_objects

    world = replace(paper, surfaces=paper.surfaces[:1], scatterers=(Scatterer((40.0, 20.0, 3.0)),))
    # a 1 m cube 50 m from the BS catches about one ray in 2e4: a 4 m cube about 16
    config = RaytraceConfig(ground=-1.0, samples=20_000, scatterer_size=4.0)
    tracer = RayTracer(scenario_objects(world, config), world.bs, phy_config(world), config)
    state = _states(world)[0]
    paths = tracer.paths(state, seed=6)
    ground = paths.select((paths.source == UNMODELLED) & (paths.kind == SPECULAR))
    image = world.bs * [1.0, 1.0, -1.0] + [0.0, 0.0, -2.0]
    np.testing.assert_allclose(ground.toa, np.linalg.norm(image - state[0:3]) + state[6], atol=1e-6)
    scattered = paths.select(paths.kind == SCATTERED)
    assert len(scattered) > 0 and np.all(scattered.source == 1)
    assert np.all(np.abs(scattered.point - [40.0, 20.0, 3.0]) <= 2.0 + 1e-3)  # on the cube
