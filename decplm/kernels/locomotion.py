"""The low-level velocity-tracking policy's kernels: observation, commands, feet, rewards, ends, disturbances.

Every per-robot kernel runs over ``(world, robot)`` arrays, so the same code serves the 1-robot locomotion
environment and the multi-robot PLM environment (which runs the frozen policy on each robot).

Observation of one robot (:data:`OBSERVATION_FIELDS`, 54 numbers; Isaac Lab's Go2 flat 48 plus the arm):

======================  ====  ===============================================================
field                   size  content
======================  ====  ===============================================================
base_lin_vel               3  base COM velocity in the base frame [m/s]
base_ang_vel               3  base angular velocity in the base frame [rad/s]
projected_gravity          3  unit gravity direction in the base frame [-]
velocity_command           3  commanded (v_x [m/s], v_y [m/s], w_z [rad/s]), base heading frame
leg_joint_pos             12  leg joint positions minus nominal [rad], Go2 order
leg_joint_vel             12  leg joint velocities [rad/s]
last_leg_action           12  the policy's previous action [-] (0 at an episode's first step)
arm_joint_pos              6  arm joint positions minus the nominal (folded) arm pose [rad]
======================  ====  ===============================================================

Action: 12 leg targets, ``q* = q_nominal + action_scale · a`` (scale 0.25, Isaac Lab Go2).

Critic observation (:data:`CRITIC_FIELDS`, 59): the noise-free actor observation, then the base height [m]
and the four feet's contact flags (1 in contact) — privileged, training only.

Rewards (:data:`TERM_NAMES`, Isaac Lab ``Isaac-Velocity-Flat-Unitree-Go2-v0``): each term holds the signed,
unweighted value; ``terms[world, robot, k] = weight_k · value_k · dt`` (Isaac Lab's reward manager scales by
the step ``dt``) and ``reward = Σ_k terms``. Non-finite values (an exploding world) are written as 0.

Random draws use counter-based streams (:mod:`decplm.kernels.rng`): they depend on the seed, the device step
counter and the item index only.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import warp as wp

from decplm.errors import DecplmError
from decplm.kernels.actuation import pd_torque
from decplm.kernels.frames import projected_gravity, rotate_planar, yaw_of_quat
from decplm.kernels.rng import stream_for

# Nothing differentiates through these kernels: no adjoint code to generate and compile (a cold start compiles
# every module of the step; issue 41).
wp.set_module_options({"enable_backward": False})

LEG_JOINTS = wp.constant(12)
"""Leg joints per robot (first in the per-robot joint order)."""
ARM_JOINTS = wp.constant(6)
"""Arm joints per robot (after the legs)."""
FEET = wp.constant(4)
"""Feet per robot, FL, FR, RL, RR."""

OBSERVATION_FIELDS: tuple[tuple[str, int], ...] = (
    ("base_lin_vel", 3),
    ("base_ang_vel", 3),
    ("projected_gravity", 3),
    ("velocity_command", 3),
    ("leg_joint_pos", 12),
    ("leg_joint_vel", 12),
    ("last_leg_action", 12),
    ("arm_joint_pos", 6),
)
"""Actor observation terms in concatenation order (name, size)."""
OBSERVATION_SIZE = sum(size for _, size in OBSERVATION_FIELDS)
CRITIC_FIELDS: tuple[tuple[str, int], ...] = (*OBSERVATION_FIELDS, ("base_height", 1), ("foot_contact", 4))
"""Critic observation terms in concatenation order."""
CRITIC_SIZE = sum(size for _, size in CRITIC_FIELDS)
ACTION_SIZE = 12
"""Leg joint targets per robot."""


def _offsets(fields_: tuple[tuple[str, int], ...]) -> dict[str, int]:
    offsets, start = {}, 0
    for name, size in fields_:
        offsets[name] = start
        start += size
    return offsets


_OFFSETS = _offsets(CRITIC_FIELDS)
OFFSET_LIN_VEL = wp.constant(_OFFSETS["base_lin_vel"])
OFFSET_ANG_VEL = wp.constant(_OFFSETS["base_ang_vel"])
OFFSET_GRAVITY = wp.constant(_OFFSETS["projected_gravity"])
OFFSET_COMMAND = wp.constant(_OFFSETS["velocity_command"])
OFFSET_LEG_POS = wp.constant(_OFFSETS["leg_joint_pos"])
OFFSET_LEG_VEL = wp.constant(_OFFSETS["leg_joint_vel"])
OFFSET_LAST_ACTION = wp.constant(_OFFSETS["last_leg_action"])
OFFSET_ARM_POS = wp.constant(_OFFSETS["arm_joint_pos"])
OFFSET_BASE_HEIGHT = wp.constant(_OFFSETS["base_height"])
OFFSET_FOOT_CONTACT = wp.constant(_OFFSETS["foot_contact"])
ACTOR_SIZE_CONST = wp.constant(OBSERVATION_SIZE)

TERM_NAMES: tuple[str, ...] = (
    "track_lin_vel_xy",
    "track_ang_vel_z",
    "lin_vel_z",
    "ang_vel_xy",
    "joint_torques",
    "joint_accelerations",
    "action_rate",
    "feet_air_time",
    "flat_orientation",
    "base_height",
    "hip_deviation",
    "standing_feet_up",
)
"""Reward term names in buffer order; logged as ``reward/<name>``."""
TERM_COUNT = len(TERM_NAMES)
TERM_TRACK_LIN_VEL = wp.constant(0)
TERM_TRACK_ANG_VEL = wp.constant(1)
TERM_LIN_VEL_Z = wp.constant(2)
TERM_ANG_VEL_XY = wp.constant(3)
TERM_JOINT_TORQUES = wp.constant(4)
TERM_JOINT_ACCELERATIONS = wp.constant(5)
TERM_ACTION_RATE = wp.constant(6)
TERM_FEET_AIR_TIME = wp.constant(7)
TERM_FLAT_ORIENTATION = wp.constant(8)
TERM_BASE_HEIGHT = wp.constant(9)
TERM_HIP_DEVIATION = wp.constant(10)
TERM_STANDING_FEET_UP = wp.constant(11)


# ----------------------------------------------------------------------------------------------------
# configs
# ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LocomotionRewardConfig:
    """Weights (non-negative; the term carries the sign) and parameters, Isaac Lab Go2 flat (facts §3.2)."""

    track_lin_vel_xy: float = 1.5
    """``exp(−‖v_cmd,xy − v_xy‖² / σ²)`` [-], base-frame planar velocity tracking."""
    track_ang_vel_z: float = 0.75
    """``exp(−(w_cmd − w_z)² / σ²)`` [-], yaw-rate tracking."""
    lin_vel_z: float = 2.0
    """``−v_z²`` [m²/s²], base-frame vertical velocity."""
    ang_vel_xy: float = 0.05
    """``−(w_x² + w_y²)`` [rad²/s²], roll and pitch rates."""
    joint_torques: float = 2.0e-4
    """``−Σ τ²`` [N²·m²] over the 12 leg joints (PD torque estimate, clipped to the effort limit)."""
    joint_accelerations: float = 2.5e-7
    """``−Σ q̈²`` [rad²/s⁴] over the 12 leg joints (finite difference over one control step)."""
    action_rate: float = 0.01
    """``−Σ (a − a_prev)²`` [-] over the 12 actions."""
    feet_air_time: float = 0.25
    """``Σ_feet (t_air − threshold) · first_contact`` [s], only while ``‖v_cmd,xy‖ > feet_air_time_min_command``."""
    flat_orientation: float = 2.5
    """``−(g_x² + g_y²)`` [-], horizontal part of projected gravity."""
    base_height: float = 50.0
    """``−(z_base − base_height_target)²`` [m²], base origin height over the flat ground. Not in Isaac Lab's Go2
    flat recipe (legged_gym has the term at weight 0): without it the CPU-trained policy walked crouched, its base
    at 0.13-0.19 m instead of ~0.29 m within a second of the start, which lowers the arm by as much and breaks the
    high level's contact geometry (``docs/results/loco_cpu_probe.md``). At 50, a 15 cm crouch costs half the
    tracking reward."""
    hip_deviation: float = 1.0
    """``−Σ_legs (q_hip − q_hip,nominal)²`` [rad²] over the four abduction joints. Not in Isaac Lab's Go2 flat recipe
    (unitree_rl_gym's humanoids have it as ``hip_pos``): without it the four-stage CPU policy stood with its front
    feet splayed out and its rear feet tucked in, every hip 0.33 rad from nominal on average, so the front feet
    reached 0.25 m to the side of the base and touched the neighbours' feet at the 0.5 m spacing of the 10-robot
    team (robot-robot contacts in every episode of the reference sweep). At 1, that stance costs 0.44 a second,
    a fifth of what the two tracking terms pay at best."""
    standing_feet_up: float = 0.0
    """``−Σ_feet (1 − contact)`` [-], only while the command is to stand (``‖v_cmd,xy‖`` and ``|w_cmd|`` at most
    ``standing_max_command``). Not in Isaac Lab's Go2 recipe (legged_gym's ``stand_still`` penalizes the joints'
    offsets instead, which a robot leaning against a load must have). Off by default: the shipped low levels were
    trained without it. It was tried on a low level fine-tuned under a pinch's steady load, which stepped where
    the IK reference held still (``docs/results/loco_pinch_load.md``)."""
    standing_max_command: float = 0.1
    """Planar command speed [m/s] and yaw rate [rad/s] up to which a command counts as standing."""
    base_height_target: float = 0.29
    """[m] the height the robot stands at with zero actions (measured: 0.28-0.30 m, nominal stance 0.32 m less
    the legs' PD sag under the arm's 3 kg)."""
    tracking_sigma_squared: float = 0.25
    """σ² of both tracking exponentials [m²/s², rad²/s²]."""
    feet_air_time_threshold: float = 0.5
    """Air time [s] a step must last to earn a positive air-time reward."""
    feet_air_time_min_command: float = 0.1
    """Planar command speed [m/s] below which the air-time reward is off."""
    clip_total_at_zero: bool = True
    """Clip each step's total reward at 0 from below (MuJoCo Playground's Go1 recipe, facts §4). With the arm's
    extra 3 kg the PD torque penalty alone outweighs the tracking rewards of a standing robot, and a policy
    trained on a negative per-step total learns to end its episodes early (seen: episodes fell from 6 s to 0.3 s
    over 150 CPU iterations); clipped, living is never worse than falling. Per-term buffers stay unclipped."""

    def weights(self) -> np.ndarray:
        """``(term,)`` float32 weights in :data:`TERM_NAMES` order."""
        return np.array([getattr(self, name) for name in TERM_NAMES], dtype=np.float32)


@dataclass(frozen=True)
class VelocityCommandConfig:
    """Velocity command sampling (Isaac Lab's UniformVelocityCommand without the heading controller)."""

    lin_vel_x: float = 1.0
    """Half-range [m/s]: v_x ~ U(−lin_vel_x, lin_vel_x)."""
    lin_vel_y: float = 1.0
    """Half-range [m/s] of v_y."""
    ang_vel_z: float = 1.0
    """Half-range [rad/s] of w_z."""
    standing_probability: float = 0.1
    """Probability [-] of a zero command at each draw (Isaac Lab 0.02; more here since the high level holds
    still while pinching)."""
    resample_time: float = 10.0
    """Seconds between draws within an episode (and one at every reset); ``inf`` for never."""

    def parameters(self, control_dt: float) -> np.ndarray:
        """``(5,)`` float32 device parameters: half-ranges, standing probability, resample period [steps]."""
        steps = self.resample_time / control_dt if np.isfinite(self.resample_time) else 1.0e9
        return np.array(
            [self.lin_vel_x, self.lin_vel_y, self.ang_vel_z, self.standing_probability, max(round(steps), 1)],
            dtype=np.float32,
        )


@dataclass(frozen=True)
class ArmDisturbanceConfig:
    """Random arm joint targets that move slowly, so the legs learn to balance whatever the arm does."""

    range_fraction: float = 0.6
    """Goals are drawn per joint in ``[nominal − f·(nominal − lower), nominal + f·(upper − nominal)]`` [-]."""
    max_speed: float = 0.8
    """Speed [rad/s] at which each target moves towards its goal."""
    hold_time: float = 2.0
    """Mean time [s] between goal draws (a draw happens at each step with probability dt / hold_time)."""
    folded_probability: float = 0.2
    """Probability [-] that a drawn goal is the nominal folded pose."""


@dataclass(frozen=True)
class PushConfig:
    """Random external force on the pad and velocity kicks of the base."""

    pad_force: float = 30.0
    """Half-range [N] per axis (world frame) of the force on the pad's link."""
    pad_force_probability: float = 0.5
    """Probability [-] that a drawn pad force is non-zero."""
    pad_force_hold_time: float = 1.5
    """Mean time [s] between pad-force draws."""
    push_velocity: float = 0.5
    """Half-range [m/s] of the base's planar velocity kick (Isaac Lab rough: ±0.5)."""
    push_interval: float = 8.0
    """Mean time [s] between kicks (a kick happens at each step with probability dt / push_interval)."""


@dataclass(frozen=True)
class PinchLoadConfig:
    """A pinch's steady load: for a whole episode the arm holds a pinch pose and the pad is pushed back and down.

    Two robots holding a payload between their pads load each pad with the squeeze (back along the robot's
    heading) and a share of the payload's weight (down), steadily, while they walk. The random pad forces of
    :class:`PushConfig` are short and point anywhere, and the random arm goals never reach forward as far as a
    pinch does, so a low level trained only with them has not met this load (``docs/results/plm_reference_carry.md``).
    The defaults are what the IK reference's pads felt while the 2-robot team carried the box (median 42 N back,
    9 N down, 5-95 % spans 25-57 N and 1-18 N; arm pose the median of those steps).
    """

    probability: float = 0.0
    """Share [-] of robot-episodes with the load (drawn at each reset); 0 turns it off."""
    arm_pose: tuple[float, float, float, float, float, float] = (-0.075, 0.76, -0.11, 0.0, -0.52, 0.03)
    """Arm joint goal [rad] of a loaded episode (the IK reference's median pose at a pinch)."""
    arm_pose_spread: float = 0.15
    """Half-range [rad] of a uniform offset drawn per joint and episode around ``arm_pose``."""
    back: tuple[float, float] = (25.0, 57.0)
    """Range [N] of the push back along the base's heading, drawn per episode."""
    down: tuple[float, float] = (0.0, 18.0)
    """Range [N] of the downward push, drawn per episode."""
    side: float = 5.0
    """Half-range [N] of the sideways push, drawn per episode."""
    ramp_time: float = 0.5
    """Time [s] over which the load rises once the arm's target has reached its goal."""
    arrival_tolerance: float = 0.02
    """Largest joint distance [rad] between the arm's target and its goal at which the arm counts as arrived."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.probability <= 1.0:
            raise DecplmError(f"pinch load probability must be in [0, 1], got {self.probability}")
        if len(self.arm_pose) != 6:
            raise DecplmError(f"pinch load arm_pose needs 6 joint angles, got {len(self.arm_pose)}")
        for name in ("back", "down"):
            low, high = getattr(self, name)
            if not 0.0 <= low <= high:
                raise DecplmError(f"pinch load {name} must be a range 0 <= low <= high [N], got {(low, high)}")
        if self.side < 0.0 or self.arm_pose_spread < 0.0 or self.ramp_time <= 0.0 or self.arrival_tolerance <= 0.0:
            raise DecplmError("pinch load side and arm_pose_spread must be >= 0, ramp_time and arrival_tolerance > 0")


@dataclass(frozen=True)
class LocomotionTerminationConfig:
    """When an episode ends."""

    episode_length: float = 20.0
    """Episode duration [s]; reaching it truncates (Isaac Lab 20 s)."""
    base_contact_height: float = 0.01
    """A corner of the trunk box below this height [m] counts as base contact (Isaac Lab's base_contact)."""
    max_base_tilt: float = 1.0
    """Tilt [rad] of the base's up axis beyond which the robot has fallen."""
    min_base_height: float = 0.12
    """Base origin height [m] below which the robot has fallen."""


@dataclass(frozen=True)
class FootGeometry:
    """Where a foot sphere sits on its calf, for contact on flat ground (ground plane at z = 0)."""

    offset: tuple[float, float, float] = (-0.002, 0.0, -0.213)
    """Foot sphere centre in the calf frame [m] (go2_d1.md §1.2)."""
    radius: float = 0.022
    """Foot sphere radius [m]."""
    contact_height: float = 0.005
    """Clearance [m] of the sphere's lowest point below which the foot is in contact."""


def config_dict(config) -> dict:
    """A frozen config as a JSON-friendly dict (one level)."""
    return {f.name: getattr(config, f.name) for f in fields(config)}


# ----------------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------------


@wp.func
def finite_or_zero(x: float) -> float:
    return wp.where(wp.isfinite(x), x, 0.0)


@wp.func
def store_term(terms: wp.array3d(dtype=float), world: int, robot: int, k: int, weights: wp.array(dtype=float), value: float, dt: float) -> float:
    """Writes ``weight_k · value · dt`` (0 if not finite) as term ``k`` and returns it."""
    term = finite_or_zero(weights[k] * value * dt)
    terms[world, robot, k] = term
    return term


@wp.func
def write_observation_vec3(out: wp.array3d(dtype=float), world: int, robot: int, offset: int, value: wp.vec3):
    for i in range(3):
        out[world, robot, offset + i] = finite_or_zero(value[i])


@wp.func
def trunk_lowest_corner(pose: wp.transform, half_extents: wp.vec3) -> float:
    """Height [m] of the lowest corner of a box of ``half_extents`` centred at ``pose``."""
    lowest = float(1.0e9)
    for corner in range(8):
        sx = wp.where((corner & 1) != 0, 1.0, -1.0)
        sy = wp.where((corner & 2) != 0, 1.0, -1.0)
        sz = wp.where((corner & 4) != 0, 1.0, -1.0)
        local = wp.vec3(sx * half_extents[0], sy * half_extents[1], sz * half_extents[2])
        lowest = wp.min(lowest, wp.transform_point(pose, local)[2])
    return lowest


@wp.func
def tilt_of(rotation: wp.quat) -> float:
    """Angle [rad] between a frame's +z and world +z."""
    up = wp.quat_rotate(rotation, wp.vec3(0.0, 0.0, 1.0))
    return wp.acos(wp.clamp(up[2], -1.0, 1.0))


# ----------------------------------------------------------------------------------------------------
# observations
# ----------------------------------------------------------------------------------------------------


@wp.kernel
def assemble_locomotion_observations_kernel(
    base_poses: wp.array2d(dtype=wp.transform),
    base_velocities: wp.array2d(dtype=wp.spatial_vector),
    joint_positions: wp.array3d(dtype=float),
    joint_velocities: wp.array3d(dtype=float),
    nominal_joint_positions: wp.array(dtype=float),
    commands: wp.array2d(dtype=wp.vec3),
    last_actions: wp.array3d(dtype=float),
    foot_contact: wp.array3d(dtype=wp.int32),
    observations: wp.array3d(dtype=float),
    critic_observations: wp.array3d(dtype=float),
):
    world, robot = wp.tid()
    pose = base_poses[world, robot]
    rotation = wp.transform_get_rotation(pose)
    velocity = base_velocities[world, robot]
    out = critic_observations
    write_observation_vec3(out, world, robot, OFFSET_LIN_VEL, wp.quat_rotate_inv(rotation, wp.spatial_top(velocity)))
    write_observation_vec3(out, world, robot, OFFSET_ANG_VEL, wp.quat_rotate_inv(rotation, wp.spatial_bottom(velocity)))
    write_observation_vec3(out, world, robot, OFFSET_GRAVITY, projected_gravity(rotation))
    write_observation_vec3(out, world, robot, OFFSET_COMMAND, commands[world, robot])
    for j in range(LEG_JOINTS):
        out[world, robot, OFFSET_LEG_POS + j] = finite_or_zero(joint_positions[world, robot, j] - nominal_joint_positions[j])
        out[world, robot, OFFSET_LEG_VEL + j] = finite_or_zero(joint_velocities[world, robot, j])
        out[world, robot, OFFSET_LAST_ACTION + j] = finite_or_zero(last_actions[world, robot, j])
    for j in range(ARM_JOINTS):
        k = LEG_JOINTS + j
        out[world, robot, OFFSET_ARM_POS + j] = finite_or_zero(joint_positions[world, robot, k] - nominal_joint_positions[k])
    out[world, robot, OFFSET_BASE_HEIGHT] = finite_or_zero(wp.transform_get_translation(pose)[2])
    for f in range(FEET):
        out[world, robot, OFFSET_FOOT_CONTACT + f] = float(foot_contact[world, robot, f])
    for c in range(ACTOR_SIZE_CONST):
        observations[world, robot, c] = out[world, robot, c]


# ----------------------------------------------------------------------------------------------------
# commands
# ----------------------------------------------------------------------------------------------------


@wp.kernel
def sample_velocity_commands_kernel(
    reset_mask: wp.array(dtype=wp.int32),
    episode_step: wp.array(dtype=wp.int32),
    parameters: wp.array(dtype=float),
    seed: int,
    step_counter: wp.array(dtype=wp.int32),
    commands: wp.array2d(dtype=wp.vec3),
):
    world, robot = wp.tid()
    period = wp.max(int(parameters[4]), 1)
    if reset_mask[world] == 0 and (episode_step[world] == 0 or episode_step[world] % period != 0):
        return
    state = stream_for(seed, step_counter[0], world * commands.shape[1] + robot)
    vx = wp.randf(state, -parameters[0], parameters[0])
    vy = wp.randf(state, -parameters[1], parameters[1])
    wz = wp.randf(state, -parameters[2], parameters[2])
    standing = wp.randf(state) < parameters[3]
    commands[world, robot] = wp.where(standing, wp.vec3(0.0, 0.0, 0.0), wp.vec3(vx, vy, wz))


# ----------------------------------------------------------------------------------------------------
# feet and torques
# ----------------------------------------------------------------------------------------------------


@wp.kernel
def update_foot_contacts_kernel(
    body_q: wp.array(dtype=wp.transform),
    foot_body: wp.array3d(dtype=wp.int32),
    foot_offset: wp.vec3,
    foot_radius: float,
    contact_height: float,
    dt: float,
    foot_contact: wp.array3d(dtype=wp.int32),
    air_time: wp.array3d(dtype=float),
    last_air_time: wp.array3d(dtype=float),
    first_contact: wp.array3d(dtype=wp.int32),
):
    world, robot, foot = wp.tid()
    centre = wp.transform_point(body_q[foot_body[world, robot, foot]], foot_offset)
    touching = centre[2] - foot_radius < contact_height
    first_contact[world, robot, foot] = 0
    if touching:
        if air_time[world, robot, foot] > 0.0:
            # Touch-down: remember how long the step was in the air.
            last_air_time[world, robot, foot] = air_time[world, robot, foot]
            first_contact[world, robot, foot] = 1
        air_time[world, robot, foot] = 0.0
        foot_contact[world, robot, foot] = 1
    else:
        air_time[world, robot, foot] = air_time[world, robot, foot] + dt
        foot_contact[world, robot, foot] = 0


@wp.kernel
def estimate_leg_torques_kernel(
    leg_targets: wp.array3d(dtype=float),
    joint_positions: wp.array3d(dtype=float),
    joint_velocities: wp.array3d(dtype=float),
    stiffness: wp.array(dtype=float),
    damping: wp.array(dtype=float),
    effort_limit: wp.array(dtype=float),
    torques: wp.array3d(dtype=float),
):
    world, robot, joint = wp.tid()
    torques[world, robot, joint] = pd_torque(
        stiffness[joint], damping[joint], effort_limit[joint],
        leg_targets[world, robot, joint], joint_positions[world, robot, joint], joint_velocities[world, robot, joint],
    )


# ----------------------------------------------------------------------------------------------------
# rewards
# ----------------------------------------------------------------------------------------------------


@wp.kernel
def compute_locomotion_reward_terms_kernel(
    base_poses: wp.array2d(dtype=wp.transform),
    base_velocities: wp.array2d(dtype=wp.spatial_vector),
    commands: wp.array2d(dtype=wp.vec3),
    joint_velocities: wp.array3d(dtype=float),
    previous_joint_velocities: wp.array3d(dtype=float),
    leg_torques: wp.array3d(dtype=float),
    actions: wp.array3d(dtype=float),
    last_actions: wp.array3d(dtype=float),
    last_air_time: wp.array3d(dtype=float),
    first_contact: wp.array3d(dtype=wp.int32),
    foot_contact: wp.array3d(dtype=wp.int32),
    joint_positions: wp.array3d(dtype=float),
    nominal_joint_positions: wp.array(dtype=float),
    weights: wp.array(dtype=float),
    tracking_sigma_squared: float,
    air_time_threshold: float,
    air_time_min_command: float,
    standing_max_command: float,
    base_height_target: float,
    dt: float,
    clip_total_at_zero: int,
    terms: wp.array3d(dtype=float),
    total: wp.array2d(dtype=float),
    lin_vel_error_sum: wp.array2d(dtype=float),
    ang_vel_error_sum: wp.array2d(dtype=float),
):
    world, robot = wp.tid()
    rotation = wp.transform_get_rotation(base_poses[world, robot])
    velocity = base_velocities[world, robot]
    v = wp.quat_rotate_inv(rotation, wp.spatial_top(velocity))
    w = wp.quat_rotate_inv(rotation, wp.spatial_bottom(velocity))
    command = commands[world, robot]
    ex = command[0] - v[0]
    ey = command[1] - v[1]
    ez = command[2] - w[2]
    gravity = projected_gravity(rotation)
    torque_sq = float(0.0)
    acceleration_sq = float(0.0)
    action_rate = float(0.0)
    for j in range(LEG_JOINTS):
        torque_sq += leg_torques[world, robot, j] * leg_torques[world, robot, j]
        qdd = (joint_velocities[world, robot, j] - previous_joint_velocities[world, robot, j]) / dt
        acceleration_sq += qdd * qdd
        da = actions[world, robot, j] - last_actions[world, robot, j]
        action_rate += da * da
    air = float(0.0)
    hip_sq = float(0.0)
    feet_up = float(0.0)
    for f in range(FEET):
        air += (last_air_time[world, robot, f] - air_time_threshold) * float(first_contact[world, robot, f])
        feet_up += float(1 - foot_contact[world, robot, f])
        dh = joint_positions[world, robot, 3 * f] - nominal_joint_positions[3 * f]  # hip, thigh, calf per leg
        hip_sq += dh * dh
    planar_command = wp.sqrt(command[0] * command[0] + command[1] * command[1])
    moving = planar_command > air_time_min_command
    standing = planar_command <= standing_max_command and wp.abs(command[2]) <= standing_max_command
    reward = float(0.0)
    reward += store_term(terms, world, robot, TERM_TRACK_LIN_VEL, weights, wp.exp(-(ex * ex + ey * ey) / tracking_sigma_squared), dt)
    reward += store_term(terms, world, robot, TERM_TRACK_ANG_VEL, weights, wp.exp(-(ez * ez) / tracking_sigma_squared), dt)
    reward += store_term(terms, world, robot, TERM_LIN_VEL_Z, weights, -(v[2] * v[2]), dt)
    reward += store_term(terms, world, robot, TERM_ANG_VEL_XY, weights, -(w[0] * w[0] + w[1] * w[1]), dt)
    reward += store_term(terms, world, robot, TERM_JOINT_TORQUES, weights, -torque_sq, dt)
    reward += store_term(terms, world, robot, TERM_JOINT_ACCELERATIONS, weights, -acceleration_sq, dt)
    reward += store_term(terms, world, robot, TERM_ACTION_RATE, weights, -action_rate, dt)
    reward += store_term(terms, world, robot, TERM_FEET_AIR_TIME, weights, wp.where(moving, air, 0.0), dt)
    reward += store_term(terms, world, robot, TERM_FLAT_ORIENTATION, weights, -(gravity[0] * gravity[0] + gravity[1] * gravity[1]), dt)
    dz = wp.transform_get_translation(base_poses[world, robot])[2] - base_height_target
    reward += store_term(terms, world, robot, TERM_BASE_HEIGHT, weights, -(dz * dz), dt)
    reward += store_term(terms, world, robot, TERM_HIP_DEVIATION, weights, -hip_sq, dt)
    reward += store_term(terms, world, robot, TERM_STANDING_FEET_UP, weights, wp.where(standing, -feet_up, 0.0), dt)
    if clip_total_at_zero != 0:
        reward = wp.max(reward, 0.0)
    total[world, robot] = reward
    # Tracking errors summed over the episode, for evaluation: mean over x and y of the squared error.
    lin_vel_error_sum[world, robot] = lin_vel_error_sum[world, robot] + finite_or_zero(0.5 * (ex * ex + ey * ey))
    ang_vel_error_sum[world, robot] = ang_vel_error_sum[world, robot] + finite_or_zero(ez * ez)


# ----------------------------------------------------------------------------------------------------
# episode ends
# ----------------------------------------------------------------------------------------------------


@wp.kernel
def compute_locomotion_terminations_kernel(
    base_poses: wp.array2d(dtype=wp.transform),
    trunk_offset: wp.transform,
    trunk_half_extents: wp.vec3,
    unstable: wp.array(dtype=wp.int32),
    episode_step: wp.array(dtype=wp.int32),
    max_episode_steps: int,
    base_contact_height: float,
    max_base_tilt: float,
    min_base_height: float,
    lin_vel_error_sum: wp.array2d(dtype=float),
    ang_vel_error_sum: wp.array2d(dtype=float),
    terminated: wp.array(dtype=wp.bool),
    truncated: wp.array(dtype=wp.bool),
    reset_mask: wp.array(dtype=wp.int32),
    solver_reset_mask: wp.array(dtype=wp.bool),
    fell: wp.array(dtype=float),
    episode_lin_vel_error: wp.array(dtype=float),
    episode_ang_vel_error: wp.array(dtype=float),
    episode_steps: wp.array(dtype=float),
):
    world = wp.tid()
    steps = episode_step[world] + 1
    episode_step[world] = steps
    any_fallen = bool(False)
    lin_sum = float(0.0)
    ang_sum = float(0.0)
    robot_count = base_poses.shape[1]
    for robot in range(robot_count):
        pose = base_poses[world, robot]
        trunk = wp.transform_multiply(pose, trunk_offset)
        position = wp.transform_get_translation(pose)
        height = position[2]
        fallen = trunk_lowest_corner(trunk, trunk_half_extents) < base_contact_height
        fallen = fallen or tilt_of(wp.transform_get_rotation(pose)) > max_base_tilt or height < min_base_height
        # NaN fails every comparison above; a non-finite pose always ends the episode.
        finite = wp.isfinite(position[0]) and wp.isfinite(position[1]) and wp.isfinite(height)
        fallen = fallen or not finite
        any_fallen = any_fallen or fallen
        lin_sum += lin_vel_error_sum[world, robot]
        ang_sum += ang_vel_error_sum[world, robot]
    ended = any_fallen or unstable[world] != 0
    timed_out = not ended and steps >= max_episode_steps
    terminated[world] = ended
    truncated[world] = timed_out
    done = ended or timed_out
    reset_mask[world] = wp.where(done, 1, 0)
    solver_reset_mask[world] = done
    # Episode statistics, meaningful where the episode ended this step.
    count = float(steps) * float(robot_count)
    fell[world] = wp.where(ended, 1.0, 0.0)
    episode_lin_vel_error[world] = wp.sqrt(lin_sum / count)
    episode_ang_vel_error[world] = wp.sqrt(ang_sum / count)
    episode_steps[world] = float(steps)
    if done:
        episode_step[world] = 0
        for robot in range(robot_count):
            lin_vel_error_sum[world, robot] = 0.0
            ang_vel_error_sum[world, robot] = 0.0


# ----------------------------------------------------------------------------------------------------
# disturbances
# ----------------------------------------------------------------------------------------------------


@wp.kernel
def update_arm_disturbance_kernel(
    reset_mask: wp.array(dtype=wp.int32),
    arm_nominal: wp.array(dtype=float),
    arm_lower: wp.array(dtype=float),
    arm_upper: wp.array(dtype=float),
    range_fraction: float,
    max_step: float,
    draw_probability: float,
    folded_probability: float,
    advance_others: int,
    seed: int,
    step_counter: wp.array(dtype=wp.int32),
    arm_goals: wp.array3d(dtype=float),
    arm_targets: wp.array3d(dtype=float),
):
    world, robot = wp.tid()
    state = stream_for(seed, step_counter[0], world * arm_goals.shape[1] + robot)
    reset = reset_mask[world] != 0
    if not reset and advance_others == 0:
        return
    if reset:
        for j in range(ARM_JOINTS):
            arm_targets[world, robot, j] = arm_nominal[j]
    draw = wp.randf(state) < draw_probability
    folded = wp.randf(state) < folded_probability
    for j in range(ARM_JOINTS):
        # Draw every joint's number every step, so the stream's use never depends on the data.
        u = wp.randf(state)
        if reset or draw:
            nominal = arm_nominal[j]
            low = nominal - range_fraction * (nominal - arm_lower[j])
            high = nominal + range_fraction * (arm_upper[j] - nominal)
            arm_goals[world, robot, j] = wp.where(folded, nominal, low + u * (high - low))
        target = arm_targets[world, robot, j]
        arm_targets[world, robot, j] = target + wp.clamp(arm_goals[world, robot, j] - target, -max_step, max_step)


@wp.kernel
def update_pushes_kernel(
    reset_mask: wp.array(dtype=wp.int32),
    pad_force_limit: float,
    pad_force_probability: float,
    pad_draw_probability: float,
    push_velocity: float,
    push_probability: float,
    advance_others: int,
    seed: int,
    step_counter: wp.array(dtype=wp.int32),
    pad_forces: wp.array2d(dtype=wp.vec3),
    push_velocities: wp.array2d(dtype=wp.vec3),
):
    world, robot = wp.tid()
    if reset_mask[world] == 0 and advance_others == 0:
        return
    state = stream_for(seed, step_counter[0], world * pad_forces.shape[1] + robot)
    f = pad_force_limit
    force = wp.vec3(wp.randf(state, -f, f), wp.randf(state, -f, f), wp.randf(state, -f, f))
    force_on = wp.randf(state) < pad_force_probability
    draw = wp.randf(state) < pad_draw_probability
    p = push_velocity
    kick = wp.vec3(wp.randf(state, -p, p), wp.randf(state, -p, p), 0.0)
    push = wp.randf(state) < push_probability
    reset = reset_mask[world] != 0
    if reset:
        pad_forces[world, robot] = wp.vec3(0.0, 0.0, 0.0)
    elif draw:
        pad_forces[world, robot] = wp.where(force_on, force, wp.vec3(0.0, 0.0, 0.0))
    push_velocities[world, robot] = wp.where(push and not reset, kick, wp.vec3(0.0, 0.0, 0.0))


@wp.kernel
def update_pinch_load_kernel(
    reset_mask: wp.array(dtype=wp.int32),
    arm_nominal: wp.array(dtype=float),
    arm_lower: wp.array(dtype=float),
    arm_upper: wp.array(dtype=float),
    pose: wp.array(dtype=float),
    probability: float,
    spread: float,
    back_range: wp.vec2,
    down_range: wp.vec2,
    side: float,
    max_step: float,
    ramp_step: float,
    tolerance: float,
    advance_others: int,
    seed: int,
    step_counter: wp.array(dtype=wp.int32),
    loaded: wp.array2d(dtype=wp.int32),
    goals: wp.array3d(dtype=float),
    load: wp.array2d(dtype=wp.vec3),
    scale: wp.array2d(dtype=float),
    targets: wp.array3d(dtype=float),
    arm_targets: wp.array3d(dtype=float),
):
    world, robot = wp.tid()
    reset = reset_mask[world] != 0
    if not reset and advance_others == 0:
        return
    if reset:
        state = stream_for(seed, step_counter[0], world * loaded.shape[1] + robot)
        on = wp.randf(state) < probability
        loaded[world, robot] = wp.where(on, 1, 0)
        for j in range(ARM_JOINTS):
            goal = pose[j] + wp.randf(state, -spread, spread)
            goals[world, robot, j] = wp.clamp(goal, arm_lower[j], arm_upper[j])
        back = wp.randf(state, back_range[0], back_range[1])
        sideways = wp.randf(state, -side, side)
        down = wp.randf(state, down_range[0], down_range[1])
        load[world, robot] = wp.vec3(-back, sideways, -down)
        scale[world, robot] = 0.0
        if not on:
            return
        # The arm restarts folded, like every robot's, and swings to the pinch pose.
        for j in range(ARM_JOINTS):
            targets[world, robot, j] = arm_nominal[j]
    if loaded[world, robot] == 0:
        return
    # Loaded robots' targets follow the pinch goal from their own state: the random arm motion's are overwritten.
    gap = float(0.0)
    for j in range(ARM_JOINTS):
        target = targets[world, robot, j]
        if not reset:
            target = target + wp.clamp(goals[world, robot, j] - target, -max_step, max_step)
        targets[world, robot, j] = target
        arm_targets[world, robot, j] = target
        gap = wp.max(gap, wp.abs(goals[world, robot, j] - target))
    if gap <= tolerance:
        scale[world, robot] = wp.min(scale[world, robot] + ramp_step, 1.0)


@wp.kernel
def compose_pad_forces_kernel(
    pad_forces: wp.array2d(dtype=wp.vec3),
    load: wp.array2d(dtype=wp.vec3),
    scale: wp.array2d(dtype=float),
    base_poses: wp.array2d(dtype=wp.transform),
    applied: wp.array2d(dtype=wp.vec3),
):
    world, robot = wp.tid()
    yaw = yaw_of_quat(wp.transform_get_rotation(base_poses[world, robot]))
    applied[world, robot] = pad_forces[world, robot] + scale[world, robot] * rotate_planar(yaw, load[world, robot])


@wp.kernel
def apply_pushes_kernel(
    pad_forces: wp.array2d(dtype=wp.vec3),
    push_velocities: wp.array2d(dtype=wp.vec3),
    pad_body: wp.array2d(dtype=wp.int32),
    root_qd_start: wp.array2d(dtype=wp.int32),
    body_f: wp.array(dtype=wp.spatial_vector),
    joint_qd: wp.array(dtype=float),
):
    world, robot = wp.tid()
    body_f[pad_body[world, robot]] = wp.spatial_vector(pad_forces[world, robot], wp.vec3(0.0, 0.0, 0.0))
    # Free joints carry the COM's linear velocity in the world frame first (Newton's convention).
    start = root_qd_start[world, robot]
    kick = push_velocities[world, robot]
    for i in range(3):
        joint_qd[start + i] = joint_qd[start + i] + kick[i]


# ----------------------------------------------------------------------------------------------------
# actions and resets
# ----------------------------------------------------------------------------------------------------


@wp.kernel
def apply_locomotion_actions_kernel(
    actions: wp.array3d(dtype=float),
    arm_targets: wp.array3d(dtype=float),
    nominal_joint_positions: wp.array(dtype=float),
    action_scale: float,
    action_clip: float,
    joint_q_start: wp.array2d(dtype=wp.int32),
    leg_targets: wp.array3d(dtype=float),
    joint_target_q: wp.array(dtype=float),
):
    world, robot, joint = wp.tid()
    start = joint_q_start[world, robot]
    if joint < LEG_JOINTS:
        a = wp.clamp(finite_or_zero(actions[world, robot, joint]), -action_clip, action_clip)
        target = nominal_joint_positions[joint] + action_scale * a
        leg_targets[world, robot, joint] = target
        joint_target_q[start + joint] = target
    else:
        joint_target_q[start + joint] = arm_targets[world, robot, joint - LEG_JOINTS]


@wp.kernel
def update_last_actions_kernel(
    actions: wp.array3d(dtype=float),
    reset_mask: wp.array(dtype=wp.int32),
    last_actions: wp.array3d(dtype=float),
):
    world, robot, joint = wp.tid()
    a = finite_or_zero(actions[world, robot, joint])
    last_actions[world, robot, joint] = wp.where(reset_mask[world] != 0, 0.0, a)


@wp.kernel
def reset_robot_states_kernel(
    reset_mask: wp.array(dtype=wp.int32),
    nominal_joint_positions: wp.array(dtype=float),
    base_height: float,
    position_range: float,
    yaw_range: float,
    joint_position_noise: float,
    seed: int,
    step_counter: wp.array(dtype=wp.int32),
    root_q_start: wp.array2d(dtype=wp.int32),
    root_qd_start: wp.array2d(dtype=wp.int32),
    joint_q_start: wp.array2d(dtype=wp.int32),
    joint_qd_start: wp.array2d(dtype=wp.int32),
    joint_q: wp.array(dtype=float),
    joint_qd: wp.array(dtype=float),
):
    world, robot = wp.tid()
    if reset_mask[world] == 0:
        return
    state = stream_for(seed, step_counter[0], world * root_q_start.shape[1] + robot)
    x = wp.randf(state, -position_range, position_range)
    y = wp.randf(state, -position_range, position_range)
    yaw = wp.randf(state, -yaw_range, yaw_range)
    rotation = wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), yaw)
    q = root_q_start[world, robot]
    joint_q[q + 0] = x
    joint_q[q + 1] = y
    joint_q[q + 2] = base_height
    for i in range(4):
        joint_q[q + 3 + i] = rotation[i]
    qd = root_qd_start[world, robot]
    for i in range(6):
        joint_qd[qd + i] = 0.0
    start = joint_q_start[world, robot]
    dof = joint_qd_start[world, robot]
    for j in range(LEG_JOINTS + ARM_JOINTS):
        noise = wp.randf(state, -joint_position_noise, joint_position_noise)
        joint_q[start + j] = nominal_joint_positions[j] + wp.where(j < LEG_JOINTS, noise, 0.0)
        joint_qd[dof + j] = 0.0


@wp.kernel
def reset_foot_state_kernel(
    reset_mask: wp.array(dtype=wp.int32),
    air_time: wp.array3d(dtype=float),
    last_air_time: wp.array3d(dtype=float),
    first_contact: wp.array3d(dtype=wp.int32),
):
    world, robot, foot = wp.tid()
    if reset_mask[world] != 0:
        air_time[world, robot, foot] = 0.0
        last_air_time[world, robot, foot] = 0.0
        first_contact[world, robot, foot] = 0


@wp.kernel
def advance_step_counter_kernel(step_counter: wp.array(dtype=wp.int32)):
    step_counter[0] = step_counter[0] + 1


# ----------------------------------------------------------------------------------------------------
# launchers
# ----------------------------------------------------------------------------------------------------


def assemble_locomotion_observations(
    base_poses: wp.array,
    base_velocities: wp.array,
    joint_positions: wp.array,
    joint_velocities: wp.array,
    nominal_joint_positions: wp.array,
    commands: wp.array,
    last_actions: wp.array,
    foot_contact: wp.array,
    observations: wp.array,
    critic_observations: wp.array,
) -> None:
    """The 54-number actor observation and the 59-number critic observation (module docstring).

    Non-finite inputs are written as 0 so an exploding world never poisons the trainer.

    Args:
        base_poses: ``(world, robot)`` transform, base in the world [m, unit quaternion].
        base_velocities: ``(world, robot)`` spatial_vector (COM linear [m/s], angular [rad/s]), world frame.
        joint_positions: ``(world, robot, 18)`` float [rad], legs then arm.
        joint_velocities: ``(world, robot, 18)`` float [rad/s].
        nominal_joint_positions: ``(18,)`` float nominal pose [rad].
        commands: ``(world, robot)`` vec3 (v_x, v_y [m/s], w_z [rad/s]).
        last_actions: ``(world, robot, 12)`` float previous actions [-].
        foot_contact: ``(world, robot, 4)`` int32 contact flags.
        observations: ``(world, robot, 54)`` float output (before noise).
        critic_observations: ``(world, robot, 59)`` float output.
    """
    wp.launch(
        assemble_locomotion_observations_kernel,
        dim=base_poses.shape,
        inputs=[base_poses, base_velocities, joint_positions, joint_velocities, nominal_joint_positions, commands, last_actions, foot_contact],
        outputs=[observations, critic_observations],
        device=observations.device,
    )


def sample_velocity_commands(
    reset_mask: wp.array, episode_step: wp.array, parameters: wp.array, seed: int, step_counter: wp.array, commands: wp.array
) -> None:
    """Draws new commands for worlds that reset, and for every world each ``resample`` steps of its episode.

    A drawn command is ``U(±v_x) × U(±v_y) × U(±w_z)``, or zero with the standing probability.

    Args:
        reset_mask: ``(world,)`` int32, 1 where a world starts a new episode.
        episode_step: ``(world,)`` int32 steps since the episode started.
        parameters: ``(5,)`` float (:meth:`VelocityCommandConfig.parameters`), rewritable in place.
        seed: stream seed.
        step_counter: ``(1,)`` int32 device step counter.
        commands: ``(world, robot)`` vec3, updated where drawn.
    """
    wp.launch(
        sample_velocity_commands_kernel,
        dim=commands.shape,
        inputs=[reset_mask, episode_step, parameters, int(seed), step_counter],
        outputs=[commands],
        device=commands.device,
    )


def update_foot_contacts(
    body_q: wp.array,
    foot_body: wp.array,
    geometry: FootGeometry,
    dt: float,
    foot_contact: wp.array,
    air_time: wp.array,
    last_air_time: wp.array,
    first_contact: wp.array,
) -> None:
    """Foot contact on flat ground from the foot sphere's height, and air times (Isaac Lab's feet_air_time).

    Args:
        body_q: ``(body,)`` transform, Newton's flat body poses.
        foot_body: ``(world, robot, 4)`` int32 calf body of each foot.
        geometry: foot sphere placement and contact clearance.
        dt: control step [s].
        foot_contact: ``(world, robot, 4)`` int32 output, 1 in contact.
        air_time: ``(world, robot, 4)`` float, time [s] since lift-off (0 in contact), updated.
        last_air_time: ``(world, robot, 4)`` float, air time [s] of the last completed step, updated.
        first_contact: ``(world, robot, 4)`` int32 output, 1 at the step of a touch-down.
    """
    wp.launch(
        update_foot_contacts_kernel,
        dim=foot_body.shape,
        inputs=[body_q, foot_body, wp.vec3(*geometry.offset), float(geometry.radius), float(geometry.contact_height), float(dt)],
        outputs=[foot_contact, air_time, last_air_time, first_contact],
        device=foot_body.device,
    )


def estimate_leg_torques(
    leg_targets: wp.array,
    joint_positions: wp.array,
    joint_velocities: wp.array,
    stiffness: wp.array,
    damping: wp.array,
    effort_limit: wp.array,
    torques: wp.array,
) -> None:
    """PD torques of the leg joints, ``clip(Kp (q* − q) − Kd q̇, ±limit)`` [N·m].

    Args:
        leg_targets: ``(world, robot, 12)`` float targets [rad].
        joint_positions: ``(world, robot, 18)`` float [rad] (the first 12 are read).
        joint_velocities: ``(world, robot, 18)`` float [rad/s].
        stiffness: ``(12,)`` float [N·m/rad].
        damping: ``(12,)`` float [N·m·s/rad].
        effort_limit: ``(12,)`` float [N·m].
        torques: ``(world, robot, 12)`` float output.
    """
    wp.launch(
        estimate_leg_torques_kernel,
        dim=torques.shape,
        inputs=[leg_targets, joint_positions, joint_velocities, stiffness, damping, effort_limit],
        outputs=[torques],
        device=torques.device,
    )


def compute_locomotion_reward_terms(
    base_poses: wp.array,
    base_velocities: wp.array,
    commands: wp.array,
    joint_velocities: wp.array,
    previous_joint_velocities: wp.array,
    leg_torques: wp.array,
    actions: wp.array,
    last_actions: wp.array,
    last_air_time: wp.array,
    first_contact: wp.array,
    foot_contact: wp.array,
    joint_positions: wp.array,
    nominal_joint_positions: wp.array,
    weights: wp.array,
    config: LocomotionRewardConfig,
    dt: float,
    terms: wp.array,
    total: wp.array,
    lin_vel_error_sum: wp.array,
    ang_vel_error_sum: wp.array,
) -> None:
    """Every reward term (module docstring) and their sum; also accumulates the tracking errors.

    Args:
        base_poses: ``(world, robot)`` transform.
        base_velocities: ``(world, robot)`` spatial_vector, world frame.
        commands: ``(world, robot)`` vec3 velocity commands.
        joint_velocities: ``(world, robot, 18)`` float [rad/s] now.
        previous_joint_velocities: ``(world, robot, 18)`` float [rad/s] one control step earlier.
        leg_torques: ``(world, robot, 12)`` float [N·m].
        actions: ``(world, robot, 12)`` float this step's actions.
        last_actions: ``(world, robot, 12)`` float the previous step's actions.
        last_air_time: ``(world, robot, 4)`` float [s].
        first_contact: ``(world, robot, 4)`` int32.
        foot_contact: ``(world, robot, 4)`` int32, 1 where the foot touches the ground now.
        joint_positions: ``(world, robot, 18)`` float [rad] now (legs first, hip-thigh-calf per leg).
        nominal_joint_positions: ``(18,)`` float [rad] the stance the hip term measures from.
        weights: ``(term,)`` float (:meth:`LocomotionRewardConfig.weights`).
        config: the terms' parameters.
        dt: control step [s].
        terms: ``(world, robot, term)`` float output, weighted contributions ``weight · value · dt``.
        total: ``(world, robot)`` float output, their sum (clipped at 0 from below if the config says so).
        lin_vel_error_sum: ``(world, robot)`` float, ``+= (e_x² + e_y²) / 2`` [m²/s²].
        ang_vel_error_sum: ``(world, robot)`` float, ``+= e_wz²`` [rad²/s²].
    """
    wp.launch(
        compute_locomotion_reward_terms_kernel,
        dim=total.shape,
        inputs=[
            base_poses, base_velocities, commands, joint_velocities, previous_joint_velocities, leg_torques, actions,
            last_actions, last_air_time, first_contact, foot_contact, joint_positions, nominal_joint_positions, weights,
            float(config.tracking_sigma_squared),
            float(config.feet_air_time_threshold), float(config.feet_air_time_min_command), float(config.standing_max_command),
            float(config.base_height_target), float(dt), int(config.clip_total_at_zero),
        ],
        outputs=[terms, total, lin_vel_error_sum, ang_vel_error_sum],
        device=total.device,
    )


def compute_locomotion_terminations(
    base_poses: wp.array,
    trunk_offset: wp.transform,
    trunk_half_extents: tuple[float, float, float],
    unstable: wp.array,
    episode_step: wp.array,
    config: LocomotionTerminationConfig,
    dt: float,
    lin_vel_error_sum: wp.array,
    ang_vel_error_sum: wp.array,
    terminated: wp.array,
    truncated: wp.array,
    reset_mask: wp.array,
    solver_reset_mask: wp.array,
    fell: wp.array,
    episode_lin_vel_error: wp.array,
    episode_ang_vel_error: wp.array,
    episode_steps: wp.array,
) -> None:
    """Advances each world's episode clock and decides its end; writes episode statistics.

    Terminated: any robot's trunk box touches the ground (a corner below ``base_contact_height``), its base
    tilts beyond ``max_base_tilt`` or sinks below ``min_base_height``, or the world is unstable. Truncated:
    the episode reached ``episode_length`` without terminating. Ended worlds get their clock and error sums
    zeroed and are flagged in both reset masks.

    Args:
        base_poses: ``(world, robot)`` transform.
        trunk_offset: the trunk box's pose in the base frame.
        trunk_half_extents: half sizes [m] of the trunk box.
        unstable: ``(world,)`` int32, 1 for non-finite or exploding worlds.
        episode_step: ``(world,)`` int32, incremented (or zeroed at an end).
        config: thresholds.
        dt: control step [s].
        lin_vel_error_sum: ``(world, robot)`` float, zeroed at an end.
        ang_vel_error_sum: ``(world, robot)`` float, zeroed at an end.
        terminated: ``(world,)`` bool output.
        truncated: ``(world,)`` bool output.
        reset_mask: ``(world,)`` int32 output, 1 where the world resets.
        solver_reset_mask: ``(world + 1,)`` bool; the first ``world`` entries are written (Newton's
            ``solver.reset`` mask; the last, global entry is left as it is).
        fell: ``(world,)`` float output, 1 where the episode terminated.
        episode_lin_vel_error: ``(world,)`` float output, RMS over x, y and the episode's steps [m/s].
        episode_ang_vel_error: ``(world,)`` float output, RMS yaw-rate error [rad/s].
        episode_steps: ``(world,)`` float output, steps of the episode so far.
    """
    max_steps = max(int(round(config.episode_length / dt)), 1)
    wp.launch(
        compute_locomotion_terminations_kernel,
        dim=terminated.shape[0],
        inputs=[
            base_poses, trunk_offset, wp.vec3(*trunk_half_extents), unstable, episode_step, max_steps,
            float(config.base_contact_height), float(config.max_base_tilt), float(config.min_base_height),
            lin_vel_error_sum, ang_vel_error_sum,
        ],
        outputs=[terminated, truncated, reset_mask, solver_reset_mask, fell, episode_lin_vel_error, episode_ang_vel_error, episode_steps],
        device=terminated.device,
    )


def update_arm_disturbance(
    reset_mask: wp.array,
    arm_nominal: wp.array,
    arm_lower: wp.array,
    arm_upper: wp.array,
    config: ArmDisturbanceConfig,
    dt: float,
    seed: int,
    step_counter: wp.array,
    arm_goals: wp.array,
    arm_targets: wp.array,
    advance_others: bool = True,
) -> None:
    """Slowly moving random arm targets: goals drawn now and then, targets moving to them at ``max_speed``.

    At a reset the target restarts at the nominal pose and a new goal is drawn. With ``advance_others``
    False only resetting worlds are touched (a host-side masked reset between steps).

    Args:
        reset_mask: ``(world,)`` int32.
        arm_nominal: ``(6,)`` float nominal (folded) arm pose [rad].
        arm_lower: ``(6,)`` float lower joint limits [rad].
        arm_upper: ``(6,)`` float upper joint limits [rad].
        config: ranges and rates.
        dt: control step [s].
        seed: stream seed.
        step_counter: ``(1,)`` int32 device step counter.
        arm_goals: ``(world, robot, 6)`` float goals [rad], updated.
        arm_targets: ``(world, robot, 6)`` float PD targets [rad], updated.
        advance_others: also advance the worlds that do not reset.
    """
    wp.launch(
        update_arm_disturbance_kernel,
        dim=arm_goals.shape[:2],
        inputs=[
            reset_mask, arm_nominal, arm_lower, arm_upper, float(config.range_fraction), float(config.max_speed * dt),
            float(min(dt / config.hold_time, 1.0)), float(config.folded_probability), int(advance_others), int(seed), step_counter,
        ],
        outputs=[arm_goals, arm_targets],
        device=arm_goals.device,
    )


def update_pushes(
    reset_mask: wp.array,
    config: PushConfig,
    dt: float,
    seed: int,
    step_counter: wp.array,
    pad_forces: wp.array,
    push_velocities: wp.array,
    advance_others: bool = True,
) -> None:
    """Draws the held pad force (now and then) and this step's base velocity kick (rarely).

    With ``advance_others`` False only resetting worlds are touched.

    Args:
        reset_mask: ``(world,)`` int32; resetting worlds get no force and no kick.
        config: magnitudes and rates.
        dt: control step [s].
        seed: stream seed.
        step_counter: ``(1,)`` int32 device step counter.
        pad_forces: ``(world, robot)`` vec3 force on the pad link [N, world frame], updated.
        push_velocities: ``(world, robot)`` vec3 output, planar kick of the base this step [m/s, world].
        advance_others: also draw for the worlds that do not reset.
    """
    wp.launch(
        update_pushes_kernel,
        dim=pad_forces.shape,
        inputs=[
            reset_mask, float(config.pad_force), float(config.pad_force_probability),
            float(min(dt / config.pad_force_hold_time, 1.0)), float(config.push_velocity),
            float(min(dt / config.push_interval, 1.0)), int(advance_others), int(seed), step_counter,
        ],
        outputs=[pad_forces, push_velocities],
        device=pad_forces.device,
    )


def update_pinch_load(
    reset_mask: wp.array,
    arm_nominal: wp.array,
    arm_lower: wp.array,
    arm_upper: wp.array,
    pose: wp.array,
    config: PinchLoadConfig,
    arm_config: ArmDisturbanceConfig,
    dt: float,
    seed: int,
    step_counter: wp.array,
    loaded: wp.array,
    goals: wp.array,
    load: wp.array,
    scale: wp.array,
    targets: wp.array,
    arm_targets: wp.array,
    advance_others: bool = True,
) -> None:
    """Draws at each reset which robots carry a steady pinch load, and moves their arms to the pinch pose.

    Runs after :func:`update_arm_disturbance` and overrides its targets for the loaded robots: their targets
    move to the episode's pinch goal at the arm's ``max_speed``, and the load's scale rises by ``dt / ramp_time``
    per step once the target is within ``arrival_tolerance`` of the goal.

    Args:
        reset_mask: ``(world,)`` int32.
        arm_nominal: ``(6,)`` float folded arm pose [rad] (a loaded arm restarts there).
        arm_lower: ``(6,)`` float lower joint limits [rad].
        arm_upper: ``(6,)`` float upper joint limits [rad].
        pose: ``(6,)`` float ``config.arm_pose`` on the device [rad].
        config: the load.
        arm_config: the random arm motion (its ``max_speed``).
        dt: control step [s].
        seed: stream seed.
        step_counter: ``(1,)`` int32 device step counter.
        loaded: ``(world, robot)`` int32, 1 where this episode carries the load, updated.
        goals: ``(world, robot, 6)`` float pinch goals [rad], updated.
        load: ``(world, robot)`` vec3 full load in the heading frame [N] (x forward, z up), updated.
        scale: ``(world, robot)`` float share of the load applied now [-], updated.
        targets: ``(world, robot, 6)`` float loaded arms' own targets [rad], updated.
        arm_targets: ``(world, robot, 6)`` float arm PD targets [rad], overwritten with ``targets`` for loaded robots.
        advance_others: also advance the worlds that do not reset.
    """
    wp.launch(
        update_pinch_load_kernel,
        dim=loaded.shape,
        inputs=[
            reset_mask, arm_nominal, arm_lower, arm_upper, pose, float(config.probability), float(config.arm_pose_spread),
            wp.vec2(*config.back), wp.vec2(*config.down), float(config.side), float(arm_config.max_speed * dt),
            float(min(dt / config.ramp_time, 1.0)), float(config.arrival_tolerance), int(advance_others), int(seed), step_counter,
        ],
        outputs=[loaded, goals, load, scale, targets, arm_targets],
        device=loaded.device,
    )


def compose_pad_forces(pad_forces: wp.array, load: wp.array, scale: wp.array, base_poses: wp.array, applied: wp.array) -> None:
    """``applied = pad_forces + scale · R_yaw(base) · load``: the random pad force plus the pinch load, world frame [N].

    Args:
        pad_forces: ``(world, robot)`` vec3 random pad force [N, world frame].
        load: ``(world, robot)`` vec3 pinch load in the base's heading frame [N].
        scale: ``(world, robot)`` float share of the load applied [-].
        base_poses: ``(world, robot)`` transform base poses (their yaw turns the load).
        applied: ``(world, robot)`` vec3 output [N, world frame].
    """
    wp.launch(compose_pad_forces_kernel, dim=applied.shape, inputs=[pad_forces, load, scale, base_poses], outputs=[applied], device=applied.device)


def apply_pushes(
    pad_forces: wp.array, push_velocities: wp.array, pad_body: wp.array, root_qd_start: wp.array, body_f: wp.array, joint_qd: wp.array
) -> None:
    """Writes the pad forces into Newton's ``body_f`` and adds the kicks to the bases' free-joint velocity.

    Args:
        pad_forces: ``(world, robot)`` vec3 [N, world frame].
        push_velocities: ``(world, robot)`` vec3 [m/s, world frame].
        pad_body: ``(world, robot)`` int32 body carrying the pad.
        root_qd_start: ``(world, robot)`` int32 first free-joint velocity index of each base.
        body_f: ``(body,)`` spatial_vector external wrenches (force, torque) at the COM, world frame.
        joint_qd: ``(dof,)`` float Newton joint velocities, updated.
    """
    wp.launch(
        apply_pushes_kernel,
        dim=pad_forces.shape,
        inputs=[pad_forces, push_velocities, pad_body, root_qd_start],
        outputs=[body_f, joint_qd],
        device=pad_forces.device,
    )


def apply_locomotion_actions(
    actions: wp.array,
    arm_targets: wp.array,
    nominal_joint_positions: wp.array,
    action_scale: float,
    action_clip: float,
    joint_q_start: wp.array,
    leg_targets: wp.array,
    joint_target_q: wp.array,
) -> None:
    """PD targets: legs ``q_nominal + scale · clip(a)``, arm from the disturbance; written into Newton's control.

    Args:
        actions: ``(world, robot, 12)`` float policy actions [-] (non-finite entries count as 0).
        arm_targets: ``(world, robot, 6)`` float arm targets [rad].
        nominal_joint_positions: ``(18,)`` float [rad].
        action_scale: [rad per action unit] (0.25).
        action_clip: actions are clipped to ``±action_clip`` first.
        joint_q_start: ``(world, robot)`` int32 index of each robot's first joint coordinate (18 contiguous).
        leg_targets: ``(world, robot, 12)`` float output [rad].
        joint_target_q: ``(coordinate,)`` float Newton ``Control.joint_target_q``, updated.
    """
    world_count, robot_count = actions.shape[0], actions.shape[1]
    wp.launch(
        apply_locomotion_actions_kernel,
        dim=(world_count, robot_count, 18),
        inputs=[actions, arm_targets, nominal_joint_positions, float(action_scale), float(action_clip), joint_q_start],
        outputs=[leg_targets, joint_target_q],
        device=actions.device,
    )


def update_last_actions(actions: wp.array, reset_mask: wp.array, last_actions: wp.array) -> None:
    """``last_actions = actions``, or 0 for worlds that reset.

    Args:
        actions: ``(world, robot, 12)`` float.
        reset_mask: ``(world,)`` int32.
        last_actions: ``(world, robot, 12)`` float output.
    """
    wp.launch(update_last_actions_kernel, dim=actions.shape, inputs=[actions, reset_mask], outputs=[last_actions], device=actions.device)


def reset_robot_states(
    reset_mask: wp.array,
    nominal_joint_positions: wp.array,
    base_height: float,
    position_range: float,
    yaw_range: float,
    joint_position_noise: float,
    seed: int,
    step_counter: wp.array,
    root_q_start: wp.array,
    root_qd_start: wp.array,
    joint_q_start: wp.array,
    joint_qd_start: wp.array,
    joint_q: wp.array,
    joint_qd: wp.array,
) -> None:
    """New initial states for the robots of resetting worlds (others untouched).

    Base at ``(U(±r), U(±r), base_height)`` with yaw ``U(±yaw_range)``, at rest; legs at nominal plus
    ``U(±joint_position_noise)``, arm at nominal; all joint velocities 0.

    Args:
        reset_mask: ``(world,)`` int32.
        nominal_joint_positions: ``(18,)`` float [rad].
        base_height: [m].
        position_range: half-range [m] of x and y.
        yaw_range: half-range [rad] of the yaw.
        joint_position_noise: half-range [rad] on each leg joint.
        seed: stream seed.
        step_counter: ``(1,)`` int32 device step counter.
        root_q_start: ``(world, robot)`` int32 first free-joint coordinate (position, quaternion xyzw).
        root_qd_start: ``(world, robot)`` int32 first free-joint velocity.
        joint_q_start: ``(world, robot)`` int32 first of the 18 joint coordinates.
        joint_qd_start: ``(world, robot)`` int32 first of the 18 joint velocities.
        joint_q: ``(coordinate,)`` float Newton joint coordinates, updated.
        joint_qd: ``(dof,)`` float Newton joint velocities, updated.
    """
    wp.launch(
        reset_robot_states_kernel,
        dim=root_q_start.shape,
        inputs=[
            reset_mask, nominal_joint_positions, float(base_height), float(position_range), float(yaw_range),
            float(joint_position_noise), int(seed), step_counter, root_q_start, root_qd_start, joint_q_start, joint_qd_start,
        ],
        outputs=[joint_q, joint_qd],
        device=joint_q.device,
    )


def reset_foot_state(reset_mask: wp.array, air_time: wp.array, last_air_time: wp.array, first_contact: wp.array) -> None:
    """Zeroes the air-time state of resetting worlds.

    Args:
        reset_mask: ``(world,)`` int32.
        air_time: ``(world, robot, 4)`` float.
        last_air_time: ``(world, robot, 4)`` float.
        first_contact: ``(world, robot, 4)`` int32.
    """
    wp.launch(reset_foot_state_kernel, dim=air_time.shape, inputs=[reset_mask], outputs=[air_time, last_air_time, first_contact], device=air_time.device)


def advance_step_counter(step_counter: wp.array) -> None:
    """``step_counter[0] += 1`` on the device (the random streams' step index).

    Args:
        step_counter: ``(1,)`` int32.
    """
    wp.launch(advance_step_counter_kernel, dim=1, inputs=[step_counter], device=step_counter.device)
