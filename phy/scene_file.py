"""Mitsuba/Sionna scene files as the ray tracer's world (docs/raytrace.md §Scene files).

Reading (:func:`read_scene`): every object's triangles are grouped into planar faces (equal
normal and offset), and each face group of at least ``min_face_area`` becomes a surface whose
plane, fitted by SVD to its vertices, gives the virtual anchor v = b − 2 (nᵀb − c) n and whose
bounding rectangle in the plane gives its extent.  Coplanar faces of the same type, on several
objects (the façades of a street), are one surface, since they share one VA; the faces of a
closed mesh (a solid) that face away from the BS (outward normals: the winding, turned by the
sign of the mesh's volume) are no surface, since the BS
cannot light them (roofs above it, floors, back walls); its type comes from the object's material (the
``[raytrace.materials]`` table, else a material named SM, MR or VR, else SM for a material that
does not scatter and VR for one that does; a material named ``ground-material`` is
unmodelled).  An object with no face group that large is a point scatterer at its
area-weighted centroid; smaller faces of larger objects are traced but are no landmark
(unmodelled).  Materials mapped to ``drop`` are left out of the scene, ``unmodelled``
ones are traced and labelled unmodelled.  Every traced object gets the material of its type
(docs/raytrace.md §Materials), so the scene file gives the geometry and the types.

Writing (:func:`write_scene`): a scenario's walls as ASCII PLY meshes and an XML scene whose
radio materials are named after the surface types, which :func:`read_scene` reads back to the
same surfaces.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from slam5g.model.environment import Scatterer, Surface, virtual_anchor_from_plane
from slam5g.model.scenario import Scenario
from slam5g.phy.geometric import DEFAULT_ROUGHNESS
from slam5g.phy.raytrace import (
    UNMODELLED,
    Material,
    RaytraceConfig,
    SceneObject,
    material,
    scenario_objects,
    triangle_planes,
)
from slam5g.phy.sionna_env import sionna_rt

Array = NDArray[np.float64]

#: Two triangles are coplanar when their normals differ by less than this angle [rad] and their
#: offsets by less than COPLANAR_OFFSET [m].
COPLANAR_ANGLE = 1e-3
COPLANAR_OFFSET = 0.01
#: The material :func:`write_scene` gives the ground, which :func:`read_scene` takes as unmodelled.
GROUND_MATERIAL = "ground-material"
#: A plane this close to the BS [m] has no usable virtual anchor.
MIN_BS_DISTANCE = 1.0


@dataclass(frozen=True)
class SceneRead:
    """What a scene file gave: the surfaces and scatterers (truth, in landmark order), the
    objects to trace, and one line per object saying what became of it."""

    surfaces: tuple[Surface, ...]
    scatterers: tuple[Scatterer, ...]
    objects: list[SceneObject]
    notes: tuple[str, ...]


def face_groups(vertices: Array, faces: NDArray[np.uint32], bs: Array) -> NDArray[np.int64]:
    """(F,) group index of each triangle: coplanar triangles (normals oriented away from the BS)
    share one; groups numbered in order of first appearance."""
    n, c = triangle_planes(vertices, faces)
    centroid = np.asarray(vertices, dtype=float)[faces.astype(np.int64)].mean(axis=1)
    flip = np.sum(n * (centroid - bs), axis=-1) < 0.0
    n[flip], c[flip] = -n[flip], -c[flip]
    group = np.full(len(faces), -1, dtype=np.int64)
    reps: list[int] = []
    cos_tol = math.cos(COPLANAR_ANGLE)
    for f in range(len(faces)):
        if reps:
            r = np.array(reps)
            match = np.flatnonzero((n[r] @ n[f] > cos_tol) & (np.abs(c[r] - c[f]) < COPLANAR_OFFSET))
            if match.size:
                group[f] = group[r[match[0]]]
                continue
        group[f] = len(reps)
        reps.append(f)
    return group


def fit_surface(vertices: Array, bs: Array, kind: str) -> tuple[Surface, float]:
    """The surface of a planar face group's vertices (V, 3) and its distance from the BS [m]:
    the SVD plane through their centroid, its VA, and the bounding rectangle in the plane
    (edges along e_1 = ẑ × n / ‖ẑ × n‖ and e_2 = n × e_1, as the default extent's)."""
    x = np.asarray(vertices, dtype=float)
    centre = x.mean(axis=0)
    n = np.linalg.svd(x - centre)[2][-1]
    if n @ (centre - bs) < 0.0:
        n = -n
    e1 = np.cross([0.0, 0.0, 1.0], n)
    e1 = e1 / np.linalg.norm(e1) if np.linalg.norm(e1) > 1e-9 else np.array([1.0, 0.0, 0.0])
    e2 = np.cross(n, e1)
    ab = (x - centre) @ np.stack([e1, e2]).T
    low, high = ab.min(axis=0), ab.max(axis=0)
    corner = centre + low[0] * e1 + low[1] * e2
    extent = tuple(
        tuple(float(v) for v in w) for w in (corner, (high[0] - low[0]) * e1, (high[1] - low[1]) * e2)
    )
    va = virtual_anchor_from_plane(centre, n, bs)
    return Surface(kind, tuple(float(v) for v in va), None, extent), float(n @ (centre - bs))  # type: ignore[arg-type]


def is_closed(vertices: Array, faces: NDArray[np.uint32]) -> bool:
    """Whether a triangle mesh is closed (a solid): every edge, between vertices identified by
    their positions to 1 mm, is shared by exactly two triangles."""
    key = np.unique(np.round(np.asarray(vertices, dtype=float) * 1e3), axis=0, return_inverse=True)[1]
    f = key.reshape(-1)[np.asarray(faces, dtype=np.int64)]
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return bool(np.all(counts == 2))


def signed_volume(vertices: Array, faces: NDArray[np.uint32]) -> float:
    """Σ x_0ᵀ(x_1 × x_2) / 6 over the triangles: the volume of a closed mesh, negative when its
    winding makes the normals point inwards."""
    v = np.asarray(vertices, dtype=float)[np.asarray(faces, dtype=np.int64)]
    return float(np.sum(v[:, 0] * np.cross(v[:, 1], v[:, 2])) / 6.0)


def surface_plane_of(surface: Surface, bs: Array) -> tuple[Array, float]:
    """The unit normal n (away from the BS) and offset c = nᵀx of a surface's plane."""
    va = np.asarray(surface.virtual_anchor, dtype=float)
    n = (va - bs) / np.linalg.norm(va - bs)
    return n, float(n @ (0.5 * (va + bs)))


def _merge(
    planes: list[tuple[str, Array, float, list[Array]]], kind: str, n: Array, c: float, x: Array
) -> int:
    """The index of the surface of type ``kind`` in the plane (n, c), added when there is none
    (coplanar faces of several objects are one surface: they share one VA); its vertices grow."""
    for j, (other, m, d, points) in enumerate(planes):
        if other == kind and n @ m > math.cos(COPLANAR_ANGLE) and abs(c - d) < COPLANAR_OFFSET:
            points.append(x)
            return j
    planes.append((kind, n, c, [x]))
    return len(planes) - 1


def _type_of(name: str, scattering: float, config: RaytraceConfig) -> str:
    if name in config.materials:
        return config.materials[name]
    if name in DEFAULT_ROUGHNESS:
        return name
    if name == GROUND_MATERIAL:
        return "unmodelled"
    return "SM" if scattering == 0.0 else "VR"


def _triangle_areas(vertices: Array, faces: NDArray[np.uint32]) -> Array:
    v = vertices[faces.astype(np.int64)]
    return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=-1)


def read_scene(path: str, bs: ArrayLike, config: RaytraceConfig) -> SceneRead:
    """Surfaces, scatterers and traced objects of a Mitsuba/Sionna XML scene (module docstring).

    Raises
    ------
    FileNotFoundError : no such file.
    """
    if not os.path.isfile(path):
        raise FileNotFoundError(2, "no such scene file", path)
    rt = sionna_rt()
    import mitsuba as mi

    b = np.asarray(bs, dtype=float)
    scene = rt.load_scene(path, merge_shapes=False)
    planes: list[tuple[str, Array, float, list[Array]]] = []  # type, n, c, vertices of each surface
    pending: list[
        tuple[str, Array, NDArray[np.uint32], Material, NDArray[np.int64] | None, Array | None]
    ] = []
    notes = []
    for name, obj in sorted(scene.objects.items()):
        params = mi.traverse(obj.mi_mesh)
        vertices = np.asarray(params["vertex_positions"], dtype=float).reshape(-1, 3)
        faces = np.asarray(params["faces"], dtype=np.uint32).reshape(-1, 3)
        radio = obj.radio_material
        kind = _type_of(
            radio.name, float(np.asarray(getattr(radio, "scattering_coefficient", 0.0)).ravel()[0]), config
        )
        if kind == "drop":
            notes.append(f"{name}: material {radio.name!r} dropped")
            continue
        traced = material(DEFAULT_ROUGHNESS[config.ground_type if kind == "unmodelled" else kind], name)
        if kind == "unmodelled":
            pending.append((name, vertices, faces, traced, np.full(len(faces), UNMODELLED), None))
            notes.append(f"{name}: material {radio.name!r} traced, unmodelled")
            continue
        group = face_groups(vertices, faces, b)
        area = np.bincount(group, weights=_triangle_areas(vertices, faces))
        landmark = np.full(len(faces), UNMODELLED, dtype=np.int64)
        closed = is_closed(vertices, faces)
        winding, _ = triangle_planes(vertices, faces)
        winding *= np.sign(signed_volume(vertices, faces)) or 1.0  # outward normals
        made = back = 0
        for g in np.flatnonzero(area >= config.min_face_area):
            rows = np.flatnonzero(group == g)
            x = vertices[np.unique(faces[rows].astype(np.int64))]
            if closed and winding[rows[0]] @ (b - x.mean(axis=0)) <= 0.0:
                back += 1  # the inside of a solid: the BS cannot light it
                continue
            surface, distance = fit_surface(x, b, kind)
            if distance < MIN_BS_DISTANCE:
                continue
            n, c = surface_plane_of(surface, b)
            landmark[rows] = _merge(planes, kind, n, c, x)
            made += 1
        if made or back:
            pending.append((name, vertices, faces, traced, landmark, None))
            notes.append(
                f"{name}: {made} {kind} face(s), {back} facing away from the BS and "
                f"{int(np.sum(area < config.min_face_area))} small ones unmodelled"
            )
        else:
            weights = _triangle_areas(vertices, faces)
            centroid = (vertices[faces.astype(np.int64)].mean(axis=1) * weights[:, None]).sum(
                axis=0
            ) / weights.sum()
            pending.append(
                (name, vertices, faces, Material(1.0, "lambertian", 0, math.sqrt(0.8)), None, centroid)
            )
            notes.append(f"{name}: non-planar, a point scatterer at {np.round(centroid, 2).tolist()}")
    surfaces = [fit_surface(np.vstack(x), b, kind)[0] for kind, _, _, x in planes]
    scatterers = []
    objects = []
    for name, vertices, faces, traced, landmark, centroid in pending:
        if centroid is not None:
            landmark = np.full(len(faces), len(surfaces) + len(scatterers), dtype=np.int64)
            scatterers.append(Scatterer(tuple(float(v) for v in centroid)))  # type: ignore[arg-type]
        objects.append(SceneObject(name, vertices, faces, traced, landmark, scatterer=centroid is not None))
    return SceneRead(tuple(surfaces), tuple(scatterers), objects, tuple(notes))


def _ply(vertices: Array, faces: NDArray[np.uint32]) -> str:
    head = [
        "ply",
        "format ascii 1.0",
        f"element vertex {len(vertices)}",
        "property float x",
        "property float y",
        "property float z",
        f"element face {len(faces)}",
        "property list uchar int vertex_indices",
        "end_header",
    ]
    body = [" ".join(f"{v:.9g}" for v in row) for row in vertices]
    body += ["3 " + " ".join(str(int(i)) for i in row) for row in faces]
    return "\n".join(head + body) + "\n"


def write_scene(scenario: Scenario, path: str, config: RaytraceConfig | None = None) -> list[str]:
    """Write a scenario's walls (and scatterer cubes, and ground) as a Sionna XML scene with PLY
    meshes beside it in ``meshes/``; materials are named after the surface types (GROUND_MATERIAL
    for the ground).  Returns the files written."""
    config = config or RaytraceConfig()
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(os.path.join(folder, "meshes"), exist_ok=True)
    objects = scenario_objects(scenario, config)
    names = {}
    for obj in objects:
        if obj.name == "ground":
            names[obj.name] = GROUND_MATERIAL
        elif obj.scatterer:
            names[obj.name] = "scatterer-material"
        else:
            names[obj.name] = obj.name.split("-")[-1]
    written = []
    xml = ['<scene version="2.1.0">']
    for mat in sorted(set(names.values())):
        s_a = {"scatterer-material": 1.0, GROUND_MATERIAL: 0.0}.get(mat)
        if s_a is None:
            s_a = material(DEFAULT_ROUGHNESS[mat]).scattering_coefficient
        xml += [
            f'  <bsdf type="radio-material" id="{mat}">',
            '    <float name="relative_permittivity" value="1.0"/>',
            '    <float name="conductivity" value="1e7"/>',
            f'    <float name="scattering_coefficient" value="{s_a:.9g}"/>',
            "  </bsdf>",
        ]
    for obj in objects:
        mesh = os.path.join("meshes", f"{obj.name}.ply")
        with open(os.path.join(folder, mesh), "w") as f:
            f.write(_ply(obj.vertices, obj.faces))
        written.append(os.path.join(folder, mesh))
        xml += [
            f'  <shape type="ply" id="mesh-{obj.name}">',
            f'    <string name="filename" value="{mesh}"/>',
            '    <boolean name="face_normals" value="true"/>',
            f'    <ref id="{names[obj.name]}" name="bsdf"/>',
            "  </shape>",
        ]
    xml.append("</scene>")
    with open(path, "w") as f:
        f.write("\n".join(xml) + "\n")
    return [path, *written]
