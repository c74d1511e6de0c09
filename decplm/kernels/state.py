"""Gathers from Newton's flat state arrays into ``(world, robot, ...)`` arrays, and back.

Newton stores one ``body_q`` transform and one ``body_qd`` spatial vector per body, flat over all worlds;
``body_qd`` is ``(linear velocity of the COM in world, angular velocity in world)``. An int32 index array
shaped ``(world, robot)`` (or ``(world,)`` for one body per world, e.g. the payload) names the body of
each slot; the scene builder fills it once.
"""

from __future__ import annotations

import warp as wp

# Nothing differentiates through these kernels: no adjoint code to generate and compile (a cold start compiles
# every module of the step).
wp.set_module_options({"enable_backward": False})


@wp.kernel
def gather_body_poses_kernel(
    body_q: wp.array(dtype=wp.transform),
    body_index: wp.array2d(dtype=wp.int32),
    poses: wp.array2d(dtype=wp.transform),
):
    world, robot = wp.tid()
    poses[world, robot] = body_q[body_index[world, robot]]


@wp.kernel
def gather_offset_poses_kernel(
    body_q: wp.array(dtype=wp.transform),
    body_index: wp.array2d(dtype=wp.int32),
    local_offset: wp.transform,
    poses: wp.array2d(dtype=wp.transform),
):
    world, robot = wp.tid()
    poses[world, robot] = wp.transform_multiply(body_q[body_index[world, robot]], local_offset)


@wp.kernel
def gather_body_velocities_kernel(
    body_qd: wp.array(dtype=wp.spatial_vector),
    body_index: wp.array2d(dtype=wp.int32),
    velocities: wp.array2d(dtype=wp.spatial_vector),
):
    world, robot = wp.tid()
    velocities[world, robot] = body_qd[body_index[world, robot]]


@wp.kernel
def gather_world_body_poses_kernel(
    body_q: wp.array(dtype=wp.transform),
    body_index: wp.array(dtype=wp.int32),
    poses: wp.array(dtype=wp.transform),
):
    world = wp.tid()
    poses[world] = body_q[body_index[world]]


@wp.kernel
def gather_world_body_velocities_kernel(
    body_qd: wp.array(dtype=wp.spatial_vector),
    body_index: wp.array(dtype=wp.int32),
    velocities: wp.array(dtype=wp.spatial_vector),
):
    world = wp.tid()
    velocities[world] = body_qd[body_index[world]]


@wp.kernel
def gather_joint_values_kernel(
    flat_values: wp.array(dtype=float),
    joint_start: wp.array2d(dtype=wp.int32),
    values: wp.array3d(dtype=float),
):
    world, robot, joint = wp.tid()
    values[world, robot, joint] = flat_values[joint_start[world, robot] + joint]


@wp.kernel
def scatter_joint_values_kernel(
    values: wp.array3d(dtype=float),
    joint_start: wp.array2d(dtype=wp.int32),
    flat_values: wp.array(dtype=float),
):
    world, robot, joint = wp.tid()
    flat_values[joint_start[world, robot] + joint] = values[world, robot, joint]


@wp.kernel
def gather_team_state_kernel(
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    joint_q: wp.array(dtype=float),
    joint_qd: wp.array(dtype=float),
    base_index: wp.array2d(dtype=wp.int32),
    pad_index: wp.array2d(dtype=wp.int32),
    payload_index: wp.array(dtype=wp.int32),
    joint_q_start: wp.array2d(dtype=wp.int32),
    joint_qd_start: wp.array2d(dtype=wp.int32),
    pad_offset: wp.transform,
    base_poses: wp.array2d(dtype=wp.transform),
    base_velocities: wp.array2d(dtype=wp.spatial_vector),
    pad_poses: wp.array2d(dtype=wp.transform),
    payload_poses: wp.array(dtype=wp.transform),
    payload_velocities: wp.array(dtype=wp.spatial_vector),
    joint_positions: wp.array3d(dtype=float),
    joint_velocities: wp.array3d(dtype=float),
):
    world, robot = wp.tid()
    base = base_index[world, robot]
    base_poses[world, robot] = body_q[base]
    base_velocities[world, robot] = body_qd[base]
    pad_poses[world, robot] = wp.transform_multiply(body_q[pad_index[world, robot]], pad_offset)
    q0 = joint_q_start[world, robot]
    qd0 = joint_qd_start[world, robot]
    for j in range(joint_positions.shape[2]):
        joint_positions[world, robot, j] = joint_q[q0 + j]
        joint_velocities[world, robot, j] = joint_qd[qd0 + j]
    if robot == 0:
        payload = payload_index[world]
        payload_poses[world] = body_q[payload]
        payload_velocities[world] = body_qd[payload]


def gather_body_poses(body_q: wp.array, body_index: wp.array, poses: wp.array) -> None:
    """Per-slot body poses.

    Args:
        body_q: ``(body,)`` transform, Newton's flat body poses [m, unit quaternion].
        body_index: ``(world, robot)`` int32 body index of each slot.
        poses: ``(world, robot)`` transform output.
    """
    wp.launch(gather_body_poses_kernel, dim=poses.shape, inputs=[body_q, body_index], outputs=[poses], device=poses.device)


def gather_offset_poses(body_q: wp.array, body_index: wp.array, local_offset: wp.transform, poses: wp.array) -> None:
    """Per-slot ``body pose ∘ local_offset`` (the pad frame sits at a fixed offset on the last arm link).

    Args:
        body_q: ``(body,)`` transform, Newton's flat body poses [m, unit quaternion].
        body_index: ``(world, robot)`` int32 body index of each slot.
        local_offset: the frame in the body's frame [m, unit quaternion].
        poses: ``(world, robot)`` transform output.
    """
    wp.launch(
        gather_offset_poses_kernel, dim=poses.shape, inputs=[body_q, body_index, local_offset], outputs=[poses], device=poses.device
    )


def gather_body_velocities(body_qd: wp.array, body_index: wp.array, velocities: wp.array) -> None:
    """Per-slot body velocities.

    Args:
        body_qd: ``(body,)`` spatial_vector (COM linear [m/s], angular [rad/s]), world frame.
        body_index: ``(world, robot)`` int32 body index of each slot.
        velocities: ``(world, robot)`` spatial_vector output, same convention.
    """
    wp.launch(
        gather_body_velocities_kernel, dim=velocities.shape, inputs=[body_qd, body_index], outputs=[velocities], device=velocities.device
    )


def gather_world_body_poses(body_q: wp.array, body_index: wp.array, poses: wp.array) -> None:
    """One body pose per world (e.g. the payload).

    Args:
        body_q: ``(body,)`` transform, Newton's flat body poses [m, unit quaternion].
        body_index: ``(world,)`` int32 body index per world.
        poses: ``(world,)`` transform output.
    """
    wp.launch(gather_world_body_poses_kernel, dim=poses.shape[0], inputs=[body_q, body_index], outputs=[poses], device=poses.device)


def gather_world_body_velocities(body_qd: wp.array, body_index: wp.array, velocities: wp.array) -> None:
    """One body velocity per world (e.g. the payload).

    Args:
        body_qd: ``(body,)`` spatial_vector (COM linear [m/s], angular [rad/s]), world frame.
        body_index: ``(world,)`` int32 body index per world.
        velocities: ``(world,)`` spatial_vector output.
    """
    wp.launch(
        gather_world_body_velocities_kernel, dim=velocities.shape[0], inputs=[body_qd, body_index], outputs=[velocities], device=velocities.device
    )


def gather_joint_values(flat_values: wp.array, joint_start: wp.array, values: wp.array) -> None:
    """Per-robot joint values (``joint_q``, ``joint_qd``, torques) out of a flat array.

    Args:
        flat_values: ``(coordinate,)`` float, flat over all worlds [rad, rad/s or N·m].
        joint_start: ``(world, robot)`` int32 index of each robot's first joint coordinate; its 18
            coordinates are contiguous in the per-robot joint order (docs/conventions.md).
        values: ``(world, robot, joint)`` float output.
    """
    wp.launch(gather_joint_values_kernel, dim=values.shape, inputs=[flat_values, joint_start], outputs=[values], device=values.device)


def scatter_joint_values(values: wp.array, joint_start: wp.array, flat_values: wp.array) -> None:
    """Writes per-robot joint values (e.g. PD targets) back into a flat array; other entries are untouched.

    Args:
        values: ``(world, robot, joint)`` float.
        joint_start: ``(world, robot)`` int32 index of each robot's first joint coordinate.
        flat_values: ``(coordinate,)`` float, updated in place.
    """
    wp.launch(scatter_joint_values_kernel, dim=values.shape, inputs=[values, joint_start], outputs=[flat_values], device=flat_values.device)


def gather_team_state(
    body_q: wp.array, body_qd: wp.array, joint_q: wp.array, joint_qd: wp.array,
    base_index: wp.array, pad_index: wp.array, payload_index: wp.array, joint_q_start: wp.array, joint_qd_start: wp.array,
    pad_offset: wp.transform,
    base_poses: wp.array, base_velocities: wp.array, pad_poses: wp.array, payload_poses: wp.array, payload_velocities: wp.array,
    joint_positions: wp.array, joint_velocities: wp.array,
) -> None:
    """Everything the pinch-lift-move step reads from Newton's state, in one launch over ``(world, robot)``.

    The same values as :func:`gather_body_poses` (base), :func:`gather_body_velocities` (base),
    :func:`gather_offset_poses` (pad), :func:`gather_world_body_poses` / :func:`gather_world_body_velocities`
    (payload, written by robot 0 of each world) and :func:`gather_joint_values` (positions, velocities) together;
    one launch instead of seven, since at these sizes a launch costs more than the memory it moves.

    Args:
        body_q, body_qd: ``(body,)`` Newton's flat body poses [m, unit quaternion] and velocities (COM linear
            [m/s], angular [rad/s], world frame).
        joint_q, joint_qd: ``(coordinate,)`` and ``(dof,)`` float, flat joint positions and velocities.
        base_index, pad_index: ``(world, robot)`` int32 body of each robot's base and of its pad link.
        payload_index: ``(world,)`` int32 payload body per world.
        joint_q_start, joint_qd_start: ``(world, robot)`` int32 first coordinate / dof of each robot's joints.
        pad_offset: the pad frame in the pad link's frame [m, unit quaternion].
        base_poses, pad_poses: ``(world, robot)`` transform outputs.
        base_velocities: ``(world, robot)`` spatial_vector output.
        payload_poses, payload_velocities: ``(world,)`` outputs.
        joint_positions, joint_velocities: ``(world, robot, joint)`` float outputs.
    """
    wp.launch(
        gather_team_state_kernel, dim=base_poses.shape,
        inputs=[body_q, body_qd, joint_q, joint_qd, base_index, pad_index, payload_index, joint_q_start, joint_qd_start, pad_offset],
        outputs=[base_poses, base_velocities, pad_poses, payload_poses, payload_velocities, joint_positions, joint_velocities],
        device=base_poses.device,
    )
