"""Sionna RT as a path source: ray-traced paths of a slam5g scenario (docs/raytrace.md §Path source).

The scene is built once from the scenario (:func:`build_scene`): each surface becomes a finite
planar wall (its ``extent``, else :func:`~slam5g.phy.geometric.default_extent`), each point
scatterer a small cube, and an optional ground plane; or it is read from a Mitsuba/Sionna scene
file (:mod:`slam5g.phy.scene_file`).  Each step moves the receiver to the vehicle and traces with
single-element arrays at both ends (the 8 x 8 arrays are the signal model's,
:mod:`slam5g.phy.signal`; an 8 x 8 array in the tracer multiplies its memory by 4096).

Materials (the effective-roughness model, Degli-Esposti et al., IEEE TAP 2007, as Sionna
implements it).  With the power fractions (S, R, alpha_R) of a surface, the walls are traced as
perfect conductors (|Γ| = 1) with the scattering coefficient S_a = sqrt(S / (S + R)) and the
pattern ``lambertian`` (alpha_R = 0) or ``directive`` (integer alpha_R >= 1), and every path's
amplitude is then multiplied by sqrt(S + R) per bounce: specular power (1 − S_a²)(S + R) = R and
diffuse power S_a² (S + R) = S, as in the geometric model, for any number of bounces.

Polarisation: the BS transmits vertically polarised, the vehicle receives on two orthogonal
(V and H) elements, and a path's power is the sum over both (Sionna's diffuse scattering
depolarises; the geometric model's power is the same scalar total).  The phase of a path is that
of its stronger polarisation.

Labels: ``source`` is the landmark (face group) of the first interaction, −1 for the LOS and
:data:`UNMODELLED` (−2) for a path the model cannot explain: two bounces or more, or a first
interaction on an object that is no landmark (the ground, a small face); ``kind`` is LOS,
SPECULAR or DIFFUSE from the first interaction, SCATTERED off a point scatterer, and MULTI for
every path of two bounces or more (its ``point`` the first bounce).  A cluster whose energy is
mostly unmodelled is labelled clutter (:func:`~slam5g.phy.labels.cluster_labels`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from slam5g.model.fields import Place, boolean, integer, number, table, text
from slam5g.model.geometry import az_el, wrap
from slam5g.model.scenario import Scenario
from slam5g.phy.config import SPEED_OF_LIGHT, PhyConfig
from slam5g.phy.geometric import DEFAULT_ROUGHNESS, surface_extent, surface_roughness
from slam5g.phy.paths import BS_SOURCE, DIFFUSE, LOS, MULTI, SCATTERED, SPECULAR, PathSet
from slam5g.phy.sionna_env import sionna_rt

Array = NDArray[np.float64]

#: ``source`` of a path whose first interaction is on no landmark (the ground, a dropped face).
UNMODELLED = -2
#: Sionna's "no shape" object ID and its interaction types.
INVALID_SHAPE = 0xFFFFFFFF
_NONE, _SPECULAR, _DIFFUSE = 0, 1, 2
#: Conductivity [S/m] of the "perfect conductor" the walls are traced as (|Γ|² = 0.9988 at 28 GHz).
PEC_CONDUCTIVITY = 1e7
#: Half the size [m] of the square ground plane, centred under the BS.
GROUND_HALF_SIZE = 500.0
#: What a ``[raytrace.materials]`` entry may map a scene material to.
MATERIAL_TYPES = ("SM", "MR", "VR", "unmodelled", "drop")


@dataclass(frozen=True)
class RaytraceConfig:
    """The ray tracer's settings, a scenario's optional ``[raytrace]`` table::

        [raytrace]
        depth = 1                 # bounces traced (2 and more are labelled MULTI)
        samples = 20000           # rays shot from the BS per step (Sionna's samples_per_src)
        ground = 0.0              # height [m] of a ground plane (absent: no ground)
        ground_type = "SM"        # its roughness type (a path off it is unmodelled)
        scatterer_size = 1.0      # [m] edge of the cube that stands for a point scatterer
        scene = "town.xml"        # a Mitsuba/Sionna scene instead of the scenario's surfaces
        min_face_area = 4.0       # [m²] smaller face groups of a scene are no surface
        [raytrace.materials]      # scene material name -> SM, MR, VR, unmodelled or drop
        concrete = "MR"

    Attributes
    ----------
    depth : the maximum number of bounces (1–5).
    samples : rays per step (fewer: faster, noisier diffuse paths; about 0.12 paths per ray).
    ground : height of the ground plane [m], or None.
    ground_type : the ground's type, for its material only.
    scatterer_size : edge of a point scatterer's cube [m].
    scene : path of a scene file (relative paths are relative to the scenario file), or None.
    materials : material name -> type, for scene files.
    min_face_area : [m²] of a scene's face group to be a surface.
    """

    depth: int = 1
    samples: int = 20_000
    ground: float | None = None
    ground_type: str = "SM"
    scatterer_size: float = 1.0
    scene: str | None = None
    materials: Mapping[str, str] = field(default_factory=dict)
    min_face_area: float = 4.0


#: The fields of a ``[raytrace]`` table: those of :class:`RaytraceConfig`.
FIELDS = tuple(f.name for f in fields(RaytraceConfig))


def parse_raytrace(value: Any, place: Place, base_dir: str | None = None) -> RaytraceConfig:
    """A scenario's ``[raytrace]`` table over the defaults, validated (errors name the field)."""
    data = table(value, place, FIELDS)
    base = RaytraceConfig()
    ground = data.get("ground")
    if ground is not None and not isinstance(ground, bool):
        ground = number(ground, place.at("ground"), low=-1e4, high=1e4)
    elif ground is not None:
        ground = 0.0 if boolean(ground, place.at("ground")) else None
    scene = data.get("scene")
    if scene is not None:
        scene = text(scene, place.at("scene"))
        written = scene
        if base_dir is not None and not os.path.isabs(scene):
            scene = os.path.join(base_dir, scene)
        if not os.path.isfile(scene):
            place.at("scene").fail(
                written,
                f"a Mitsuba/Sionna scene file, relative to the scenario file's folder ({scene} is none)",
            )
    materials = table(data.get("materials", {}), place.at("materials"))
    for name, kind in materials.items():
        text(kind, place.at("materials").at(name), MATERIAL_TYPES)
    return RaytraceConfig(
        depth=integer(data.get("depth", base.depth), place.at("depth"), low=1, high=5),
        samples=integer(data.get("samples", base.samples), place.at("samples"), low=100, high=10**7),
        ground=ground,
        ground_type=text(
            data.get("ground_type", base.ground_type), place.at("ground_type"), ("SM", "MR", "VR")
        ),
        scatterer_size=number(
            data.get("scatterer_size", base.scatterer_size),
            place.at("scatterer_size"),
            low=0,
            high=100,
            low_open=True,
        ),
        scene=scene,
        materials=dict(materials),
        min_face_area=number(
            data.get("min_face_area", base.min_face_area), place.at("min_face_area"), low=0, high=1e6
        ),
    )


def raytrace_config(scenario: Scenario, file: str | None = None) -> RaytraceConfig:
    """The scenario's ``[raytrace]`` table, validated; a relative ``scene`` is taken relative to
    the folder of ``file`` (default: the file the scenario was read from, else the working
    folder), and a missing scene file is an error naming the scenario file."""
    file = file or scenario.file
    base_dir = os.path.dirname(os.path.abspath(file)) if file else None
    return parse_raytrace(
        scenario.raytrace_table, Place(file or f"scenario {scenario.name!r}").at("raytrace"), base_dir
    )


@dataclass(frozen=True)
class Material:
    """The traced material of a roughness (S, R, alpha_R): Sionna's scattering coefficient S_a,
    its pattern, and the amplitude factor sqrt(S + R) applied per bounce (module docstring)."""

    scattering_coefficient: float
    pattern: str
    alpha: int
    amplitude: float

    @property
    def name(self) -> str:
        return f"slam5g-S{self.scattering_coefficient:.6g}-{self.pattern}{self.alpha}"


def material(roughness: tuple[float, float, float], where: str = "surface") -> Material:
    """The :class:`Material` of the power fractions (S, R, alpha_R) (module docstring).

    Raises
    ------
    ValueError : alpha_R neither 0 nor a whole number >= 1 for a rough surface (Sionna's
        directive lobe takes integer exponents), or S + R = 0.
    """
    s, r, alpha = roughness
    if s + r <= 0.0:
        raise ValueError(f"{where}: roughness S + R = 0, expected a surface that reflects or scatters")
    s_a = math.sqrt(s / (s + r))
    amplitude = math.sqrt(s + r)
    if s == 0.0 or alpha == 0.0:
        return Material(s_a, "lambertian", 0, amplitude)
    if alpha < 1.0 or alpha != round(alpha):
        raise ValueError(
            f"{where}: alpha_R {alpha}, expected 0 (Lambertian) or a whole number >= 1 for Sionna's "
            "directive pattern"
        )
    return Material(s_a, "directive", int(alpha), amplitude)


def rectangle_vertices(extent: tuple[ArrayLike, ArrayLike, ArrayLike]) -> Array:
    """(4, 3) corners of an extent (corner, edge_1, edge_2), counter-clockwise around edge_1 × edge_2."""
    c, e1, e2 = (np.asarray(v, dtype=float) for v in extent)
    return np.stack([c, c + e1, c + e1 + e2, c + e2])


#: The 8 corners and 12 triangles of a unit cube centred on the origin.
_CUBE_VERTICES = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
_CUBE_FACES = np.array(
    [[0, 2, 3], [0, 3, 1], [4, 5, 7], [4, 7, 6], [0, 1, 5], [0, 5, 4],
     [2, 6, 7], [2, 7, 3], [0, 4, 6], [0, 6, 2], [1, 3, 7], [1, 7, 5]],
    dtype=np.uint32,
)  # fmt: skip


@dataclass(frozen=True)
class SceneObject:
    """One traced object: its triangles, its material, and the landmark of each triangle.

    Attributes
    ----------
    name : the object's name in the scene.
    vertices : (V, 3) [m].
    faces : (F, 3) vertex indices.
    material : the traced material.
    landmark : (F,) the landmark index of each triangle in the scenario's order, or UNMODELLED.
    scatterer : whether its paths are a point scatterer's (kind SCATTERED).
    """

    name: str
    vertices: Array
    faces: NDArray[np.uint32]
    material: Material
    landmark: NDArray[np.int64]
    scatterer: bool = False


def scenario_objects(scenario: Scenario, config: RaytraceConfig) -> list[SceneObject]:
    """The objects of a scenario's scene: one two-triangle wall per surface (landmark j), one
    cube per point scatterer (landmark len(surfaces) + j, a Lambertian material that scatters
    all it does not absorb), and the ground when configured (UNMODELLED)."""
    b = scenario.base_station
    out = []
    for j, surface in enumerate(scenario.surfaces):
        vertices = rectangle_vertices(surface_extent(surface, b))
        out.append(
            SceneObject(
                f"surface-{j:03d}-{surface.type}",
                vertices,
                np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32),
                material(surface_roughness(surface), f"surfaces[{j}]"),
                np.full(2, j, dtype=np.int64),
            )
        )
    first = len(scenario.surfaces)
    for j, scatterer in enumerate(scenario.scatterers):
        vertices = np.asarray(scatterer.position, dtype=float) + config.scatterer_size * _CUBE_VERTICES
        out.append(
            SceneObject(
                f"scatterer-{j:03d}",
                vertices,
                _CUBE_FACES.copy(),
                Material(1.0, "lambertian", 0, math.sqrt(0.8)),
                np.full(len(_CUBE_FACES), first + j, dtype=np.int64),
                scatterer=True,
            )
        )
    if config.ground is not None:
        h = GROUND_HALF_SIZE
        x, y, _ = b
        corner = (x - h, y - h, config.ground)
        vertices = rectangle_vertices((corner, (2 * h, 0.0, 0.0), (0.0, 2 * h, 0.0)))
        out.append(
            SceneObject(
                "ground",
                vertices,
                np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32),
                material(DEFAULT_ROUGHNESS[config.ground_type], "ground"),
                np.full(2, UNMODELLED, dtype=np.int64),
            )
        )
    return out


class RayTracer:
    """A Sionna scene of traced objects with a BS transmitter and a vehicle receiver.

    Parameters
    ----------
    objects : the scene's objects (:func:`scenario_objects` or a scene file's).
    bs : (3,) base station [m].
    phy : the radio configuration (carrier frequency).
    config : depth and rays per step.

    Memory: a Sionna process peaks at 1.2–2 GB (depth 1–3); build one tracer per process.
    """

    def __init__(self, objects: list[SceneObject], bs: ArrayLike, phy: PhyConfig, config: RaytraceConfig):
        rt = sionna_rt()
        import mitsuba as mi

        self.config = config
        self.bs = np.asarray(bs, dtype=float)
        self.scene = rt.load_scene()
        self.scene.frequency = phy.carrier_frequency
        materials: dict[str, Any] = {}
        added = []
        for obj in objects:
            m = obj.material
            if m.name not in materials:
                kwargs = {"alpha_r": m.alpha} if m.pattern == "directive" else {}
                materials[m.name] = rt.RadioMaterial(
                    m.name,
                    relative_permittivity=1.0,
                    conductivity=PEC_CONDUCTIVITY,
                    scattering_coefficient=m.scattering_coefficient,
                    scattering_pattern=m.pattern,
                    **kwargs,
                )
            mesh = mi.Mesh(obj.name, vertex_count=len(obj.vertices), face_count=len(obj.faces))
            params = mi.traverse(mesh)
            params["vertex_positions"] = mi.Float(np.asarray(obj.vertices, np.float32).ravel())
            params["faces"] = mi.UInt32(np.asarray(obj.faces, np.uint32).ravel())
            params.update()
            added.append(rt.SceneObject(mi_mesh=mesh, name=obj.name, radio_material=materials[m.name]))
        self.scene.edit(add=added)
        # object ID -> (amplitude factor, landmark per triangle, scatterer?)
        size = max(o.object_id for o in self.scene.objects.values()) + 1
        self._amplitude = np.ones(size)
        self._landmark: list[NDArray[np.int64]] = [np.empty(0, np.int64)] * size
        self._scatterer = np.zeros(size, dtype=bool)
        self._planes: list[tuple[Array, Array]] = [(np.empty((0, 3)), np.empty(0))] * size
        for obj in objects:
            i = self.scene.objects[obj.name].object_id
            self._planes[i] = triangle_planes(obj.vertices, obj.faces)
            self._amplitude[i] = obj.material.amplitude
            self._landmark[i] = obj.landmark
            self._scatterer[i] = obj.scatterer
        single = {"num_rows": 1, "num_cols": 1, "pattern": "iso"}
        self.scene.tx_array = rt.PlanarArray(**single, polarization="V")
        self.scene.rx_array = rt.PlanarArray(**single, polarization="VH")
        self.scene.add(rt.Transmitter("bs", position=mi.Point3f(*(float(x) for x in self.bs))))
        self.scene.add(
            rt.Receiver("ue", position=mi.Point3f(*(float(x) for x in self.bs + [1.0, 0.0, -1.0])))
        )
        self._solver = rt.PathSolver()
        self._mi = mi

    def trace(self, position: ArrayLike, seed: int) -> dict[str, np.ndarray]:
        """Sionna's paths from the BS to a receiver at ``position`` (3,), as numpy arrays:
        ``a`` (2, P) complex passband coefficients (V, H receive), ``interactions``, ``objects``,
        ``primitives`` (depth, P) and ``vertices`` (depth, P, 3) [m]; invalid paths removed."""
        p = np.asarray(position, dtype=float)
        self.scene.receivers["ue"].position = self._mi.Point3f(*(float(x) for x in p))
        paths = self._solver(
            self.scene,
            max_depth=self.config.depth,
            los=True,
            specular_reflection=True,
            diffuse_reflection=True,
            refraction=False,
            synthetic_array=True,
            samples_per_src=self.config.samples,
            max_num_paths_per_src=10**7,
            seed=int(seed),
        )
        a = np.asarray(paths.a[0])[0, :, 0, 0] + 1j * np.asarray(paths.a[1])[0, :, 0, 0]
        valid = np.asarray(paths.valid)[0, 0].astype(bool)
        out = {"a": a[:, valid]}
        for name in ("interactions", "objects", "primitives"):
            out[name] = np.asarray(getattr(paths, name)).astype(np.int64)[:, 0, 0][:, valid]
        out["vertices"] = np.asarray(paths.vertices, dtype=float)[:, 0, 0][:, valid]
        return out

    def paths(self, state: ArrayLike, seed: int, los_visible: bool = True) -> PathSet:
        """The traced paths at the vehicle state (7,) as a :class:`~slam5g.phy.paths.PathSet`
        (module docstring): channel parameters from the interaction points (:func:`path_geometry`),
        g = a sqrt(S + R)^bounces e^{−j2π τ/λ}, τ the TOA [m].  ``los_visible`` False
        drops the LOS path (the scenario's blockage schedule)."""
        s = np.asarray(state, dtype=float)
        raw = self.trace(s[0:3], seed)
        return self._to_pathset(raw, s, los_visible)

    def _to_pathset(self, raw: dict[str, np.ndarray], s: Array, los_visible: bool) -> PathSet:
        inter, objects, prims = raw["interactions"], raw["objects"], raw["primitives"]
        hit = inter != _NONE  # (depth, P)
        bounces = hit.sum(axis=0)
        obj = np.where(hit & (objects != INVALID_SHAPE), objects, 0)
        factor = np.prod(np.where(hit, self._amplitude[obj], 1.0), axis=0)
        first = obj[0]
        source = np.full(len(bounces), BS_SOURCE, dtype=np.int64)
        for i in np.unique(first[bounces > 0]):
            rows = np.flatnonzero((first == i) & (bounces > 0))
            source[rows] = self._landmark[i][prims[0, rows]]
        kind = np.where(inter[0] == _SPECULAR, SPECULAR, DIFFUSE)
        kind = np.where(self._scatterer[first], SCATTERED, kind)
        kind = np.where(bounces > 1, MULTI, kind)
        source = np.where(bounces > 1, UNMODELLED, source)
        kind = np.where(bounces == 0, LOS, kind)
        keep = (bounces > 0) | los_visible
        power = np.sum(np.abs(raw["a"]) ** 2, axis=0)
        stronger = np.argmax(np.abs(raw["a"]), axis=0)
        phase = np.angle(raw["a"][stronger, np.arange(len(power))])
        vertices = raw["vertices"].copy()
        specular = (bounces > 0) & np.all((inter == _SPECULAR) | ~hit, axis=0)
        if specular.any():
            normal = np.zeros((*obj.shape, 3))
            offset = np.zeros(obj.shape)
            for i in np.unique(obj[hit]):
                at = hit & (obj == i)
                normal[at], offset[at] = self._planes[i][0][prims[at]], self._planes[i][1][prims[at]]
            vertices[:, specular] = specular_points(
                normal[:, specular], offset[:, specular], bounces[specular], self.bs, s[0:3]
            )
        z = path_geometry(vertices, bounces, self.bs, s)
        wavelength = SPEED_OF_LIGHT / self.scene.frequency.numpy().item()
        gain = factor * np.sqrt(power) * np.exp(1j * (phase - 2.0 * math.pi * z[:, 0] / wavelength))
        point = np.where((bounces > 0)[:, None], vertices[0], self.bs[None, :])
        # Sionna lists the paths in an order that changes from one solve to the next (its
        # parallel traversal).  The channel tensor sums over paths, so a canonical order (TOA,
        # then the angles and the gain) makes it the same to the bit for the same scene and seed.
        order = np.lexsort((gain.imag, gain.real, *z.T[::-1]))
        rows = order[keep[order]]
        return PathSet.from_z(gain[rows], z[rows], source[rows], kind[rows], point[rows])


def triangle_planes(vertices: Array, faces: NDArray[np.uint32]) -> tuple[Array, Array]:
    """(F, 3) unit normals n and (F,) offsets c = nᵀx of the planes of triangles, in float64."""
    v = np.asarray(vertices, dtype=float)[np.asarray(faces, dtype=np.int64)]  # (F, 3, 3)
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    return n, np.sum(n * v[:, 0], axis=-1)


def specular_points(
    normal: Array, offset: Array, bounces: NDArray[np.int64], bs: Array, position: Array
) -> Array:
    """The exact interaction points of chains of specular reflections (the image method).

    With the planes (n_i, c_i) of the n bounces, the images are I_0 = b and
    I_i = I_{i−1} − 2 (n_iᵀ I_{i−1} − c_i) n_i; going back from x_{n+1} = p, x_i is where the line
    from x_{i+1} to I_i meets plane i.  Sionna's single-precision intersections move a specular
    point by up to 1e-4 m on the paper's walls; these are exact to float64.

    Parameters
    ----------
    normal : (depth, P, 3) unit normals of the planes hit (rows past a path's bounces ignored).
    offset : (depth, P) their offsets c_i [m].
    bounces : (P,) n >= 1.
    bs : (3,) b [m].
    position : (3,) p [m].

    Returns
    -------
    (depth, P, 3) the interaction points (rows past a path's bounces: p).
    """
    depth, count = offset.shape
    images = np.empty((depth + 1, count, 3))
    images[0] = bs
    for i in range(depth):
        d = np.sum(normal[i] * images[i], axis=-1) - offset[i]
        images[i + 1] = images[i] - 2.0 * d[:, None] * normal[i]
    out = np.broadcast_to(position, (depth, count, 3)).copy()
    nxt = np.broadcast_to(position, (count, 3)).copy()
    for i in range(depth - 1, -1, -1):
        on = bounces > i
        w = images[i + 1] - nxt
        den = np.sum(normal[i] * w, axis=-1)
        t = (offset[i] - np.sum(normal[i] * nxt, axis=-1)) / np.where(on & (den != 0.0), den, 1.0)
        x = nxt + t[:, None] * w
        out[i, on] = x[on]
        nxt = np.where(on[:, None], x, nxt)
    return out


def path_geometry(vertices: Array, bounces: NDArray[np.int64], bs: Array, state: Array) -> Array:
    """(P, 5) channel parameters of traced paths from their interaction points, in float64.

    With the chain b → x_1 → … → x_n → p of a path of n bounces (n = 0: the LOS):
    τ = Σ ‖x_{i+1} − x_i‖ + B, AOD = az/el(x_1 − b), AOA = az/el(x_n − p) − (α, 0) in the
    vehicle frame (docs/conventions.md §Measurement).  Sionna computes its delays and angles in
    single precision (errors up to 3e-6 rad); the interaction points are exact to float32
    rounding (1e-5 m at 100 m), which gives the angles to 1e-7 rad.

    Parameters
    ----------
    vertices : (depth, P, 3) interaction points [m] (those past a path's n bounces ignored).
    bounces : (P,) n.
    bs : (3,) base station b [m].
    state : (7,) vehicle state.
    """
    p = state[0:3]
    depth = vertices.shape[0]
    used = np.arange(depth)[:, None] < bounces[None, :]  # (depth, P)
    chain = np.where(used[..., None], vertices, p)  # unused vertices collapse onto p
    start = np.concatenate([np.broadcast_to(bs, (1, *chain.shape[1:])), chain], axis=0)
    ends = np.concatenate([chain, np.broadcast_to(p, (1, *chain.shape[1:]))], axis=0)
    length = np.linalg.norm(ends - start, axis=-1).sum(axis=0)
    rows = np.arange(len(bounces))
    first = np.where((bounces > 0)[:, None], vertices[0], p)
    last = np.where((bounces > 0)[:, None], vertices[np.maximum(bounces - 1, 0), rows], bs)
    aod, _ = az_el(first - bs)
    aoa, _ = az_el(last - p)
    return np.column_stack([length + state[6], wrap(aoa[:, 0] - state[3]), aoa[:, 1], aod])


def raytraced_scenario(scenario: Scenario, config: RaytraceConfig) -> tuple[Scenario, list[SceneObject]]:
    """The scenario whose world the tracer sees, and the objects to trace: the scenario itself
    with :func:`scenario_objects`, or, with a ``scene`` file, the scenario with its surfaces and
    scatterers replaced by the file's (:func:`slam5g.phy.scene_file.read_scene`), the truth of
    the metrics."""
    if config.scene is None:
        return scenario, scenario_objects(scenario, config)
    from slam5g.phy.scene_file import read_scene

    read = read_scene(config.scene, scenario.bs, config)
    return replace(scenario, surfaces=read.surfaces, scatterers=read.scatterers), read.objects


def raytrace_source(
    scenario: Scenario, phy: PhyConfig, config: RaytraceConfig
) -> tuple[Scenario, Callable[[Scenario, PhyConfig, int, ArrayLike, np.random.Generator], PathSet]]:
    """The traced world (:func:`raytraced_scenario`) and its path source for
    :func:`slam5g.phy.simulate.simulate_phy`: (scenario, phy, k, state, rng) -> the traced
    PathSet of step k, each trace seeded from ``rng``, the LOS dropped at the scenario's blocked
    steps.  The scene is built once."""
    world, objects = raytraced_scenario(scenario, config)
    tracer = RayTracer(objects, world.bs, phy, config)

    def source(
        world: Scenario, radio: PhyConfig, k: int, state: ArrayLike, rng: np.random.Generator
    ) -> PathSet:
        seed = int(rng.integers(0, 2**31 - 1))
        return tracer.paths(state, seed, world.sensor.los_visible(k))

    return world, source


def raytrace_record(config: RaytraceConfig) -> dict[str, Any]:
    """The settings as plain data for a measurement file (unset ``ground``/``scene`` left out);
    :func:`parse_raytrace` reads it back equal."""
    record = asdict(config)
    record["materials"] = dict(config.materials)
    return {key: value for key, value in record.items() if value is not None}
