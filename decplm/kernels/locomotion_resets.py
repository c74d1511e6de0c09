"""Locomotion actions and resets: leg targets from the policy's actions, the last-action buffer, per-world
resets of the robots' state and feet, and the device step counter."""

from __future__ import annotations

import warp as wp

from decplm.kernels.locomotion_layout import ARM_JOINTS, LEG_JOINTS, finite_or_zero
from decplm.kernels.rng import stream_for

# Nothing differentiates through these kernels: no adjoint code to generate and compile (a cold start compiles
# every module of the step).
wp.set_module_options({"enable_backward": False})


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

