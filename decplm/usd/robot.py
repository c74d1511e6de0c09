"""The Go2 quadruped with a D1-550-style arm and a flat rubber pad, described from the facts and written as USD.

All numbers come from ``shared/facts/go2_d1.md`` (sections named in the comments). The robot is described once
as a kinematic tree of :class:`LinkSpec` (bodies, joints, shapes, inertia); the same description writes the USD
file and gives a NumPy forward kinematics used for inverse kinematics when scenes are laid out and for tests.

Joint order (also the policy's): 12 legs ``FL_hip, FL_thigh, FL_calf, FR_…, RL_…, RR_…`` then
``arm_joint1 … arm_joint6``. Body frames sit at their parent joint; at all joint angles zero the legs point
straight down and the arm's upper link is vertical with the forearm horizontal along +x (the D1-550 zero pose).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from decplm.errors import DecplmError

LEG_NAMES = ("FL", "FR", "RL", "RR")
LEG_JOINT_NAMES = tuple(f"{leg}_{part}_joint" for leg in LEG_NAMES for part in ("hip", "thigh", "calf"))
ARM_JOINT_NAMES = tuple(f"arm_joint{i}" for i in range(1, 7))
JOINT_NAMES = LEG_JOINT_NAMES + ARM_JOINT_NAMES
LEG_JOINT_COUNT = 12
ARM_JOINT_COUNT = 6
JOINT_COUNT = LEG_JOINT_COUNT + ARM_JOINT_COUNT

# ---------------------------------------------------------------------------------------------------------
# Facts (go2_d1.md). Left-front values; right legs mirror y, rear legs mirror x.
# ---------------------------------------------------------------------------------------------------------
GO2_BASE_MASS = 6.921  # kg, §1.1
GO2_BASE_COM = (0.021112, 0.0, -0.005366)  # m, §1.1
GO2_BASE_INERTIA = ((0.02448, 1.2166e-4, 1.4849e-3), (1.2166e-4, 0.098077, -3.12e-5), (1.4849e-3, -3.12e-5, 0.107))
GO2_BASE_BOX = (0.3762, 0.0935, 0.114)  # full size [m]; top surface at z = +0.057, §1.1
GO2_HIP_OFFSET = (0.1934, 0.0465, 0.0)  # hip joint in base, §1.2
GO2_THIGH_OFFSET = 0.0955  # thigh joint in hip (y), §1.2
GO2_THIGH_LENGTH = 0.213  # §1.2
GO2_CALF_LENGTH = 0.213  # §1.2
GO2_FOOT_RADIUS = 0.022  # §1.2
GO2_FOOT_OFFSET = (-0.002, 0.0, -0.213)  # foot sphere centre in calf, §1.2
GO2_HIP_MASS, GO2_HIP_COM = 0.678, (-0.0054, 0.00194, -0.000105)
GO2_HIP_INERTIA = ((0.00048, -3.01e-6, 1.11e-6), (-3.01e-6, 0.000884, -1.42e-6), (1.11e-6, -1.42e-6, 0.000596))
GO2_THIGH_MASS, GO2_THIGH_COM = 1.152, (-0.00374, -0.0223, -0.0327)
GO2_THIGH_INERTIA = ((0.00584, 8.72e-5, -2.89e-4), (8.72e-5, 0.0058, 8.08e-4), (-2.89e-4, 8.08e-4, 0.00103))
# Calf including the foot (Menagerie, §1.3); principal axes taken as the calf frame axes.
GO2_CALF_MASS, GO2_CALF_COM = 0.241352, (0.00629595, -0.000622121, -0.141417)
GO2_CALF_INERTIA = ((0.0014901, 0.0, 0.0), (0.0, 0.00146356, 0.0), (0.0, 0.0, 5.31397e-05))
GO2_HIP_LIMIT = (-1.0472, 1.0472)  # §1.4
GO2_FRONT_THIGH_LIMIT = (-1.5708, 3.4907)
GO2_REAR_THIGH_LIMIT = (-0.5236, 4.5379)
GO2_CALF_LIMIT = (-2.7227, -0.83776)
GO2_HIP_THIGH_EFFORT, GO2_CALF_EFFORT = 23.7, 45.43  # N·m, §1.5 (URDF)
GO2_HIP_THIGH_VELOCITY, GO2_CALF_VELOCITY = 30.1, 15.70  # rad/s, §1.5

# D1-550 arm, §2.2: joint origins in the parent link frame, axes, limits. Joint1's URDF axis is -z; we use +z
# (its limits are symmetric, so only the sign convention of the angle changes).
D1_JOINT_ORIGINS = (
    (0.0, 0.0, 0.0738),
    (0.0, -0.0276, 0.0578),
    (0.0, -0.0004, 0.27),
    (0.05, 0.0275, 0.041325),
    (0.15468, -0.0258, 0.0001),
    (0.0777, 0.025822, -0.00107),
)
D1_JOINT_AXES = ("Z", "Y", "Y", "X", "Y", "X")
D1_JOINT_LIMITS = ((-2.36, 2.36), (-1.57, 1.57), (-1.57, 1.57), (-2.36, 2.36), (-1.57, 1.57), (-2.36, 2.36))
# SolidWorks CSV masses (§2.2): arm base block, links 1-6. The pad (rubber + aluminium backing) brings the arm
# to 3.0 kg, the middle of the 3.0-3.2 kg range of §2.5 (the fingers it replaces weighed 0.054 kg).
D1_BASE_MASS = 1.287
D1_LINK_MASSES = (0.408, 0.472, 0.162, 0.234, 0.151, 0.173)
PAD_MASS = 0.114
D1_LINK_COMS = (  # URDF CoM positions in the child frames where given (§2.2), else the link's mid point
    (0.0, 0.0, 0.03),
    (5.8e-5, 0.0272, 0.194),
    (0.0161, 0.0275, 0.0442),
    (0.0961, 0.0, 0.0003),
    (0.0442, 0.0258, 0.0054),
    (0.0384, -0.0004, 0.0061),
)
ARM_MOUNT = (0.05, 0.0, 0.057)  # arm base origin in the trunk frame: on the top surface, 5 cm ahead (§2.5)
PAD_OFFSET = 0.07  # pad contact face along +x of link 6, from the joint-6 axis [m] (§2.5)
PAD_SIZE = (0.005, 0.06, 0.06)  # thickness along the normal, width, height [m] (§2.5)

# Nominal stance (Isaac Lab / legged_gym default, §1.6) and the arm's folded default (§2.4: J2 -90°, J3 +90°).
STANCE_LEGS = {"hip": {"L": 0.1, "R": -0.1}, "thigh": {"F": 0.8, "R": 1.0}, "calf": -1.5}
ARM_FOLDED = (0.0, -1.5708 + 0.2, 1.5708 - 0.2, 0.0, 0.0, 0.0)  # 0.2 rad inside the J2/J3 limits


def nominal_leg_angles() -> np.ndarray:
    """The 12 leg joint angles of the nominal stance [rad], in :data:`LEG_JOINT_NAMES` order."""
    angles = []
    for leg in LEG_NAMES:
        angles += [STANCE_LEGS["hip"][leg[1]], STANCE_LEGS["thigh"][leg[0]], STANCE_LEGS["calf"]]
    return np.array(angles)


@dataclass(frozen=True)
class ArmPreset:
    """Actuator strength of the arm's six joints."""

    name: str
    """Preset name, recorded with every result that uses it."""
    effort_limit: tuple[float, ...]
    """Torque limit per joint [N·m]."""
    stiffness: tuple[float, ...]
    """PD stiffness per joint [N·m/rad]."""
    damping: tuple[float, ...]
    """PD damping per joint [N·m·s/rad]."""
    velocity_limit: tuple[float, ...]
    """Velocity limit per joint [rad/s] (recorded; MuJoCo does not enforce it)."""


ARM_PRESETS = {
    # The real D1-550 servos (§2.1, §2.4): 3.3 N·m on J1-J3, 1.7 N·m on J4-J6. Too weak to squeeze a payload
    # hard enough to lift it by friction (§2.5 estimates 10-15 N at the pad).
    "d1": ArmPreset(
        name="d1",
        effort_limit=(3.3, 3.3, 3.3, 1.7, 1.7, 1.7),
        stiffness=(200.0,) * 6,
        damping=(5.0, 5.0, 4.0, 2.0, 1.0, 1.0),
        velocity_limit=(1.05, 1.05, 1.05, 1.73, 1.73, 1.73),
    ),
    # The strength training uses: ~10x the servo limits, so that two pads can hold a few kilograms by friction
    # (a 2 kg box with mu 0.8 needs >= 12 N per pad, heavier payloads several times that). Gains keep the
    # PD stiff enough that a 0.1 rad error at a 0.4 m lever gives ~40 N at the pad.
    "sim": ArmPreset(
        name="sim",
        effort_limit=(30.0, 30.0, 30.0, 15.0, 15.0, 15.0),
        stiffness=(150.0, 150.0, 150.0, 60.0, 60.0, 60.0),
        damping=(4.0, 4.0, 4.0, 1.5, 1.5, 1.5),
        velocity_limit=(3.0, 3.0, 3.0, 4.0, 4.0, 4.0),
    ),
}


@dataclass(frozen=True)
class ContactMaterial:
    """Friction of a surface (MuJoCo combines a pair by taking the larger value)."""

    name: str
    """Material prim name."""
    static_friction: float
    """Static friction coefficient [-]."""
    dynamic_friction: float
    """Dynamic friction coefficient [-] (Newton and MuJoCo read this one)."""
    torsional_friction: float = 0.005
    """Torsional friction [m] (MuJoCo's second friction parameter)."""
    rolling_friction: float = 0.0001
    """Rolling friction [m]."""


# §5.1 / §5.2: rubber pad on cardboard or wood 0.8-0.9; Go2 feet 0.8; other robot geoms 0.6.
PAD_RUBBER = ContactMaterial("pad_rubber", 1.0, 0.9, torsional_friction=0.02)
FOOT_RUBBER = ContactMaterial("foot_rubber", 0.9, 0.8, torsional_friction=0.02, rolling_friction=0.01)
ROBOT_SHELL = ContactMaterial("robot_shell", 0.6, 0.6)


@dataclass(frozen=True)
class RobotConfig:
    """What varies between authored robots."""

    arm_preset: str = "sim"
    """Arm actuator preset: ``sim`` (training strength) or ``d1`` (real servo limits)."""
    leg_stiffness: float = 50.0
    """Leg PD stiffness [N·m/rad]: Menagerie's Go2 MJX actuators (§1.5), stiffer than Isaac Lab's 25 so the
    trunk carries the 3 kg arm under plain PD with about 2 cm of sag."""
    leg_damping: float = 1.0
    """Leg PD damping [N·m·s/rad] (§3.1, unitree_rl_lab)."""
    joint_armature: float = 0.01
    """Reflected rotor inertia on every joint [kg·m²] (Menagerie Go2, §1.5)."""

    def __post_init__(self) -> None:
        if self.arm_preset not in ARM_PRESETS:
            raise DecplmError(f"unknown arm preset {self.arm_preset!r}; choose one of {sorted(ARM_PRESETS)}")

    @property
    def arm(self) -> ArmPreset:
        return ARM_PRESETS[self.arm_preset]


@dataclass(frozen=True)
class ShapeSpec:
    """A collision shape on a link, in the link frame."""

    name: str
    kind: str  # "box" | "sphere" | "capsule" | "cylinder"
    position: tuple[float, float, float]
    size: tuple[float, ...]  # box: full extents (x, y, z); sphere: (r,); capsule/cylinder: (r, length)
    axis: str = "Z"  # capsule / cylinder axis
    material: ContactMaterial = ROBOT_SHELL


@dataclass(frozen=True)
class LinkSpec:
    """One rigid body of the robot and the joint that connects it to its parent."""

    name: str
    parent: str | None
    joint_name: str | None
    joint_type: str  # "free" (root) | "revolute" | "fixed"
    joint_origin: tuple[float, float, float]  # joint position in the parent frame at zero angle [m]
    axis: str  # "X" | "Y" | "Z"
    limits: tuple[float, float]  # [rad]
    mass: float  # [kg]
    com: tuple[float, float, float]  # [m], link frame
    inertia: tuple[tuple[float, float, float], ...]  # about the CoM, link-frame axes [kg·m²]
    shapes: tuple[ShapeSpec, ...] = field(default_factory=tuple)
    effort_limit: float = 0.0
    stiffness: float = 0.0
    damping: float = 0.0
    velocity_limit: float = 0.0


def _mirror_inertia(inertia, sx: float, sy: float) -> tuple[tuple[float, ...], ...]:
    m = np.diag([sx, sy, 1.0])
    return tuple(tuple(float(v) for v in row) for row in m @ np.array(inertia) @ m)


def _box_inertia(mass: float, size) -> tuple[tuple[float, float, float], ...]:
    x, y, z = size
    return ((mass * (y * y + z * z) / 12, 0.0, 0.0), (0.0, mass * (x * x + z * z) / 12, 0.0), (0.0, 0.0, mass * (x * x + y * y) / 12))


def build_link_specs(config: RobotConfig) -> list[LinkSpec]:
    """The robot as a list of links, parents before children, joints in policy order."""
    links: list[LinkSpec] = []
    body_shapes = (
        ShapeSpec("trunk", "box", (0.0, 0.0, 0.0), GO2_BASE_BOX),
        ShapeSpec("head_upper", "cylinder", (0.285, 0.0, 0.01), (0.05, 0.09), axis="X"),
        ShapeSpec("head_lower", "sphere", (0.293, 0.0, -0.06), (0.047,)),
    )
    links.append(
        LinkSpec("base", None, None, "free", (0, 0, 0), "Z", (0, 0), GO2_BASE_MASS, GO2_BASE_COM, GO2_BASE_INERTIA, body_shapes)
    )
    for leg in LEG_NAMES:
        sx = 1.0 if leg[0] == "F" else -1.0
        sy = 1.0 if leg[1] == "L" else -1.0
        hip_kwargs = dict(effort_limit=GO2_HIP_THIGH_EFFORT, velocity_limit=GO2_HIP_THIGH_VELOCITY)
        hip_kwargs.update(stiffness=config.leg_stiffness, damping=config.leg_damping)
        calf_kwargs = dict(hip_kwargs, effort_limit=GO2_CALF_EFFORT, velocity_limit=GO2_CALF_VELOCITY)
        links.append(
            LinkSpec(
                f"{leg}_hip", "base", f"{leg}_hip_joint", "revolute",
                (sx * GO2_HIP_OFFSET[0], sy * GO2_HIP_OFFSET[1], 0.0), "X", GO2_HIP_LIMIT,
                GO2_HIP_MASS, (sx * GO2_HIP_COM[0], sy * GO2_HIP_COM[1], GO2_HIP_COM[2]),
                _mirror_inertia(GO2_HIP_INERTIA, sx, sy),
                (ShapeSpec(f"{leg}_hip_shape", "cylinder", (0.0, sy * 0.08, 0.0), (0.046, 0.04), axis="Y"),),
                **hip_kwargs,
            )
        )
        links.append(
            LinkSpec(
                f"{leg}_thigh", f"{leg}_hip", f"{leg}_thigh_joint", "revolute",
                (0.0, sy * GO2_THIGH_OFFSET, 0.0), "Y",
                GO2_FRONT_THIGH_LIMIT if sx > 0 else GO2_REAR_THIGH_LIMIT,
                GO2_THIGH_MASS, (GO2_THIGH_COM[0], sy * GO2_THIGH_COM[1], GO2_THIGH_COM[2]),
                _mirror_inertia(GO2_THIGH_INERTIA, 1.0, sy),
                (ShapeSpec(f"{leg}_thigh_shape", "box", (0.0, 0.0, -0.1065), (0.034, 0.0245, 0.213)),),
                **hip_kwargs,
            )
        )
        links.append(
            LinkSpec(
                f"{leg}_calf", f"{leg}_thigh", f"{leg}_calf_joint", "revolute",
                (0.0, 0.0, -GO2_THIGH_LENGTH), "Y", GO2_CALF_LIMIT,
                GO2_CALF_MASS, (GO2_CALF_COM[0], sy * GO2_CALF_COM[1], GO2_CALF_COM[2]), GO2_CALF_INERTIA,
                (
                    ShapeSpec(f"{leg}_calf_shape", "capsule", (0.008, 0.0, -0.08), (0.013, 0.12)),
                    ShapeSpec(f"{leg}_foot", "sphere", GO2_FOOT_OFFSET, (GO2_FOOT_RADIUS,), material=FOOT_RUBBER),
                ),
                **calf_kwargs,
            )
        )
    # Arm: base block welded to the trunk, then six revolute links.
    arm_base_size = (0.09, 0.09, D1_JOINT_ORIGINS[0][2])
    links.append(
        LinkSpec(
            "arm_base", "base", "arm_mount_joint", "fixed", ARM_MOUNT, "Z", (0, 0), D1_BASE_MASS,
            (0.0, 0.0, arm_base_size[2] / 2), _box_inertia(D1_BASE_MASS, arm_base_size),
            (ShapeSpec("arm_base_shape", "box", (0.0, 0.0, arm_base_size[2] / 2), arm_base_size),),
        )
    )
    # Shapes of the arm links (link frame at its joint): simple capsules/boxes following the next joint offset.
    arm_shapes = (
        (ShapeSpec("arm_link1_shape", "cylinder", (0.0, 0.0, 0.03), (0.04, 0.05)),),
        (ShapeSpec("arm_link2_shape", "capsule", (0.0, -0.0, 0.135), (0.03, 0.21)),),
        (ShapeSpec("arm_link3_shape", "box", (0.03, 0.0, 0.03), (0.06, 0.05, 0.05)),),
        (ShapeSpec("arm_link4_shape", "capsule", (0.085, 0.0, 0.0), (0.025, 0.11), axis="X"),),
        (ShapeSpec("arm_link5_shape", "box", (0.04, 0.0, 0.0), (0.05, 0.045, 0.045)),),
        (
            ShapeSpec("arm_link6_shape", "cylinder", (0.025, 0.0, 0.0), (0.025, 0.05), axis="X"),
            ShapeSpec(
                "pad", "box", (PAD_OFFSET - PAD_SIZE[0] / 2, 0.0, 0.0), PAD_SIZE, material=PAD_RUBBER
            ),
        ),
    )
    arm = config.arm
    parent = "arm_base"
    for i in range(6):
        mass = D1_LINK_MASSES[i] + (PAD_MASS if i == 5 else 0.0)
        extent = np.abs(np.array(D1_JOINT_ORIGINS[i + 1])) if i < 5 else np.array([PAD_OFFSET, 0.06, 0.06])
        extent = np.maximum(extent, 0.04)
        links.append(
            LinkSpec(
                f"arm_link{i + 1}", parent, ARM_JOINT_NAMES[i], "revolute", D1_JOINT_ORIGINS[i], D1_JOINT_AXES[i],
                D1_JOINT_LIMITS[i], mass, D1_LINK_COMS[i], _box_inertia(mass, extent), arm_shapes[i],
                effort_limit=arm.effort_limit[i], stiffness=arm.stiffness[i], damping=arm.damping[i],
                velocity_limit=arm.velocity_limit[i],
            )
        )
        parent = f"arm_link{i + 1}"
    return links


def total_mass(links: list[LinkSpec], prefix: str = "") -> float:
    """Sum of link masses [kg] whose names start with ``prefix``."""
    return float(sum(link.mass for link in links if link.name.startswith(prefix)))


# ---------------------------------------------------------------------------------------------------------
# NumPy kinematics (used to lay out scenes and in tests)
# ---------------------------------------------------------------------------------------------------------


def axis_rotation(axis: str, angle: float) -> np.ndarray:
    """3x3 rotation about a principal axis."""
    c, s = math.cos(angle), math.sin(angle)
    if axis == "X":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "Y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def forward_kinematics(links: list[LinkSpec], joint_angles: np.ndarray) -> dict[str, np.ndarray]:
    """Link poses in the base frame as 4x4 matrices, for joint angles in :data:`JOINT_NAMES` order [rad]."""
    angle_of = dict(zip(JOINT_NAMES, np.asarray(joint_angles, dtype=float)))
    poses: dict[str, np.ndarray] = {}
    for link in links:
        if link.parent is None:
            poses[link.name] = np.eye(4)
            continue
        local = np.eye(4)
        local[:3, 3] = link.joint_origin
        if link.joint_type == "revolute":
            local[:3, :3] = axis_rotation(link.axis, angle_of[link.joint_name])
        poses[link.name] = poses[link.parent] @ local
    return poses


def pad_pose_in_base(links: list[LinkSpec], joint_angles: np.ndarray) -> np.ndarray:
    """The pad frame (origin on its contact face, +x its outward normal) in the base frame, 4x4."""
    pad = np.eye(4)
    pad[0, 3] = PAD_OFFSET
    return forward_kinematics(links, joint_angles)["arm_link6"] @ pad


def foot_positions_in_base(links: list[LinkSpec], joint_angles: np.ndarray) -> np.ndarray:
    """Foot sphere centres in the base frame, (4, 3) [m], in :data:`LEG_NAMES` order."""
    poses = forward_kinematics(links, joint_angles)
    return np.stack([(poses[f"{leg}_calf"] @ np.array([*GO2_FOOT_OFFSET, 1.0]))[:3] for leg in LEG_NAMES])


def leg_points_in_base(links: list[LinkSpec], joint_angles: np.ndarray) -> np.ndarray:
    """Each leg's knee (the calf joint) and foot sphere centre in the base frame, (8, 3) [m]: feet then knees, in
    :data:`LEG_NAMES` order."""
    poses = forward_kinematics(links, joint_angles)
    knees = np.stack([poses[f"{leg}_calf"][:3, 3] for leg in LEG_NAMES])
    return np.concatenate([foot_positions_in_base(links, joint_angles), knees])


def nominal_joint_angles(arm: tuple[float, ...] = ARM_FOLDED) -> np.ndarray:
    """All 18 joint angles of the nominal stance with the given arm pose [rad]."""
    return np.concatenate([nominal_leg_angles(), np.asarray(arm, dtype=float)])


def standing_base_height(links: list[LinkSpec], joint_angles: np.ndarray | None = None) -> float:
    """Base height [m] with the lowest foot sphere resting on the ground at the given (default nominal) pose."""
    q = nominal_joint_angles() if joint_angles is None else joint_angles
    feet = foot_positions_in_base(links, q)
    return float(-(feet[:, 2].mean()) + GO2_FOOT_RADIUS)


def write_robot_usd(path: str | Path, config: RobotConfig = RobotConfig()) -> Path:
    """Write a stand-alone robot USD (default prim ``/Robot``) standing at its nominal height."""
    from decplm.usd import stage as usd_stage

    links = build_link_specs(config)
    stage = usd_stage.new_stage(path)
    root = usd_stage.add_robot(stage, "/Robot", config, links, base_position=(0.0, 0.0, standing_base_height(links)))
    stage.SetDefaultPrim(root)
    return usd_stage.save(stage, path)
