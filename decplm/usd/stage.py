"""Low-level USD writing with ``pxr``: stages, rigid bodies with full mass properties, shapes, materials, joints.

Everything decplm authors goes through these helpers so robots, payloads and scenes share one way of writing
UsdPhysics. Units are metres and kilograms (stage metadata says so); revolute limits, drive targets and drive
gains are written in degrees as the UsdPhysics schema wants.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics, UsdShade
from scipy.spatial.transform import Rotation

if TYPE_CHECKING:  # pragma: no cover
    from decplm.usd.robot import ContactMaterial, LinkSpec, RobotConfig

MATERIALS_PATH = "/World/Looks"


def new_stage(path: str | Path | None = None) -> Usd.Stage:
    """A new Z-up, metre/kilogram stage, in memory (written by :func:`save`)."""
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)
    return stage


def open_stage(path: str | Path, what: str = "USD file") -> Usd.Stage:
    """Open a USD file, or raise :class:`decplm.errors.UsdFormatError` naming the file and the first line of
    pxr's complaint (``what`` names the file's role in the message, e.g. ``"payload file"``)."""
    from decplm.errors import UsdFormatError

    path = Path(path)
    if not path.exists():
        raise UsdFormatError(f"{what} {path} does not exist")
    try:
        existing = Sdf.Layer.Find(str(path))
        if existing:
            existing.Reload(force=True)  # the registry's copy may be older than the file (rewritten since)
        stage = Usd.Stage.Open(str(path))
    except Exception as exc:  # pxr raises Tf.ErrorException with a multi-line message
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UsdFormatError(f"cannot read {path} as USD: {first}") from exc
    if stage is None:
        raise UsdFormatError(f"cannot read {path} as USD")
    return stage


def save(stage: Usd.Stage, path: str | Path) -> Path:
    """Write the stage to ``path`` (``.usda`` or ``.usd``); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    stage.GetRootLayer().Export(str(path))
    # USD keeps opened layers in a registry: if this file was opened before (and is still alive), a later
    # Usd.Stage.Open would hand back the old contents. Reload it so readers see what was just written.
    existing = Sdf.Layer.Find(str(path))
    if existing:
        existing.Reload(force=True)
    return path


def add_physics_scene(stage: Usd.Stage, path: str = "/World/PhysicsScene") -> None:
    """A UsdPhysics scene with gravity −z 9.81 m/s² (the physics rate is the solver config's, not the file's)."""
    scene = UsdPhysics.Scene.Define(stage, path)
    scene.CreateGravityDirectionAttr(Gf.Vec3f(0.0, 0.0, -1.0))
    scene.CreateGravityMagnitudeAttr(9.81)


def quat_from_matrix(rotation: np.ndarray) -> Gf.Quatf:
    """USD quaternion (real part first) of a 3x3 rotation matrix."""
    x, y, z, w = Rotation.from_matrix(np.asarray(rotation, dtype=float)).as_quat()
    return Gf.Quatf(float(w), float(x), float(y), float(z))


def quat_from_xyzw(q) -> Gf.Quatf:
    x, y, z, w = (float(v) for v in q)
    return Gf.Quatf(w, x, y, z)


def set_local_pose(prim: Usd.Prim, position, rotation: np.ndarray | None = None, scale=None) -> None:
    """Author translate / orient (/ scale) ops on an Xformable prim, replacing any it had."""
    xformable = UsdGeom.Xformable(prim)
    xformable.ClearXformOpOrder()
    xformable.AddTranslateOp().Set(Gf.Vec3d(*(float(v) for v in position)))
    orient = quat_from_matrix(np.eye(3) if rotation is None else rotation)
    xformable.AddOrientOp().Set(orient)
    if scale is not None:
        xformable.AddScaleOp().Set(Gf.Vec3f(*(float(v) for v in scale)))


def principal_inertia(inertia) -> tuple[np.ndarray, np.ndarray]:
    """Principal moments and axes (a proper rotation, columns are axes) of a symmetric 3x3 inertia tensor."""
    values, vectors = np.linalg.eigh(np.asarray(inertia, dtype=float))
    if np.linalg.det(vectors) < 0:
        vectors[:, 0] *= -1.0
    return values, vectors


def apply_mass(prim: Usd.Prim, mass: float, com, inertia) -> None:
    """Author the full MassAPI (mass, centre of mass, principal inertia and axes) so importers compute nothing."""
    api = UsdPhysics.MassAPI.Apply(prim)
    api.CreateMassAttr(float(mass))
    api.CreateCenterOfMassAttr(Gf.Vec3f(*(float(v) for v in com)))
    values, axes = principal_inertia(inertia)
    api.CreateDiagonalInertiaAttr(Gf.Vec3f(*(float(v) for v in values)))
    api.CreatePrincipalAxesAttr(quat_from_matrix(axes))


def define_material(stage: Usd.Stage, material: ContactMaterial) -> UsdShade.Material:
    """A physics material (UsdPhysics.MaterialAPI) under /World/Looks, created once per name."""
    path = f"{MATERIALS_PATH}/{material.name}"
    existing = stage.GetPrimAtPath(path)
    if existing and existing.IsValid():
        return UsdShade.Material(existing)
    shade = UsdShade.Material.Define(stage, path)
    api = UsdPhysics.MaterialAPI.Apply(shade.GetPrim())
    api.CreateStaticFrictionAttr(float(material.static_friction))
    api.CreateDynamicFrictionAttr(float(material.dynamic_friction))
    api.CreateRestitutionAttr(0.0)
    prim = shade.GetPrim()
    prim.CreateAttribute("newton:torsionalFriction", Sdf.ValueTypeNames.Float).Set(float(material.torsional_friction))
    prim.CreateAttribute("newton:rollingFriction", Sdf.ValueTypeNames.Float).Set(float(material.rolling_friction))
    return shade


def bind_material(prim: Usd.Prim, material: UsdShade.Material) -> None:
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(material, UsdShade.Tokens.weakerThanDescendants, "physics")


def add_collision_shape(
    stage: Usd.Stage,
    body_path: str,
    name: str,
    kind: str,
    size: tuple[float, ...],
    position=(0.0, 0.0, 0.0),
    rotation: np.ndarray | None = None,
    axis: str = "Z",
    material: ContactMaterial | None = None,
) -> Usd.Prim:
    """A collision primitive under a body. ``size``: box full extents; sphere (r,); capsule/cylinder (r, length)."""
    path = f"{body_path}/{name}"
    if kind == "box":
        geom = UsdGeom.Cube.Define(stage, path)
        geom.CreateSizeAttr(1.0)
        set_local_pose(geom.GetPrim(), position, rotation, scale=size)
    elif kind == "sphere":
        geom = UsdGeom.Sphere.Define(stage, path)
        geom.CreateRadiusAttr(float(size[0]))
        set_local_pose(geom.GetPrim(), position, rotation)
    elif kind in ("capsule", "cylinder"):
        geom = (UsdGeom.Capsule if kind == "capsule" else UsdGeom.Cylinder).Define(stage, path)
        geom.CreateRadiusAttr(float(size[0]))
        geom.CreateHeightAttr(float(size[1]))
        geom.CreateAxisAttr(axis)
        set_local_pose(geom.GetPrim(), position, rotation)
    else:
        raise ValueError(f"unknown shape kind {kind!r}")
    UsdPhysics.CollisionAPI.Apply(geom.GetPrim())
    if material is not None:
        bind_material(geom.GetPrim(), define_material(stage, material))
    return geom.GetPrim()


def add_rigid_body(stage: Usd.Stage, path: str, position, rotation: np.ndarray | None, mass: float, com, inertia) -> Usd.Prim:
    xform = UsdGeom.Xform.Define(stage, path)
    prim = xform.GetPrim()
    set_local_pose(prim, position, rotation)
    UsdPhysics.RigidBodyAPI.Apply(prim)
    apply_mass(prim, mass, com, inertia)
    return prim


def add_revolute_joint(
    stage: Usd.Stage,
    path: str,
    parent_path: str,
    child_path: str,
    origin_in_parent,
    axis: str,
    limits: tuple[float, float],
    *,
    stiffness: float,
    damping: float,
    effort_limit: float,
    initial_angle: float,
    target_angle: float,
    armature: float,
    velocity_limit: float,
) -> Usd.Prim:
    """A revolute joint whose frame sits at the child's origin; gains given per radian, written per degree."""
    joint = _connect(UsdPhysics.RevoluteJoint.Define(stage, path), parent_path, child_path, origin_in_parent)
    joint.CreateAxisAttr(axis)
    joint.CreateLowerLimitAttr(math.degrees(limits[0]))
    joint.CreateUpperLimitAttr(math.degrees(limits[1]))
    prim = joint.GetPrim()
    drive = UsdPhysics.DriveAPI.Apply(prim, "angular")
    drive.CreateTypeAttr("force")
    # Angular drive gains are per degree in UsdPhysics: N·m/deg = N·m/rad · (π/180).
    drive.CreateStiffnessAttr(float(stiffness) * math.pi / 180.0)
    drive.CreateDampingAttr(float(damping) * math.pi / 180.0)
    drive.CreateMaxForceAttr(float(effort_limit))
    drive.CreateTargetPositionAttr(math.degrees(target_angle))
    prim.CreateAttribute("state:angular:physics:position", Sdf.ValueTypeNames.Float).Set(math.degrees(initial_angle))
    prim.CreateAttribute("state:angular:physics:velocity", Sdf.ValueTypeNames.Float).Set(0.0)
    prim.CreateAttribute("newton:armature", Sdf.ValueTypeNames.Float).Set(float(armature))
    prim.CreateAttribute("decplm:velocityLimit", Sdf.ValueTypeNames.Float).Set(float(velocity_limit))
    return prim


def add_fixed_joint(stage: Usd.Stage, path: str, parent_path: str, child_path: str, origin_in_parent) -> Usd.Prim:
    return _connect(UsdPhysics.FixedJoint.Define(stage, path), parent_path, child_path, origin_in_parent).GetPrim()


def _connect(joint, parent_path: str, child_path: str, origin_in_parent):
    """``joint`` from ``parent_path`` to ``child_path``, its frame at ``origin_in_parent`` in the parent, unrotated,
    and at the child's origin."""
    joint.CreateBody0Rel().SetTargets([Sdf.Path(parent_path)])
    joint.CreateBody1Rel().SetTargets([Sdf.Path(child_path)])
    joint.CreateLocalPos0Attr(Gf.Vec3f(*(float(v) for v in origin_in_parent)))
    joint.CreateLocalRot0Attr(Gf.Quatf(1.0, 0.0, 0.0, 0.0))
    joint.CreateLocalPos1Attr(Gf.Vec3f(0.0, 0.0, 0.0))
    joint.CreateLocalRot1Attr(Gf.Quatf(1.0, 0.0, 0.0, 0.0))
    return joint


def add_robot(
    stage: Usd.Stage,
    root_path: str,
    config: RobotConfig,
    links: list[LinkSpec],
    base_position=(0.0, 0.0, 0.0),
    base_rotation: np.ndarray | None = None,
    joint_angles: Iterable[float] | None = None,
) -> Usd.Prim:
    """Author one robot under ``root_path``: an articulation root Xform placed at the base pose, its links posed
    by forward kinematics at ``joint_angles`` (default: nominal stance, arm folded), joints with drives whose
    targets and initial states are those angles."""
    from decplm.usd.robot import JOINT_NAMES, forward_kinematics, nominal_joint_angles

    q = nominal_joint_angles() if joint_angles is None else np.asarray(list(joint_angles), dtype=float)
    angle_of = dict(zip(JOINT_NAMES, q))
    root = UsdGeom.Xform.Define(stage, root_path).GetPrim()
    set_local_pose(root, base_position, base_rotation)
    UsdPhysics.ArticulationRootAPI.Apply(root)
    # Self-collisions off, as in Isaac Lab's Go2 (§3.1): adjacent links overlap by design at the joints.
    root.CreateAttribute("newton:selfCollisionEnabled", Sdf.ValueTypeNames.Bool).Set(False)
    root.CreateAttribute("decplm:kind", Sdf.ValueTypeNames.String).Set("robot")
    root.CreateAttribute("decplm:armPreset", Sdf.ValueTypeNames.String).Set(config.arm_preset)
    poses = forward_kinematics(links, q)
    UsdGeom.Scope.Define(stage, f"{root_path}/joints")
    for link in links:
        body_path = f"{root_path}/{link.name}"
        pose = poses[link.name]
        add_rigid_body(stage, body_path, pose[:3, 3], pose[:3, :3], link.mass, link.com, link.inertia)
        for shape in link.shapes:
            add_collision_shape(
                stage, body_path, shape.name, shape.kind, shape.size, shape.position,
                rotation=None, axis=shape.axis, material=shape.material,
            )
        if link.parent is None:
            continue
        parent_path = f"{root_path}/{link.parent}"
        joint_path = f"{root_path}/joints/{link.joint_name}"
        if link.joint_type == "fixed":
            add_fixed_joint(stage, joint_path, parent_path, body_path, link.joint_origin)
        else:
            add_revolute_joint(
                stage, joint_path, parent_path, body_path, link.joint_origin, link.axis, link.limits,
                stiffness=link.stiffness, damping=link.damping, effort_limit=link.effort_limit,
                initial_angle=angle_of[link.joint_name], target_angle=angle_of[link.joint_name],
                armature=config.joint_armature, velocity_limit=link.velocity_limit,
            )
    return root
