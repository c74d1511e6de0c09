"""Frame helpers shared by every kernel family (``@wp.func`` only, no kernels).

Quaternions are ``(x, y, z, w)`` as Warp and Newton store them; the world is z-up (docs/conventions.md).
A *heading* frame keeps only the yaw of a frame: its x axis is the frame's x axis projected on the ground
plane, its z axis is world up.
"""

from __future__ import annotations

import warp as wp

HEADING_DEGENERATE_LENGTH = wp.constant(1.0e-6)
"""Below this horizontal length [-] of a unit axis, the axis is treated as vertical (no usable yaw)."""


@wp.func
def yaw_of_axis(axis: wp.vec3, fallback_axis: wp.vec3) -> float:
    """Yaw [rad] of ``axis`` projected on the ground plane; ``fallback_axis`` when ``axis`` is vertical.

    A contact frame on a top face has a vertical +x, so its heading comes from another axis instead.
    """
    length = wp.sqrt(axis[0] * axis[0] + axis[1] * axis[1])
    if length < HEADING_DEGENERATE_LENGTH:
        return wp.atan2(fallback_axis[1], fallback_axis[0])
    return wp.atan2(axis[1], axis[0])


@wp.func
def yaw_of_quat(rotation: wp.quat) -> float:
    """Yaw [rad] of a rotation: the heading of its rotated +x (its +z when +x is vertical)."""
    x_axis = wp.quat_rotate(rotation, wp.vec3(1.0, 0.0, 0.0))
    z_axis = wp.quat_rotate(rotation, wp.vec3(0.0, 0.0, 1.0))
    # With +x vertical the frame's -z (or +z) points along the heading; use -z*sign(x_z) so that
    # pitching a frame forward by 90 degrees keeps its heading continuous.
    fallback = -z_axis * wp.sign(x_axis[2])
    return yaw_of_axis(x_axis, fallback)


@wp.func
def yaw_quat(yaw: float) -> wp.quat:
    """Rotation about world +z by ``yaw`` [rad]."""
    return wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), yaw)


@wp.func
def rotate_planar(yaw: float, vector: wp.vec3) -> wp.vec3:
    """Rotates the x/y components of ``vector`` about +z by ``yaw`` [rad]; z is kept."""
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    return wp.vec3(c * vector[0] - s * vector[1], s * vector[0] + c * vector[1], vector[2])


@wp.func
def projected_gravity(rotation: wp.quat) -> wp.vec3:
    """Unit gravity direction (world −z) expressed in the frame of ``rotation``."""
    return wp.quat_rotate_inv(rotation, wp.vec3(0.0, 0.0, -1.0))


@wp.func
def rotation_angle(rotation: wp.quat) -> float:
    """Angle [rad] in [0, pi] of a unit quaternion's rotation (sign of the quaternion ignored)."""
    w = wp.min(wp.abs(rotation[3]), 1.0)
    return 2.0 * wp.acos(w)
