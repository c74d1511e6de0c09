"""Per-world episode resets of the pinch-lift-move scene, written straight into Newton's flat state arrays.

Only worlds whose ``reset_mask`` is 1 are touched, so a reset never disturbs another world. A world's new
episode draws a contact set from a bank (training samples many on a box; an authored scene has one), places
the payload at rest and every robot at its standoff pose (with a small random offset), legs at the nominal
stance and the arm at its ready pose.
"""

from __future__ import annotations

import warp as wp

# Nothing differentiates through these kernels: no adjoint code to generate and compile (a cold start compiles
# every module of the step).
wp.set_module_options({"enable_backward": False})


@wp.func
def write_transform(q: wp.array(dtype=float), start: int, pose: wp.transform):
    p = wp.transform_get_translation(pose)
    r = wp.transform_get_rotation(pose)
    q[start + 0] = p[0]
    q[start + 1] = p[1]
    q[start + 2] = p[2]
    q[start + 3] = r[0]
    q[start + 4] = r[1]
    q[start + 5] = r[2]
    q[start + 6] = r[3]


@wp.kernel
def select_contact_sets_kernel(
    reset_mask: wp.array(dtype=wp.int32),
    seed: int,
    step_counter: wp.array(dtype=wp.int32),
    bank_payload_T_contact_frame: wp.array2d(dtype=wp.transform),
    bank_contact_frame_T_base: wp.array2d(dtype=wp.transform),
    bank_arm_contact_pose: wp.array3d(dtype=float),
    bank_arm_ready_pose: wp.array3d(dtype=float),
    bank_arm_squeeze_pose: wp.array3d(dtype=float),
    bank_arm_lift_pose: wp.array3d(dtype=float),
    bank_squeeze_share: wp.array2d(dtype=float),
    payload_T_contact_frame: wp.array2d(dtype=wp.transform),
    contact_frame_T_base: wp.array2d(dtype=wp.transform),
    arm_contact_pose: wp.array3d(dtype=float),
    arm_ready_pose: wp.array3d(dtype=float),
    arm_squeeze_pose: wp.array3d(dtype=float),
    arm_lift_pose: wp.array3d(dtype=float),
    squeeze_share: wp.array2d(dtype=float),
):
    world = wp.tid()
    if reset_mask[world] == 0:
        return
    bank_size = bank_payload_T_contact_frame.shape[0]
    state = wp.rand_init(seed, step_counter[0] * 7919 + world * 31 + 17)
    choice = wp.min(int(wp.randf(state) * float(bank_size)), bank_size - 1)
    for robot in range(payload_T_contact_frame.shape[1]):
        payload_T_contact_frame[world, robot] = bank_payload_T_contact_frame[choice, robot]
        contact_frame_T_base[world, robot] = bank_contact_frame_T_base[choice, robot]
        squeeze_share[world, robot] = bank_squeeze_share[choice, robot]
        for j in range(6):
            arm_contact_pose[world, robot, j] = bank_arm_contact_pose[choice, robot, j]
            arm_ready_pose[world, robot, j] = bank_arm_ready_pose[choice, robot, j]
            arm_squeeze_pose[world, robot, j] = bank_arm_squeeze_pose[choice, robot, j]
            arm_lift_pose[world, robot, j] = bank_arm_lift_pose[choice, robot, j]


@wp.func
def start_pose(payload_pose: wp.transform, payload_T_contact_frame: wp.transform, contact_frame_T_base: wp.transform,
               offset: wp.vec3) -> wp.transform:
    """A robot's start: its standoff pose moved by ``offset`` (dx, dy in the base's heading frame [m], dyaw [rad])."""
    shift = wp.transform(wp.vec3(offset[0], offset[1], 0.0), wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), offset[2]))
    return payload_pose * payload_T_contact_frame * contact_frame_T_base * shift


@wp.func
def leg_gap(a: wp.transform, b: wp.transform, leg_points: wp.array(dtype=wp.vec3)) -> float:
    """Least horizontal distance [m] between two robots' leg points (base frame) at base poses ``a`` and ``b``."""
    gap = float(1.0e9)
    for i in range(leg_points.shape[0]):
        pa = wp.transform_point(a, leg_points[i])
        for j in range(leg_points.shape[0]):
            pb = wp.transform_point(b, leg_points[j])
            gap = wp.min(gap, wp.length(wp.vec2(pa[0] - pb[0], pa[1] - pb[1])))
    return gap


@wp.kernel
def clear_crowded_start_offsets_kernel(
    reset_mask: wp.array(dtype=wp.int32),
    payload_rest_pose: wp.transform,
    payload_T_contact_frame: wp.array2d(dtype=wp.transform),
    contact_frame_T_base: wp.array2d(dtype=wp.transform),
    leg_points: wp.array(dtype=wp.vec3),
    clearance: float,
    initial_pose_offset: wp.array2d(dtype=wp.vec3),
):
    """Zero the start offsets of every pair of robots they would bring closer than ``clearance`` (or than the pair's
    nominal gap, where that is smaller), measured between their ``leg_points`` (feet and knees, base frame); passes
    repeat until no pair is crowded, since a robot put back may crowd another."""
    world = wp.tid()
    if reset_mask[world] == 0:
        return
    robots = payload_T_contact_frame.shape[1]
    zero = wp.vec3(0.0, 0.0, 0.0)
    for _ in range(robots):
        changed = int(0)
        for a in range(robots):
            for b in range(a + 1, robots):
                offset_a = initial_pose_offset[world, a]
                offset_b = initial_pose_offset[world, b]
                if wp.length(offset_a) == 0.0 and wp.length(offset_b) == 0.0:
                    continue
                pl_a, cf_a = payload_T_contact_frame[world, a], contact_frame_T_base[world, a]
                pl_b, cf_b = payload_T_contact_frame[world, b], contact_frame_T_base[world, b]
                nominal = leg_gap(start_pose(payload_rest_pose, pl_a, cf_a, zero), start_pose(payload_rest_pose, pl_b, cf_b, zero), leg_points)
                moved = leg_gap(start_pose(payload_rest_pose, pl_a, cf_a, offset_a), start_pose(payload_rest_pose, pl_b, cf_b, offset_b), leg_points)
                if moved < wp.min(clearance, nominal):
                    initial_pose_offset[world, a] = zero
                    initial_pose_offset[world, b] = zero
                    changed = 1
        if changed == 0:
            break


@wp.kernel
def reset_world_states_kernel(
    reset_mask: wp.array(dtype=wp.int32),
    payload_rest_pose: wp.transform,
    payload_T_contact_frame: wp.array2d(dtype=wp.transform),
    contact_frame_T_base: wp.array2d(dtype=wp.transform),
    initial_pose_offset: wp.array2d(dtype=wp.vec3),
    nominal_legs: wp.array(dtype=float),
    arm_ready_pose: wp.array3d(dtype=float),
    root_q_start: wp.array2d(dtype=wp.int32),
    joint_q_start: wp.array2d(dtype=wp.int32),
    root_qd_start: wp.array2d(dtype=wp.int32),
    joint_qd_start: wp.array2d(dtype=wp.int32),
    payload_q_start: wp.array(dtype=wp.int32),
    payload_qd_start: wp.array(dtype=wp.int32),
    joint_q: wp.array(dtype=float),
    joint_qd: wp.array(dtype=float),
):
    world = wp.tid()
    if reset_mask[world] == 0:
        return
    write_transform(joint_q, payload_q_start[world], payload_rest_pose)
    for k in range(6):
        joint_qd[payload_qd_start[world] + k] = 0.0
    for robot in range(root_q_start.shape[1]):
        start = start_pose(payload_rest_pose, payload_T_contact_frame[world, robot], contact_frame_T_base[world, robot],
                           initial_pose_offset[world, robot])
        write_transform(joint_q, root_q_start[world, robot], start)
        for k in range(6):
            joint_qd[root_qd_start[world, robot] + k] = 0.0
        for j in range(12):
            joint_q[joint_q_start[world, robot] + j] = nominal_legs[j]
        for j in range(6):
            joint_q[joint_q_start[world, robot] + 12 + j] = arm_ready_pose[world, robot, j]
        for j in range(18):
            joint_qd[joint_qd_start[world, robot] + j] = 0.0


@wp.kernel
def reset_episode_buffers_kernel(
    reset_mask: wp.array(dtype=wp.int32),
    episode_time: wp.array(dtype=float),
    episode_step: wp.array(dtype=wp.int32),
    previous_actions: wp.array3d(dtype=float),
    previous_joint_velocities: wp.array3d(dtype=float),
):
    world = wp.tid()
    if reset_mask[world] == 0:
        return
    episode_time[world] = 0.0
    episode_step[world] = 0
    for robot in range(previous_actions.shape[1]):
        for k in range(previous_actions.shape[2]):
            previous_actions[world, robot, k] = 0.0
        for k in range(previous_joint_velocities.shape[2]):
            previous_joint_velocities[world, robot, k] = 0.0


@wp.kernel
def mask_from_flags_kernel(
    terminated: wp.array(dtype=wp.int32),
    truncated: wp.array(dtype=wp.int32),
    unstable: wp.array(dtype=wp.int32),
    forced: wp.array(dtype=wp.int32),
    reset_mask: wp.array(dtype=wp.int32),
    solver_mask: wp.array(dtype=wp.bool),
    unstable_count: wp.array(dtype=wp.int32),
):
    world = wp.tid()
    done = terminated[world] != 0 or truncated[world] != 0 or unstable[world] != 0 or forced[world] != 0
    reset_mask[world] = wp.where(done, 1, 0)
    solver_mask[world] = done
    if unstable[world] != 0:
        wp.atomic_add(unstable_count, 0, 1)


@wp.kernel
def advance_clock_kernel(
    dt: float, episode_time: wp.array(dtype=float), episode_step: wp.array(dtype=wp.int32), step_counter: wp.array(dtype=wp.int32)
):
    world = wp.tid()
    episode_time[world] = episode_time[world] + dt
    episode_step[world] = episode_step[world] + 1
    if world == 0:
        step_counter[0] = step_counter[0] + 1


__all__ = [
    "advance_clock_kernel",
    "mask_from_flags_kernel",
    "reset_episode_buffers_kernel",
    "reset_world_states_kernel",
    "select_contact_sets_kernel",
]
