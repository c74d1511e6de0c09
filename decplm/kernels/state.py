"""Gathers from Newton's flat state arrays into ``(world, robot, ...)`` arrays, and back.

Newton stores one ``body_q`` transform and one ``body_qd`` spatial vector per body, flat over all worlds;
``body_qd`` is ``(linear velocity of the COM in world, angular velocity in world)``. An int32 index array
shaped ``(world, robot)`` (or ``(world,)`` for one body per world, e.g. the payload) names the body of
each slot; the scene builder fills it once.
"""

from __future__ import annotations

import warp as wp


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
