"""Payloads: the objects a team carries, as rigid bodies made of collision primitives.

A payload is described in its own root frame (origin at the geometric centre of its bounding box, z up) by a list
of primitives. Its mass properties come from trimesh over the union of those primitives (uniform density),
so compound shapes such as the couch get a correct centre of mass and inertia. Shapes flagged ``touchable``
are where pads may press: contact frames are placed on their near-vertical outward faces.

A payload may also come from a USD file written by someone else: :func:`read_payload_usd` reads any stage whose
default prim is a UsdPhysics rigid body with collision shapes (cube, sphere, cylinder, capsule, mesh) and a mass,
or from a mesh file (OBJ, STL, PLY, OFF, glTF / GLB): :mod:`decplm.usd.mesh_payload` decomposes it into convex
collision shapes and keeps the mesh itself as the payload's ``solid`` (its mass properties and visual geometry).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import trimesh

from decplm.errors import DecplmError, UsdFormatError
from decplm.usd.robot import ContactMaterial

# Cardboard / wood against rubber, §5.2 of the facts: the pair takes the larger value (MuJoCo), so the pad's
# rubber decides pad contacts; this value decides the payload's contact with the ground.
PAYLOAD_SURFACE = ContactMaterial("payload_surface", 0.6, 0.5)

PAYLOAD_KINDS = ("box", "log", "barrel", "couch")


@dataclass(frozen=True)
class PayloadShape:
    """One collision primitive of a payload, in the payload root frame."""

    name: str
    kind: str
    """``box`` | ``cylinder`` | ``sphere`` | ``capsule`` | ``mesh``."""
    position: tuple[float, float, float]
    """Centre [m]."""
    size: tuple[float, ...]
    """box: full extents (x, y, z); cylinder / capsule: (radius, length); sphere: (radius,) [m]."""
    axis: str = "Z"
    """Cylinder / capsule axis."""
    rotation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    """Orientation, quaternion (x, y, z, w)."""
    touchable: bool = True
    """Whether robots may press their pads on this shape."""
    vertices: np.ndarray | None = None
    """Mesh vertices (V, 3) [m] in the shape frame (mesh only)."""
    faces: np.ndarray | None = None
    """Mesh triangles (F, 3) (mesh only)."""


@dataclass(frozen=True)
class Payload:
    """A rigid payload: primitives, mass and (derived) inertia."""

    kind: str
    """``box``, ``log``, ``barrel``, ``couch``, ``usd`` (read from a USD file) or ``mesh`` (from a mesh file)."""
    shapes: tuple[PayloadShape, ...]
    mass: float
    """Mass [kg]."""
    material: ContactMaterial = PAYLOAD_SURFACE
    source: str | None = None
    """Path of the USD or mesh file it was read from, if any."""
    solid: trimesh.Trimesh | None = field(default=None, compare=False, repr=False)
    """The closed surface a mesh payload was made from, in the root frame [m]: its mass properties come from it
    (not from the collision shapes, which only approximate it) and it is written as the visual mesh. None: the
    payload is its shapes."""
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        if not self.shapes:
            raise DecplmError(f"payload {self.kind!r} has no collision shapes")
        if not (self.mass > 0.0 and np.isfinite(self.mass)):
            raise DecplmError(f"payload mass must be a positive number of kilograms, got {self.mass}")

    # -- geometry ------------------------------------------------------------------------------------------
    def mesh(self, touchable_only: bool = False) -> trimesh.Trimesh:
        """The payload's surface as one triangle mesh in its root frame (primitives concatenated)."""
        key = ("mesh", touchable_only)
        if key not in self._cache:
            parts = [shape_mesh(s) for s in self.shapes if s.touchable or not touchable_only]
            if not parts:
                raise DecplmError(f"payload {self.kind!r} has no touchable shape for the pads")
            self._cache[key] = trimesh.util.concatenate(parts)
        return self._cache[key]

    @property
    def bounds(self) -> np.ndarray:
        """Axis-aligned bounds in the root frame, (2, 3) [m]."""
        return self.mesh().bounds

    @property
    def rest_height(self) -> float:
        """Root height above the ground when the payload rests on its lowest point [m]."""
        return float(-self.bounds[0, 2])

    def mass_properties(self) -> tuple[np.ndarray, np.ndarray]:
        """Centre of mass (3,) [m] and inertia about it (3, 3) [kg·m²] for uniform density over the union of the
        shapes, or over the :attr:`solid` where there is one."""
        if "inertia" not in self._cache:
            parts = [self.solid] if self.solid is not None else [shape_mesh(s) for s in self.shapes]
            volumes = np.array([p.volume for p in parts])
            if np.any(volumes <= 0):
                raise DecplmError(f"payload {self.kind!r} has a shape with no volume (is a mesh open?)")
            density = self.mass / volumes.sum()
            com = sum(p.center_mass * v for p, v in zip(parts, volumes)) / volumes.sum()
            inertia = np.zeros((3, 3))
            for p, v in zip(parts, volumes):
                m = density * v
                d = p.center_mass - com
                # trimesh's moment_inertia is about the part's own centre of mass for unit density.
                inertia += p.moment_inertia * density + m * (np.dot(d, d) * np.eye(3) - np.outer(d, d))
            self._cache["inertia"] = (com, inertia)
        return self._cache["inertia"]

    def with_mass(self, mass: float) -> Payload:
        return replace(self, mass=float(mass), _cache={})

    def describe(self) -> str:
        lo, hi = self.bounds
        ext = hi - lo
        return f"{self.kind}, {self.mass:g} kg, {ext[0]:.2f} x {ext[1]:.2f} x {ext[2]:.2f} m"


def _quat_matrix(q) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.asarray(q, dtype=float)).as_matrix()


def shape_mesh(shape: PayloadShape) -> trimesh.Trimesh:
    """A watertight triangle mesh of one primitive, in the payload frame."""
    if shape.kind == "box":
        mesh = trimesh.creation.box(extents=shape.size)
    elif shape.kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=shape.size[0])
    elif shape.kind in ("cylinder", "capsule"):
        radius, length = shape.size
        if shape.kind == "cylinder":
            mesh = trimesh.creation.cylinder(radius=radius, height=length, sections=64)
        else:
            mesh = trimesh.creation.capsule(radius=radius, height=length, count=[32, 32])
        to_axis = {"Z": np.eye(3), "X": _quat_matrix([0, np.sqrt(0.5), 0, np.sqrt(0.5)]), "Y": _quat_matrix([-np.sqrt(0.5), 0, 0, np.sqrt(0.5)])}
        tf = np.eye(4)
        tf[:3, :3] = to_axis[shape.axis]
        mesh.apply_transform(tf)
    elif shape.kind == "mesh":
        mesh = trimesh.Trimesh(vertices=shape.vertices, faces=shape.faces, process=True)
    else:
        raise DecplmError(f"unknown payload shape kind {shape.kind!r}")
    tf = np.eye(4)
    tf[:3, :3] = _quat_matrix(shape.rotation)
    tf[:3, 3] = shape.position
    mesh.apply_transform(tf)
    return mesh


# -------------------------------------------------------------------------------------------------------------
# The built-in payloads (SPEC §6)
# -------------------------------------------------------------------------------------------------------------

DEFAULT_BOX_SIZE = (1.0, 1.5, 0.7)  # team experiments, 2 kg
SMALL_BOX_SIZE = (0.5, 0.4, 0.7)  # the 2-robot box


def make_box(size=DEFAULT_BOX_SIZE, mass: float = 2.0) -> Payload:
    size = tuple(float(v) for v in size)
    if len(size) != 3 or min(size) <= 0:
        raise DecplmError(f"box size must be three positive lengths in metres, got {size}")
    return Payload("box", (PayloadShape("box", "box", (0.0, 0.0, 0.0), size),), mass)


def make_log(mass: float = 2.0, radius: float = 0.2, length: float = 1.0) -> Payload:
    """A wooden log lying on the ground: a horizontal cylinder along x.

    It is 0.4 m thick because a standing robot's pad reaches no lower than about 0.28 m
    (:class:`decplm.usd.contacts.PlacementConfig`); the pads press its end caps above the axis.
    """
    return Payload("log", (PayloadShape("log", "cylinder", (0.0, 0.0, 0.0), (radius, length), axis="X"),), mass)


def make_barrel(mass: float = 3.0, radius: float = 0.3, height: float = 0.9) -> Payload:
    """An upright barrel: a vertical cylinder."""
    return Payload("barrel", (PayloadShape("barrel", "cylinder", (0.0, 0.0, 0.0), (radius, height)),), mass)


def make_couch(mass: float = 10.0, width: float = 1.8, depth: float = 0.8) -> Payload:
    """A couch: a seat block, a back rest along its rear (−y) edge and two arm rests at its ends (±x).

    The whole couch is 0.8 m tall (seat 0.4 m + back 0.4 m); the arms stand 0.25 m above the seat.
    """
    seat_h, back_h, back_t, arm_h, arm_t = 0.4, 0.4, 0.2, 0.25, 0.2
    z0 = -(seat_h + back_h) / 2  # root at the centre of the bounding box
    shapes = (
        PayloadShape("seat", "box", (0.0, 0.0, z0 + seat_h / 2), (width, depth, seat_h)),
        PayloadShape("back", "box", (0.0, -depth / 2 + back_t / 2, z0 + seat_h + back_h / 2), (width, back_t, back_h)),
        PayloadShape(
            "arm_left", "box", (-width / 2 + arm_t / 2, back_t / 2, z0 + seat_h + arm_h / 2), (arm_t, depth - back_t, arm_h)
        ),
        PayloadShape(
            "arm_right", "box", (width / 2 - arm_t / 2, back_t / 2, z0 + seat_h + arm_h / 2), (arm_t, depth - back_t, arm_h)
        ),
    )
    return Payload("couch", shapes, mass)


def make_payload(kind: str, size=None, mass: float | None = None) -> Payload:
    """A built-in payload by name; ``size`` applies to boxes only, ``mass`` overrides the default."""
    if kind not in PAYLOAD_KINDS:
        raise DecplmError(f"unknown payload {kind!r}; choose one of {', '.join(PAYLOAD_KINDS)} or give a .usd file")
    if size is not None and kind != "box":
        raise DecplmError(f"--size applies to boxes only, not to a {kind}")
    builders = {"box": lambda: make_box(size or DEFAULT_BOX_SIZE), "log": make_log, "barrel": make_barrel, "couch": make_couch}
    payload = builders[kind]()
    return payload if mass is None else payload.with_mass(mass)


# -------------------------------------------------------------------------------------------------------------
# USD
# -------------------------------------------------------------------------------------------------------------


def add_payload_prim(stage, path: str, payload: Payload, position=(0.0, 0.0, 0.0), yaw: float = 0.0):
    """Author the payload as a rigid body at ``path`` with full mass properties and its collision shapes."""
    from pxr import Sdf, UsdGeom, UsdPhysics

    from decplm.usd import stage as usd_stage

    com, inertia = payload.mass_properties()
    c, s = np.cos(yaw), np.sin(yaw)
    rotation = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    prim = usd_stage.add_rigid_body(stage, path, position, rotation, payload.mass, com, inertia)
    prim.CreateAttribute("decplm:kind", Sdf.ValueTypeNames.String).Set("payload")
    prim.CreateAttribute("decplm:payloadKind", Sdf.ValueTypeNames.String).Set(payload.kind)
    material = usd_stage.define_material(stage, payload.material)
    for shape in payload.shapes:
        if shape.kind == "mesh":
            mesh = UsdGeom.Mesh.Define(stage, f"{path}/{shape.name}")
            mesh.CreatePointsAttr([tuple(map(float, v)) for v in shape.vertices])
            mesh.CreateFaceVertexCountsAttr([3] * len(shape.faces))
            mesh.CreateFaceVertexIndicesAttr([int(i) for i in np.asarray(shape.faces).ravel()])
            usd_stage.set_local_pose(mesh.GetPrim(), shape.position, _quat_matrix(shape.rotation))
            UsdPhysics.CollisionAPI.Apply(mesh.GetPrim())
            UsdPhysics.MeshCollisionAPI.Apply(mesh.GetPrim()).CreateApproximationAttr("convexHull")
            # Newton re-hulls a mesh collider with at most 64 vertices unless told otherwise: keep this hull whole,
            # so the physics touches the surface the contact frames were placed on.
            mesh.GetPrim().CreateAttribute("newton:maxHullVertices", Sdf.ValueTypeNames.Int).Set(max(64, len(shape.vertices)))
            if payload.solid is not None:  # the visual mesh below is what is drawn; the hulls are guides
                mesh.CreatePurposeAttr(UsdGeom.Tokens.guide)
            usd_stage.bind_material(mesh.GetPrim(), material)
            shape_prim = mesh.GetPrim()
        else:
            shape_prim = usd_stage.add_collision_shape(
                stage, path, shape.name, shape.kind, shape.size, shape.position,
                rotation=_quat_matrix(shape.rotation), axis=shape.axis, material=payload.material,
            )
        shape_prim.CreateAttribute("decplm:touchable", Sdf.ValueTypeNames.Bool).Set(bool(shape.touchable))
    if payload.solid is not None:
        # The mesh the payload was made from: visual geometry only (no CollisionAPI), marked as the solid its mass
        # properties come from so that read_payload_usd gets them back.
        visual = UsdGeom.Mesh.Define(stage, f"{path}/visual")
        visual.CreatePointsAttr([tuple(map(float, v)) for v in payload.solid.vertices])
        visual.CreateFaceVertexCountsAttr([3] * len(payload.solid.faces))
        visual.CreateFaceVertexIndicesAttr([int(i) for i in np.asarray(payload.solid.faces).ravel()])
        visual.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        visual.GetPrim().CreateAttribute("decplm:solid", Sdf.ValueTypeNames.Bool).Set(True)
    return prim


def write_payload_usd(path: str | Path, payload: Payload) -> Path:
    """A stand-alone payload stage: default prim ``/Payload`` resting on the ground plane z = 0."""
    from decplm.usd import stage as usd_stage

    stage = usd_stage.new_stage()
    prim = add_payload_prim(stage, "/Payload", payload, position=(0.0, 0.0, payload.rest_height))
    stage.SetDefaultPrim(prim)
    return usd_stage.save(stage, path)


def read_payload_usd(path: str | Path, mass: float | None = None) -> Payload:
    """Read a payload from any USD stage whose default prim is a rigid body with collision shapes and a mass.

    Raises:
        UsdFormatError: the file cannot be opened, has no default prim, the default prim is not a rigid body,
            has no collision shapes, or has no mass (and none is given).
    """
    from pxr import Usd, UsdGeom, UsdPhysics

    from decplm.usd.stage import open_stage

    path = Path(path)
    stage = open_stage(path, "payload file")
    prim = stage.GetDefaultPrim()
    if not prim or not prim.IsValid():
        raise UsdFormatError(f"{path} has no default prim; the payload must be the stage's default prim")
    if not prim.HasAPI(UsdPhysics.RigidBodyAPI):
        raise UsdFormatError(f"{path}: default prim {prim.GetPath()} is not a UsdPhysics rigid body (no RigidBodyAPI)")
    authored_mass = None
    if prim.HasAPI(UsdPhysics.MassAPI):
        value = UsdPhysics.MassAPI(prim).GetMassAttr().Get()
        authored_mass = float(value) if value else None
    if mass is None and not authored_mass:
        raise UsdFormatError(f"{path}: rigid body {prim.GetPath()} has no mass (author MassAPI physics:mass)")
    # Like Newton's importer: unauthored metersPerUnit means metres; other units are refused below.
    meters = UsdGeom.GetStageMetersPerUnit(stage) if UsdGeom.StageHasAuthoredMetersPerUnit(stage) else 1.0
    if abs(meters - 1.0) > 1e-9:
        raise UsdFormatError(f"{path}: metersPerUnit is {meters:g}; author the payload in metres (metersPerUnit = 1)")
    cache = UsdGeom.XformCache()
    body_inv = np.linalg.inv(np.array(cache.GetLocalToWorldTransform(prim)).T)
    shapes: list[PayloadShape] = []
    solid = None
    for child in Usd.PrimRange(prim):
        if child == prim:
            continue
        local = body_inv @ np.array(cache.GetLocalToWorldTransform(child)).T
        solid_attr = child.GetAttribute("decplm:solid")
        if child.IsA(UsdGeom.Mesh) and solid_attr and solid_attr.Get():
            solid = _solid_from_prim(child, local)
        if child.HasAPI(UsdPhysics.CollisionAPI):
            shapes.append(_shape_from_prim(child, local, meters, path))
    if not shapes:
        raise UsdFormatError(f"{path}: rigid body {prim.GetPath()} has no collision shapes (CollisionAPI)")
    # Re-centre on the bounding box so every payload has the same root convention.
    payload = Payload("usd", tuple(shapes), float(mass if mass is not None else authored_mass), source=str(path))
    centre = payload.bounds.mean(axis=0)
    shapes = [replace(s, position=tuple(np.asarray(s.position) - centre)) for s in shapes]
    if solid is not None:
        solid.apply_translation(-centre)
    return Payload("usd", tuple(shapes), payload.mass, source=str(path), solid=solid)


def _solid_from_prim(prim, local: np.ndarray) -> trimesh.Trimesh:
    """The ``decplm:solid`` mesh of a payload file (:func:`add_payload_prim`), in the body frame."""
    from pxr import UsdGeom

    mesh = UsdGeom.Mesh(prim)
    points = np.array(mesh.GetPointsAttr().Get(), dtype=float)
    faces = np.array(mesh.GetFaceVertexIndicesAttr().Get(), dtype=np.int64).reshape(-1, 3)
    solid = trimesh.Trimesh(points, faces, process=False)
    solid.apply_transform(local)
    return solid


def _shape_from_prim(prim, local: np.ndarray, meters: float, path: Path) -> PayloadShape:
    from pxr import UsdGeom
    from scipy.spatial.transform import Rotation

    scale = np.linalg.norm(local[:3, :3], axis=0)
    rotation = local[:3, :3] / scale
    position = tuple(local[:3, 3] * meters)
    quat = tuple(Rotation.from_matrix(rotation).as_quat())
    name = prim.GetName()
    touchable_attr = prim.GetAttribute("decplm:touchable")
    touchable = bool(touchable_attr.Get()) if touchable_attr and touchable_attr.HasAuthoredValue() else True
    common = dict(name=name, position=position, rotation=quat, touchable=touchable)
    if prim.IsA(UsdGeom.Cube):
        size = float(UsdGeom.Cube(prim).GetSizeAttr().Get() or 2.0)
        return PayloadShape(kind="box", size=tuple(size * scale * meters), **common)
    if prim.IsA(UsdGeom.Sphere):
        return PayloadShape(kind="sphere", size=(float(UsdGeom.Sphere(prim).GetRadiusAttr().Get()) * scale.max() * meters,), **common)
    if prim.IsA(UsdGeom.Cylinder) or prim.IsA(UsdGeom.Capsule):
        geom = UsdGeom.Cylinder(prim) if prim.IsA(UsdGeom.Cylinder) else UsdGeom.Capsule(prim)
        axis = str(geom.GetAxisAttr().Get() or "Z")
        axis_index = "XYZ".index(axis)
        radial = max(s for i, s in enumerate(scale) if i != axis_index)
        size = (float(geom.GetRadiusAttr().Get()) * radial * meters, float(geom.GetHeightAttr().Get()) * scale[axis_index] * meters)
        kind = "cylinder" if prim.IsA(UsdGeom.Cylinder) else "capsule"
        return PayloadShape(kind=kind, size=size, axis=axis, **common)
    if prim.IsA(UsdGeom.Mesh):
        mesh = UsdGeom.Mesh(prim)
        points = np.array(mesh.GetPointsAttr().Get(), dtype=float) * scale * meters
        counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
        indices = np.array(mesh.GetFaceVertexIndicesAttr().Get())
        faces, start = [], 0
        for count in counts:  # fan-triangulate polygons
            for k in range(1, count - 1):
                faces.append((indices[start], indices[start + k], indices[start + k + 1]))
            start += count
        hull = trimesh.Trimesh(points, np.array(faces)).convex_hull  # Newton collides meshes as convex hulls
        return PayloadShape(kind="mesh", size=(), vertices=np.asarray(hull.vertices), faces=np.asarray(hull.faces), **common)
    raise UsdFormatError(f"{path}: collision prim {prim.GetPath()} is a {prim.GetTypeName()}; use a cube, sphere, cylinder, capsule or mesh")
