"""Locomotion rewards and episode ends: foot contacts and air times, the reward
terms (:data:`TERM_NAMES`, Isaac Lab ``Isaac-Velocity-Flat-Unitree-Go2-v0``) and the terminations.

Each term holds the signed, unweighted value; ``terms[world, robot, k] = weight_k · value_k · dt`` (Isaac Lab's reward
manager scales by the step ``dt``) and ``reward = Σ_k terms``. Non-finite values (an exploding world) are written as 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from decplm.kernels.frames import projected_gravity
from decplm.kernels.locomotion_layout import FEET, LEG_JOINTS, finite_or_zero

# Nothing differentiates through these kernels: no adjoint code to generate and compile (a cold start compiles
# every module of the step).
wp.set_module_options({"enable_backward": False})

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

# Buffer indices, as Warp constants so the kernels can use them.
TERM_TRACK_LIN_VEL = wp.constant(TERM_NAMES.index("track_lin_vel_xy"))
TERM_TRACK_ANG_VEL = wp.constant(TERM_NAMES.index("track_ang_vel_z"))
TERM_LIN_VEL_Z = wp.constant(TERM_NAMES.index("lin_vel_z"))
TERM_ANG_VEL_XY = wp.constant(TERM_NAMES.index("ang_vel_xy"))
TERM_JOINT_TORQUES = wp.constant(TERM_NAMES.index("joint_torques"))
TERM_JOINT_ACCELERATIONS = wp.constant(TERM_NAMES.index("joint_accelerations"))
TERM_ACTION_RATE = wp.constant(TERM_NAMES.index("action_rate"))
TERM_FEET_AIR_TIME = wp.constant(TERM_NAMES.index("feet_air_time"))
TERM_FLAT_ORIENTATION = wp.constant(TERM_NAMES.index("flat_orientation"))
TERM_BASE_HEIGHT = wp.constant(TERM_NAMES.index("base_height"))
TERM_HIP_DEVIATION = wp.constant(TERM_NAMES.index("hip_deviation"))
TERM_STANDING_FEET_UP = wp.constant(TERM_NAMES.index("standing_feet_up"))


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
    flat recipe (legged_gym has the term at weight 0): without it a policy trained with the other defaults walks
    crouched, its base at 0.13-0.19 m instead of ~0.29 m within a second of the start, which lowers the arm by as
    much and breaks the high level's contact geometry (evidence: git show 54c4be5:docs/results/loco_cpu_probe.md).
    At 50, a 15 cm crouch costs half the tracking reward."""
    hip_deviation: float = 1.0
    """``−Σ_legs (q_hip − q_hip,nominal)²`` [rad²] over the four abduction joints. Not in Isaac Lab's Go2 flat recipe
    (unitree_rl_gym's humanoids have it as ``hip_pos``): without it a policy trained through the four stages
    stands with its front feet splayed out and its rear feet tucked in, every hip 0.33 rad from nominal on
    average, so the front feet reach 0.25 m to the side of the base and touch the neighbours' feet at the 0.5 m
    spacing of the 10-robot team (robot-robot contacts in every episode of the reference sweep). At 1, that stance
    costs 0.44 a second, a fifth of what the two tracking terms pay at best."""
    standing_feet_up: float = 0.0
    """``−Σ_feet (1 − contact)`` [-], only while the command is to stand (``‖v_cmd,xy‖`` and ``|w_cmd|`` at most
    ``standing_max_command``). Not in Isaac Lab's Go2 recipe (legged_gym's ``stand_still`` penalizes the joints'
    offsets instead, which a robot leaning against a load must have). Off by default: the shipped low levels were
    trained without it, and at weight 0.5 on a low level fine-tuned under a pinch's steady load it does not stop
    the stepping, which goes on in 52 % of the IK reference's held steps while the team stands: the reference's
    base hold commands 0.15 m/s there, over ``standing_max_command``, so the term never applies
    (evidence: git show 54c4be5:docs/results/loco_pinch_load.md)."""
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


@wp.func
def store_term(terms: wp.array3d(dtype=float), world: int, robot: int, k: int, weights: wp.array(dtype=float), value: float, dt: float) -> float:
    """Writes ``weight_k · value · dt`` (0 if not finite) as term ``k`` and returns it."""
    term = finite_or_zero(weights[k] * value * dt)
    terms[world, robot, k] = term
    return term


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

