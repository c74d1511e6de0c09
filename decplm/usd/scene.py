"""Team scenes: a payload, N robots at their standoff poses and the contact frames, in one self-contained USD.

Layout (paper, Fig. "robot arrangements"): contact frames spread evenly around the payload at one height, robot 0
nearest the top-right corner of the footprint seen from above, the others clockwise. Each robot stands facing its
contact frame at the distance where its pad reaches the frame with a comfortable arm pose (inverse kinematics
over the arm), its arm drawn back to a ready pose a few centimetres short of the surface.

Prim layout::

    /World                         default prim; decplm:robotCount
    /World/PhysicsScene
    /World/payload                 rigid body (MassAPI, collision shapes), resting on z = 0
    /World/payload/contact_frames/cf_<i>   Xform = plT_cf of robot i (+x inward normal)
    /World/robot_<i>               articulation root at the robot's base pose
        decplm:cfT_base            nominal base pose in its contact frame (4x4, row-major, translation last row)
        decplm:armContactPose      arm joint angles aiming the pad PRESS_DEPTH through the frame [rad]
        decplm:armReadyPose        arm joint angles the robot starts with [rad]
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from decplm.errors import DecplmError, ForceClosureError, UsdFormatError
from decplm.usd.contacts import ContactFrames, place_contact_frames, require_force_closure
from decplm.usd.mesh_payload import MESH_SUFFIXES, MeshPayloadConfig, is_mesh_file, read_mesh_payload
from decplm.usd.payload import PAYLOAD_KINDS, SMALL_BOX_SIZE, Payload, add_payload_prim, make_payload, read_payload_usd
from decplm.usd.robot import (
    ARM_FOLDED,
    D1_JOINT_LIMITS,
    RobotConfig,
    build_link_specs,
    nominal_leg_angles,
    pad_pose_in_base,
    standing_base_height,
)

MAX_ROBOTS = 10
USD_SUFFIXES = (".usd", ".usda", ".usdc")
PAYLOAD_FILE_SUFFIXES = (*USD_SUFFIXES, *MESH_SUFFIXES)
"""Suffixes of the files a payload argument may name: a payload USD, or a mesh (:mod:`decplm.usd.mesh_payload`)."""
READY_RETRACT = 0.08  # the pad starts this far short of its contact frame [m]
# The arm's contact pose (the high-level policy's zero arm action) aims the pad this far through its frame, along
# the inward normal. Aimed exactly at the frame, the pad stops about 2 cm short (the stance sags 1.9 cm under PD
# and the arm droops under its own weight) and never touches; aimed 4 cm through, it touches and squeezes with
# the arm's PD stiffness, as a pinch needs, with room for the start offsets (±5 cm, ±0.1 rad). Where the arm
# cannot reach that deep with the pad square to the face, the deepest of 3, 2, 1 cm (or 0) that it can.
PRESS_DEPTH = 0.04
STANDOFF_RANGE = (0.45, 0.72)  # base-to-contact horizontal distance [m]: the head clears the payload by >= 0.1 m
ARM_PREFERRED = np.array([0.0, 0.6, 0.4, 0.0, -1.0, 0.0])  # elbow up, wrist bent down: keeps IK solutions alike


@dataclass(frozen=True)
class SceneConfig:
    """What a scene is made of."""

    payload: str = "box"
    """A built-in payload (box, log, barrel, couch), the path of a payload USD file or of a mesh file (OBJ, STL,
    PLY, OFF, glTF / GLB: :mod:`decplm.usd.mesh_payload`; it needs ``mass``)."""
    robot_count: int = 2
    """Team size N (1..10)."""
    mass: float | None = None
    """Payload mass [kg]; None keeps the payload's own (a mesh file has none: it must be given)."""
    seed: int = 0
    """Seed for anything random in the layout (recorded; the default layout is deterministic)."""
    arm_preset: str = "sim"
    """Arm actuator preset of every robot."""
    box_size: tuple[float, float, float] | None = None
    """Box size [m]; None uses the paper's: 0.5 x 0.4 x 0.7 for two robots, 1.0 x 1.5 x 0.7 otherwise."""
    contact_height: float | None = None
    """Height of every pad above the ground [m], the payload at rest; None: the payload's mid-height within the
    pads' reach (:func:`decplm.usd.contacts.place_contact_frames`)."""
    mesh: MeshPayloadConfig = field(default_factory=MeshPayloadConfig)
    """How a mesh-file payload is read (unit, up axis) and decomposed; unused for other payloads."""

    def __post_init__(self) -> None:
        if not isinstance(self.robot_count, (int, np.integer)) or not 1 <= self.robot_count <= MAX_ROBOTS:
            raise DecplmError(f"robot count must be between 1 and {MAX_ROBOTS}, got {self.robot_count}")
        if self.mass is not None and not self.mass > 0:
            raise DecplmError(f"payload mass must be positive, got {self.mass}")


def resolve_payload(config: SceneConfig) -> Payload:
    """The payload a scene config names: a built-in kind, a payload USD file, or a mesh file
    (:func:`decplm.usd.mesh_payload.read_mesh_payload`, at ``config.mass`` and read as ``config.mesh`` says).

    Raises:
        DecplmError: an unknown name, or a mesh file without a mass.
        UsdFormatError, MeshFormatError: a file that cannot be a payload (the message says why).
    """
    if config.payload in PAYLOAD_KINDS:
        size = config.box_size
        if config.payload == "box" and size is None and config.robot_count == 2:
            size = SMALL_BOX_SIZE
        return make_payload(config.payload, size=size if config.payload == "box" else None, mass=config.mass)
    if is_mesh_file(config.payload):
        return read_mesh_payload(config.payload, config.mass, config.mesh)
    path = Path(config.payload)
    if path.suffix.lower() not in USD_SUFFIXES and not path.exists():
        raise DecplmError(
            f"unknown payload {config.payload!r}; choose one of {', '.join(PAYLOAD_KINDS)} or give a payload file "
            f"({', '.join(PAYLOAD_FILE_SUFFIXES)})"
        )
    return read_payload_usd(path, mass=config.mass)


@dataclass(frozen=True)
class ArmPlan:
    """Where a robot stands relative to its contact frame and how its arm reaches it."""

    standoff: float
    """Horizontal base-to-contact distance [m]."""
    contact_height_in_base: float
    """Contact height relative to the base origin [m]."""
    contact_pose: np.ndarray
    """(6,) arm angles aiming the pad up to ``PRESS_DEPTH`` through the frame [rad] (the zero arm action)."""
    ready_pose: np.ndarray
    """(6,) arm angles with the pad ``READY_RETRACT`` short of the frame [rad]."""


def _arm_residual(arm: np.ndarray, links, target: np.ndarray, legs: np.ndarray, regularize: float) -> np.ndarray:
    pose = pad_pose_in_base(links, np.concatenate([legs, arm]))
    position_error = (pose[:3, 3] - target) * 10.0
    normal_error = pose[:3, 0] - np.array([1.0, 0.0, 0.0])  # pad normal along the base's forward axis
    up_error = 0.3 * (pose[:3, 2] - np.array([0.0, 0.0, 1.0]))
    return np.concatenate([position_error, normal_error, up_error, regularize * (arm - ARM_PREFERRED)])


def plan_arm(links, contact_height_in_base: float) -> ArmPlan:
    """Choose the standoff distance and the arm's contact and ready poses by inverse kinematics.

    Raises:
        DecplmError: the contact height is out of the arm's reach from a standing robot.
    """
    legs = nominal_leg_angles()
    lower = np.array([lo for lo, _ in D1_JOINT_LIMITS])
    upper = np.array([hi for _, hi in D1_JOINT_LIMITS])

    def with_standoff(x: np.ndarray) -> np.ndarray:
        target = np.array([x[6], 0.0, contact_height_in_base])
        return _arm_residual(x[:6], links, target, legs, regularize=0.02)

    bounds = (np.append(lower, STANDOFF_RANGE[0]), np.append(upper, STANDOFF_RANGE[1]))
    # A few starts (shoulder pitched forward by different amounts) avoid the local minima of the wrist limits.
    starts = [np.concatenate([ARM_PREFERRED, [0.6]])] + [
        np.array([0.0, shoulder, 0.0, 0.0, -shoulder, 0.0, 0.55]) for shoulder in (0.8, 1.2, 1.5)
    ]
    fit = min((least_squares(with_standoff, x0, bounds=bounds) for x0 in starts), key=lambda f: f.cost)
    standoff = float(fit.x[6])
    contact = fit.x[:6]
    pad = pad_pose_in_base(links, np.concatenate([legs, contact]))
    error = np.linalg.norm(pad[:3, 3] - np.array([standoff, 0.0, contact_height_in_base]))
    if error > 0.005 or pad[0, 0] < 0.99:
        raise DecplmError(
            f"contact at {contact_height_in_base:+.2f} m from the base height is out of the arm's reach "
            f"(pad misses by {error * 100:.1f} cm)"
        )
    # The deepest press within reach, PRESS_DEPTH down to 0 (low contacts leave the wrist little room).
    press = contact
    for depth in np.linspace(PRESS_DEPTH, 0.0, 5)[:-1]:
        target = np.array([standoff + depth, 0.0, contact_height_in_base])
        candidate = least_squares(lambda a: _arm_residual(a, links, target, legs, 0.02), contact, bounds=(lower, upper)).x
        candidate_pad = pad_pose_in_base(links, np.concatenate([legs, candidate]))
        if np.linalg.norm(candidate_pad[:3, 3] - target) <= 0.005 and candidate_pad[0, 0] >= 0.99:
            press = candidate
            break
    ready_target = np.array([standoff - READY_RETRACT, 0.0, contact_height_in_base])
    ready = least_squares(lambda a: _arm_residual(a, links, ready_target, legs, 0.02), contact, bounds=(lower, upper)).x
    return ArmPlan(standoff, contact_height_in_base, press, ready)


def plan_arm_lift(links, contact_pose: np.ndarray, lift: float, squeeze: float = 0.0) -> np.ndarray:
    """(6,) arm angles that put the pad ``lift`` metres straight above where ``contact_pose`` puts it and ``squeeze``
    metres forward (along its normal, into the payload), its normal kept along the base's forward axis (least
    squares from the contact pose, legs at the nominal stance; a pose out of reach gives the closest one within the
    joint limits). The references of :attr:`decplm.sim.plm_env.PLMEnvConfig.arm_lift_reference` and
    :attr:`~decplm.sim.plm_env.PLMEnvConfig.arm_squeeze_reference`."""
    legs = nominal_leg_angles()
    lower = np.array([lo for lo, _ in D1_JOINT_LIMITS])
    upper = np.array([hi for _, hi in D1_JOINT_LIMITS])
    start = np.asarray(contact_pose, dtype=np.float64)
    target = pad_pose_in_base(links, np.concatenate([legs, start]))[:3, 3] + np.array([squeeze, 0.0, lift])
    return least_squares(lambda a: _arm_residual(a, links, target, legs, 0.02), start, bounds=(lower, upper)).x


@dataclass(frozen=True)
class RobotPlacement:
    base_position: np.ndarray
    """(3,) world [m]."""
    base_rotation: np.ndarray
    """(3, 3) world."""
    cf_T_base: np.ndarray
    """(4, 4) nominal base pose in its contact frame."""
    plan: ArmPlan


def lay_out_team(payload: Payload, frames: ContactFrames, links) -> list[RobotPlacement]:
    """Standoff poses for every robot, the payload resting at the world origin with zero yaw."""
    base_height = standing_base_height(links)
    placements = []
    for i in range(frames.count):
        cf_position = frames.positions[i] + np.array([0.0, 0.0, payload.rest_height])
        heading = frames.rotations[i][:, 0]
        yaw = np.arctan2(heading[1], heading[0])
        rotation = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
        plan = plan_arm(links, float(cf_position[2] - base_height))
        base_position = cf_position - rotation @ np.array([plan.standoff, 0.0, plan.contact_height_in_base])
        world_cf = np.eye(4)
        world_cf[:3, :3] = frames.rotations[i]
        world_cf[:3, 3] = cf_position
        world_base = np.eye(4)
        world_base[:3, :3] = rotation
        world_base[:3, 3] = base_position
        placements.append(RobotPlacement(base_position, rotation, np.linalg.inv(world_cf) @ world_base, plan))
    bases = np.array([p.base_position[:2] for p in placements])
    if len(bases) > 1:
        distance = np.linalg.norm(bases[:, None] - bases[None], axis=-1) + np.eye(len(bases)) * 1e9
        i, j = np.unravel_index(np.argmin(distance), distance.shape)
        if distance[i, j] < 0.4:
            raise DecplmError(
                f"robots {i} and {j} would stand {distance[i, j]:.2f} m apart; this payload is too small for "
                f"{len(bases)} robots"
            )
    return placements


def build_scene_stage(config: SceneConfig):
    """The scene as an in-memory USD stage (see the module docstring for its layout)."""
    from pxr import Gf, Sdf, UsdGeom

    from decplm.usd import stage as usd_stage

    payload = resolve_payload(config)
    frames = place_contact_frames(payload, config.robot_count, height=config.contact_height)
    com, _ = payload.mass_properties()
    try:
        normal_forces = require_force_closure(frames.positions, frames.normals, payload.mass, com)
    except ForceClosureError as error:
        raise ForceClosureError(
            f"{config.robot_count} robot{'s' if config.robot_count != 1 else ''} cannot hold this payload "
            f"({payload.describe()}) where their pads go: {error}; too few robots for its shape and mass"
        ) from error
    robot_config = RobotConfig(arm_preset=config.arm_preset)
    links = build_link_specs(robot_config)
    placements = lay_out_team(payload, frames, links)

    stage = usd_stage.new_stage()
    world = UsdGeom.Xform.Define(stage, "/World").GetPrim()
    stage.SetDefaultPrim(world)
    world.CreateAttribute("decplm:robotCount", Sdf.ValueTypeNames.Int).Set(int(config.robot_count))
    world.CreateAttribute("decplm:seed", Sdf.ValueTypeNames.Int).Set(int(config.seed))
    world.CreateAttribute("decplm:payloadSource", Sdf.ValueTypeNames.String).Set(str(config.payload))
    world.CreateAttribute("decplm:forceClosureNormalForces", Sdf.ValueTypeNames.FloatArray).Set([float(f) for f in normal_forces])
    usd_stage.add_physics_scene(stage)
    add_payload_prim(stage, "/World/payload", payload, position=(0.0, 0.0, payload.rest_height))
    UsdGeom.Scope.Define(stage, "/World/payload/contact_frames")
    for i, placement in enumerate(placements):
        cf_path = f"/World/payload/contact_frames/cf_{i}"
        cf = UsdGeom.Xform.Define(stage, cf_path).GetPrim()
        usd_stage.set_local_pose(cf, frames.positions[i], frames.rotations[i])
        cf.CreateAttribute("decplm:robotIndex", Sdf.ValueTypeNames.Int).Set(i)
        q = np.concatenate([nominal_leg_angles(), placement.plan.ready_pose])
        root = usd_stage.add_robot(
            stage, f"/World/robot_{i}", robot_config, links, placement.base_position, placement.base_rotation, q
        )
        root.CreateAttribute("decplm:robotIndex", Sdf.ValueTypeNames.Int).Set(i)
        root.CreateRelationship("decplm:contactFrame").SetTargets([Sdf.Path(cf_path)])
        # Gf.Matrix4d is row-major with the translation in the last row (USD's row-vector convention).
        root.CreateAttribute("decplm:cfT_base", Sdf.ValueTypeNames.Matrix4d).Set(Gf.Matrix4d(placement.cf_T_base.T.tolist()))
        root.CreateAttribute("decplm:armContactPose", Sdf.ValueTypeNames.FloatArray).Set([float(v) for v in placement.plan.contact_pose])
        root.CreateAttribute("decplm:armReadyPose", Sdf.ValueTypeNames.FloatArray).Set([float(v) for v in placement.plan.ready_pose])
    return stage


def write_scene_usd(path: str | Path, config: SceneConfig) -> Path:
    """Author a scene and write it to ``path``."""
    from decplm.usd import stage as usd_stage

    return usd_stage.save(build_scene_stage(config), path)


# -------------------------------------------------------------------------------------------------------------
# Reading a scene back (what the loader and the environment need besides Newton's model)
# -------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SceneDescription:
    """The decplm-specific contents of a scene file."""

    robot_count: int
    robot_paths: tuple[str, ...]
    payload_path: str
    payload_kind: str
    payload_mass: float
    payload_rest_height: float
    """Root height of the resting payload [m]."""
    pl_T_cf: np.ndarray
    """(N, 4, 4) contact frames in the payload root frame."""
    cf_T_base: np.ndarray
    """(N, 4, 4) nominal base poses in their contact frames."""
    arm_ready_pose: np.ndarray
    """(N, 6) [rad]."""
    arm_contact_pose: np.ndarray
    """(N, 6) [rad]."""
    arm_preset: str


def read_scene(stage_or_path) -> SceneDescription:
    """Read the decplm parts of a scene stage (written by :func:`write_scene_usd`).

    Raises:
        UsdFormatError: not a decplm scene (no /World with robots, payload and contact frames).
    """
    from pxr import UsdGeom, UsdPhysics

    if isinstance(stage_or_path, (str, Path)):
        from decplm.usd.stage import open_stage

        stage = open_stage(stage_or_path, "scene file")
        label = str(stage_or_path)
    else:
        stage, label = stage_or_path, "scene stage"
    world = stage.GetPrimAtPath("/World")
    if not world or not world.GetAttribute("decplm:robotCount"):
        raise UsdFormatError(f"{label} is not a decplm scene (no /World with decplm:robotCount)")
    count = int(world.GetAttribute("decplm:robotCount").Get())
    payload = stage.GetPrimAtPath("/World/payload")
    if not payload or not payload.HasAPI(UsdPhysics.RigidBodyAPI):
        raise UsdFormatError(f"{label}: /World/payload is missing or is not a rigid body")
    cache = UsdGeom.XformCache()
    pl_world = np.array(cache.GetLocalToWorldTransform(payload)).T
    pl_T_cf, cf_T_base, ready, contact, paths = [], [], [], [], []
    for i in range(count):
        robot = stage.GetPrimAtPath(f"/World/robot_{i}")
        cf = stage.GetPrimAtPath(f"/World/payload/contact_frames/cf_{i}")
        if not robot or not cf:
            raise UsdFormatError(f"{label}: robot {i} or its contact frame is missing")
        pl_T_cf.append(np.linalg.inv(pl_world) @ np.array(cache.GetLocalToWorldTransform(cf)).T)
        cf_T_base.append(np.array(robot.GetAttribute("decplm:cfT_base").Get()).T)
        ready.append(np.array(robot.GetAttribute("decplm:armReadyPose").Get(), dtype=float))
        contact.append(np.array(robot.GetAttribute("decplm:armContactPose").Get(), dtype=float))
        paths.append(str(robot.GetPath()))
    kind_attr = payload.GetAttribute("decplm:payloadKind")
    return SceneDescription(
        robot_count=count,
        robot_paths=tuple(paths),
        payload_path=str(payload.GetPath()),
        payload_kind=str(kind_attr.Get()) if kind_attr else "usd",
        payload_mass=float(UsdPhysics.MassAPI(payload).GetMassAttr().Get()),
        payload_rest_height=float(pl_world[2, 3]),
        pl_T_cf=np.array(pl_T_cf),
        cf_T_base=np.array(cf_T_base),
        arm_ready_pose=np.array(ready),
        arm_contact_pose=np.array(contact),
        arm_preset=str(stage.GetPrimAtPath(paths[0]).GetAttribute("decplm:armPreset").Get()) if paths else "sim",
    )


__all__ = ["ARM_FOLDED", "SceneConfig", "SceneDescription", "build_scene_stage", "read_scene", "write_scene_usd"]
