"""Payloads from mesh files (OBJ, STL, PLY, OFF, glTF / GLB): the objects users bring from CAD or a scan.

:func:`read_mesh_payload` turns a triangle mesh and a mass into a :class:`~decplm.usd.payload.Payload`:

1. **Read** with trimesh (a glTF / GLB scene is flattened into one mesh with its node transforms), scaled from the
   file's length unit to metres and turned so its up axis becomes +z (:class:`MeshPayloadConfig`; metres and +z
   by default).
2. **Repair** what trimesh can: merge duplicate vertices, drop degenerate and duplicate faces and unused
   vertices, fill small holes, make the winding consistent with outward normals. A mesh still open after that,
   or left with no faces, is refused (:class:`~decplm.errors.MeshFormatError`, one line saying which).
3. **Collide** with convex shapes, the only meshes MuJoCo collides: the convex hull when the object is convex
   (its hull holds at most ``convex_tolerance`` more volume than the mesh), else a convex decomposition by
   CoACD (Wei et al., SIGGRAPH 2022). Every part is touchable: the contact placement
   (:func:`decplm.usd.contacts.place_contact_frames`) puts pads on what the robots will touch.
4. **Mass properties** come from the repaired mesh itself (uniform density at the given mass), not from the
   parts, which overlap a little and round the object's hollows off; the mesh is also written as the payload's
   visual geometry (:func:`decplm.usd.payload.add_payload_prim`).

The root frame is every payload's: origin at the centre of the bounding box of the collision shapes, z up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from decplm.errors import DecplmError, MeshFormatError
from decplm.usd.payload import Payload, PayloadShape

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf")
"""File suffixes read as meshes (case-insensitive)."""

LENGTH_UNITS = {"m": 1.0, "dm": 0.1, "cm": 0.01, "mm": 0.001, "in": 0.0254, "ft": 0.3048}
"""Length units a mesh file may be written in, in metres per unit."""

UP_AXES = ("+z", "-z", "+y", "-y", "+x", "-x")
"""Axes a mesh file may call up."""


@dataclass(frozen=True)
class MeshPayloadConfig:
    """How a mesh file becomes a payload."""

    unit: str = "m"
    """Length unit of the file's coordinates, one of :data:`LENGTH_UNITS` (CAD exports are often ``mm``)."""
    up_axis: str = "+z"
    """The file's up axis, one of :data:`UP_AXES` (glTF's is ``+y``); it is turned onto +z."""
    convex_tolerance: float = 0.02
    """Largest excess volume of the convex hull over the mesh [fraction of the mesh's volume] for the object to
    count as convex and collide as its hull; more, and it is decomposed."""
    decomposition_threshold: float = 0.05
    """CoACD's concavity threshold [-]: lower cuts more finely into more parts."""
    max_convex_parts: int = 16
    """Most convex parts CoACD may leave (it merges the closest above this); -1 for no limit."""
    decomposition_iterations: int = 100
    """CoACD's Monte-Carlo tree search iterations per cut (its default is 150; fewer is faster, cuts less well)."""
    decomposition_resolution: int = 1000
    """CoACD's sampling resolution for its concavity metric (its default is 2000)."""
    max_hull_vertices: int = 128
    """Most vertices of one convex collision shape; a hull with more keeps the ones farthest apart. Written as
    ``newton:maxHullVertices`` so Newton collides exactly the hull placed on (its own default cap is 64)."""
    max_extent: float = 10.0
    """Largest size a payload may have [m]: a bigger mesh was most likely written in another unit."""
    seed: int = 0
    """Seed of CoACD's random choices, so a file gives the same parts every time."""

    def __post_init__(self) -> None:
        if self.unit not in LENGTH_UNITS:
            raise DecplmError(f"unknown mesh unit {self.unit!r}; choose one of {', '.join(LENGTH_UNITS)}")
        if self.up_axis not in UP_AXES:
            raise DecplmError(f"unknown up axis {self.up_axis!r}; choose one of {', '.join(UP_AXES)}")
        if not self.convex_tolerance >= 0.0:
            raise DecplmError(f"convex_tolerance must be a non-negative fraction, got {self.convex_tolerance}")
        if self.max_hull_vertices < 4:
            raise DecplmError(f"a convex shape needs at least 4 vertices, max_hull_vertices is {self.max_hull_vertices}")

    @property
    def meters_per_unit(self) -> float:
        return LENGTH_UNITS[self.unit]


def is_mesh_file(path: str | Path) -> bool:
    """Whether a payload argument names a mesh file (by its suffix, :data:`MESH_SUFFIXES`)."""
    return Path(str(path)).suffix.lower() in MESH_SUFFIXES


def _up_rotation(up_axis: str) -> np.ndarray:
    """The 3x3 rotation taking the file's up axis onto +z (a quarter or half turn about x or y)."""
    turns = {
        "+z": np.eye(3),
        "-z": np.diag([1.0, -1.0, -1.0]),  # half turn about x
        "+y": np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]),  # +90 deg about x: y -> z
        "-y": np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]),  # -90 deg about x: -y -> z
        "+x": np.array([[0, 0, -1.0], [0, 1.0, 0], [1.0, 0, 0]]),  # -90 deg about y: x -> z
        "-x": np.array([[0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]]),  # +90 deg about y: -x -> z
    }
    return turns[up_axis]


def read_mesh(path: str | Path, config: MeshPayloadConfig = MeshPayloadConfig()) -> trimesh.Trimesh:
    """Read, scale, turn and repair a mesh file into a closed triangle mesh in metres, z up (not yet centred).

    Raises:
        MeshFormatError: the file does not exist or cannot be read as a mesh, has no usable faces, or is open
            (holes trimesh cannot fill), or has no volume.
    """
    path = Path(path)
    if not path.exists():
        raise MeshFormatError(f"mesh file {path} does not exist")
    if not is_mesh_file(path):
        raise MeshFormatError(f"{path} is not a mesh file decplm reads ({', '.join(MESH_SUFFIXES)})")
    try:
        loaded = trimesh.load(str(path), force="mesh")
    except Exception as exc:  # trimesh's loaders raise whatever their parser does
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise MeshFormatError(f"cannot read {path} as a mesh: {first}") from exc
    faces = getattr(loaded, "faces", None)
    if not isinstance(loaded, trimesh.Trimesh) or faces is None or len(faces) == 0:
        raise MeshFormatError(f"{path} has no faces: a payload needs a closed surface of triangles, not points or lines")
    mesh = loaded.copy()
    transform = np.eye(4)
    transform[:3, :3] = _up_rotation(config.up_axis) * config.meters_per_unit
    mesh.apply_transform(transform)
    if not np.all(np.isfinite(mesh.vertices)):
        raise MeshFormatError(f"{path} has vertices that are not finite numbers")
    _repair(mesh)
    if len(mesh.faces) == 0:
        raise MeshFormatError(f"{path} has no usable faces: every triangle is degenerate (no area)")
    if not mesh.is_watertight:
        boundary = len(trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1))
        detail = f"{boundary} edges border a hole" if boundary else "some edges are shared by more than two faces"
        raise MeshFormatError(
            f"{path} is an open mesh ({detail}, too large for trimesh to fill): a payload needs a closed surface to "
            "have a volume; close it in the authoring tool"
        )
    if not mesh.volume > 0.0:
        raise MeshFormatError(f"{path} encloses no volume")
    extent = mesh.extents.max()
    if extent > config.max_extent:
        raise MeshFormatError(
            f"{path} is {extent:.3g} m across read in {config.unit!r}: more than {config.max_extent:g} m; give the "
            f"file's unit (one of {', '.join(LENGTH_UNITS)})"
        )
    return mesh


def _repair(mesh: trimesh.Trimesh) -> None:
    """trimesh's repairs, in place: what a CAD export or a scan most often needs to become a closed solid."""
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0:
        return
    trimesh.repair.fill_holes(mesh)
    trimesh.repair.fix_normals(mesh)  # consistent winding, normals pointing out (a positive volume)


def _capped_hull(points: np.ndarray, max_vertices: int) -> trimesh.Trimesh:
    """The convex hull of ``points``, with at most ``max_vertices`` vertices: past that, the hull of the hull
    vertices that a farthest-point sweep picks (deterministic: it starts at the vertex farthest from the centre)."""
    hull = trimesh.Trimesh(points).convex_hull
    vertices = np.asarray(hull.vertices)
    if len(vertices) <= max_vertices:
        return hull
    centre = vertices.mean(axis=0)
    chosen = [int(np.argmax(np.linalg.norm(vertices - centre, axis=1)))]
    distance = np.linalg.norm(vertices - vertices[chosen[0]], axis=1)
    while len(chosen) < max_vertices:
        chosen.append(int(np.argmax(distance)))
        distance = np.minimum(distance, np.linalg.norm(vertices - vertices[chosen[-1]], axis=1))
    return trimesh.Trimesh(vertices[chosen]).convex_hull


def convex_parts(mesh: trimesh.Trimesh, config: MeshPayloadConfig = MeshPayloadConfig()) -> list[trimesh.Trimesh]:
    """Convex collision shapes of a closed mesh: its hull if it is convex (:attr:`MeshPayloadConfig.convex_tolerance`),
    else CoACD's decomposition, each part its own (capped) convex hull."""
    hull = _capped_hull(mesh.vertices, config.max_hull_vertices)
    if hull.volume <= mesh.volume * (1.0 + config.convex_tolerance):
        return [hull]
    import coacd

    coacd.set_log_level("error")
    pieces = coacd.run_coacd(
        coacd.Mesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int32)),
        threshold=config.decomposition_threshold,
        max_convex_hull=config.max_convex_parts,
        mcts_iterations=config.decomposition_iterations,
        resolution=config.decomposition_resolution,
        max_ch_vertex=config.max_hull_vertices,
        preprocess_mode="off",  # the mesh is closed already (read_mesh); remeshing would only move its surface
        seed=config.seed,
    )
    parts = [_capped_hull(np.asarray(v), config.max_hull_vertices) for v, _ in pieces if len(v) >= 4]
    parts = [p for p in parts if p.volume > 1e-9]
    if not parts:
        raise DecplmError("the convex decomposition left no part with a volume")
    return parts


def read_mesh_payload(
    path: str | Path, mass: float | None, config: MeshPayloadConfig = MeshPayloadConfig()
) -> Payload:
    """A rigid payload from a mesh file: convex collision parts, the mesh's own mass properties at ``mass``.

    Args:
        path: a mesh file (:data:`MESH_SUFFIXES`).
        mass: the payload's mass [kg]; a mesh has none of its own.
        config: the file's unit and up axis, and how it is decomposed.

    Raises:
        DecplmError: no mass given.
        MeshFormatError: the file is unreadable, has no usable faces, is open, or is implausibly large.
    """
    if mass is None:
        raise DecplmError(f"a mesh payload ({Path(path).name}) has no mass of its own: give its mass in kg (--mass)")
    if not (mass > 0.0 and math.isfinite(mass)):
        raise DecplmError(f"payload mass must be a positive number of kilograms, got {mass}")
    mesh = read_mesh(path, config)
    parts = convex_parts(mesh, config)
    lo = np.min([p.bounds[0] for p in parts], axis=0)
    hi = np.max([p.bounds[1] for p in parts], axis=0)
    centre = 0.5 * (lo + hi)
    mesh.apply_translation(-centre)
    shapes = tuple(
        PayloadShape(
            name=f"convex_{i}", kind="mesh", position=(0.0, 0.0, 0.0), size=(),
            vertices=np.asarray(p.vertices) - centre, faces=np.asarray(p.faces),
        )
        for i, p in enumerate(parts)
    )
    return Payload("mesh", shapes, float(mass), source=str(path), solid=mesh)


__all__ = ["LENGTH_UNITS", "MESH_SUFFIXES", "UP_AXES", "MeshPayloadConfig", "convex_parts", "is_mesh_file",
           "read_mesh", "read_mesh_payload"]
