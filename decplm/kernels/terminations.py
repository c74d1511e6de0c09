"""Episode ends: ``terminated`` (payload dropped, a robot fallen) kept apart from ``truncated`` (time out),
so the trainer bootstraps through time-outs; and a per-world detector of non-finite or exploding states, so
the environment can reset an unstable world without touching the others.
"""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

# Nothing differentiates through these kernels: no adjoint code to generate and compile (a cold start compiles
# every module of the step).
wp.set_module_options({"enable_backward": False})


@dataclass(frozen=True)
class TerminationConfig:
    """Thresholds of the episode ends."""

    episode_length: float = 14.0
    """Episode duration [s] (7 s in phase 1, 14 s after); reaching it truncates."""
    max_payload_tilt: float = 0.8
    """Payload tilt [rad] beyond which it counts as dropped: the angle between its up axis and world up, or for a
    payload that looks the same turned about a horizontal axis of its own (a log lying on its side), the angle of
    that axis from the horizontal (:func:`payload_tilt`)."""
    max_height_deficit: float = 0.1
    """Height [m] the payload may lag its commanded lift height before it counts as dropped."""
    height_check_time: float = 6.0
    """Episode time [s] from which the height deficit is checked (lift has had time to happen)."""
    min_base_height: float = 0.15
    """Base height [m] above the ground below which a robot has fallen."""
    max_base_tilt: float = 1.0
    """Base tilt [rad] (angle between its up axis and world up) beyond which a robot has fallen."""
    max_body_speed: float = 50.0
    """Body speed [m/s] (linear, or angular in rad/s) beyond which a world's state is exploding."""
    max_body_distance: float = 1.0e4
    """Distance [m] from the world origin beyond which a world's state is exploding."""


@wp.func
def tilt(rotation: wp.quat) -> float:
    """Angle [rad] between a frame's +z and world +z."""
    up = wp.quat_rotate(rotation, wp.vec3(0.0, 0.0, 1.0))
    return wp.acos(wp.clamp(up[2], -1.0, 1.0))


@wp.func
def payload_tilt(rotation: wp.quat, roll_axis: wp.vec3) -> float:
    """Angle [rad] a payload has tilted: :func:`tilt`, or where ``roll_axis`` (in the payload's frame) is not zero,
    the angle between that axis and the horizontal plane. A log rolled about its length is the same log: rolling in
    the pinch or on the ground is not tipping it over, one end dipping is."""
    if wp.length_sq(roll_axis) > 0.0:
        axis = wp.normalize(wp.quat_rotate(rotation, roll_axis))
        return wp.asin(wp.clamp(wp.abs(axis[2]), 0.0, 1.0))
    return tilt(rotation)


@wp.func
def is_finite_vec3(v: wp.vec3) -> bool:
    return wp.isfinite(v[0]) and wp.isfinite(v[1]) and wp.isfinite(v[2])


@wp.kernel
def compute_terminations_kernel(
    payload_poses: wp.array(dtype=wp.transform),
    payload_rest_height: wp.array(dtype=float),
    active_commands: wp.array(dtype=wp.vec4),
    base_poses: wp.array2d(dtype=wp.transform),
    episode_time: wp.array(dtype=float),
    episode_length: float,
    max_payload_tilt: float,
    max_height_deficit: float,
    height_check_time: float,
    min_base_height: float,
    max_base_tilt: float,
    payload_roll_axis: wp.vec3,
    excused: wp.array2d(dtype=wp.int32),
    payload_dropped: wp.array(dtype=wp.int32),
    robot_fallen: wp.array2d(dtype=wp.int32),
    terminated: wp.array(dtype=wp.int32),
    truncated: wp.array(dtype=wp.int32),
):
    world = wp.tid()
    t = episode_time[world]
    payload = payload_poses[world]
    height = wp.transform_get_translation(payload)[2] - payload_rest_height[world]
    lagging = t >= height_check_time and active_commands[world][3] - height > max_height_deficit
    dropped = payload_tilt(wp.transform_get_rotation(payload), payload_roll_axis) > max_payload_tilt or lagging
    any_fallen = bool(False)
    for robot in range(base_poses.shape[1]):
        base = base_poses[world, robot]
        fallen = wp.transform_get_translation(base)[2] < min_base_height or tilt(wp.transform_get_rotation(base)) > max_base_tilt
        fallen = fallen and excused[world, robot] == 0
        robot_fallen[world, robot] = wp.where(fallen, 1, 0)
        any_fallen = any_fallen or fallen
    ended = dropped or any_fallen
    payload_dropped[world] = wp.where(dropped, 1, 0)
    terminated[world] = wp.where(ended, 1, 0)
    # A world that ends for a reason is terminated, not truncated, even on its last step.
    truncated[world] = wp.where(not ended and t >= episode_length, 1, 0)


@wp.kernel
def detect_unstable_worlds_kernel(
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    body_world: wp.array(dtype=wp.int32),
    world_origin: wp.array(dtype=wp.vec3),
    max_body_speed: float,
    max_body_distance: float,
    unstable: wp.array(dtype=wp.int32),
):
    body = wp.tid()
    world = body_world[body]
    if world < 0:  # global bodies (world −1) belong to no world
        return
    pose = body_q[body]
    position = wp.transform_get_translation(pose)
    rotation = wp.transform_get_rotation(pose)
    linear = wp.spatial_top(body_qd[body])
    angular = wp.spatial_bottom(body_qd[body])
    finite = (
        is_finite_vec3(position)
        and is_finite_vec3(linear)
        and is_finite_vec3(angular)
        and wp.isfinite(rotation[0]) and wp.isfinite(rotation[1]) and wp.isfinite(rotation[2]) and wp.isfinite(rotation[3])
    )
    # NaN fails every comparison, so test finiteness first and the magnitudes only on finite values.
    exploding = bool(True)
    if finite:
        exploding = (
            wp.length(linear) > max_body_speed
            or wp.length(angular) > max_body_speed
            or wp.length(position - world_origin[world]) > max_body_distance
        )
    if exploding:
        wp.atomic_max(unstable, world, 1)


def compute_terminations(
    payload_poses: wp.array,
    payload_rest_height: wp.array,
    active_commands: wp.array,
    base_poses: wp.array,
    episode_time: wp.array,
    config: TerminationConfig,
    payload_dropped: wp.array,
    robot_fallen: wp.array,
    terminated: wp.array,
    truncated: wp.array,
    payload_roll_axis: tuple[float, float, float] = (0.0, 0.0, 0.0),
    excused: wp.array | None = None,
) -> None:
    """Per-world episode ends.

    Dropped: the payload tilts beyond ``max_payload_tilt`` (:func:`payload_tilt`), or from ``height_check_time`` on lags its
    commanded height by more than ``max_height_deficit``. Fallen: a base below ``min_base_height`` or tilted
    beyond ``max_base_tilt``, unless the robot is excused. ``terminated = dropped or any robot fallen``;
    ``truncated`` = time out of a world not terminated.

    Args:
        payload_poses: ``(world,)`` transform, payload root in the world [m, unit quaternion].
        payload_rest_height: ``(world,)`` float payload root height at rest [m].
        active_commands: ``(world,)`` vec4 active payload command (h [m] is the last entry).
        base_poses: ``(world, robot)`` transform, robot bases in the world (ground at z = 0).
        episode_time: ``(world,)`` float time since the episode started [s].
        config: thresholds.
        payload_dropped: ``(world,)`` int32 output.
        robot_fallen: ``(world, robot)`` int32 output.
        terminated: ``(world,)`` int32 output.
        truncated: ``(world,)`` int32 output.
        payload_roll_axis: the payload's own axis it may turn about without tilting (in its frame; zero for none,
            :func:`decplm.sim.scene.payload_roll_axis` finds it for a scene).
        excused: ``(world, robot)`` int32, nonzero for a robot whose fall ends nothing and is not counted (a robot
            lost mid-carry, :mod:`decplm.kernels.robot_loss`); None excuses no robot (allocated here: an env passes
            its own array, made once).
    """
    if excused is None:
        excused = wp.zeros(robot_fallen.shape, dtype=wp.int32, device=terminated.device)
    wp.launch(
        compute_terminations_kernel,
        dim=terminated.shape[0],
        inputs=[
            payload_poses,
            payload_rest_height,
            active_commands,
            base_poses,
            episode_time,
            config.episode_length,
            config.max_payload_tilt,
            config.max_height_deficit,
            config.height_check_time,
            config.min_base_height,
            config.max_base_tilt,
            wp.vec3(*payload_roll_axis),
            excused,
        ],
        outputs=[payload_dropped, robot_fallen, terminated, truncated],
        device=terminated.device,
    )


def detect_unstable_worlds(
    body_q: wp.array,
    body_qd: wp.array,
    body_world: wp.array,
    world_origin: wp.array,
    config: TerminationConfig,
    unstable: wp.array,
) -> None:
    """Flags worlds with a non-finite body state or a body faster or farther than the limits.

    Args:
        body_q: ``(body,)`` transform, Newton's flat body poses [m, unit quaternion].
        body_qd: ``(body,)`` spatial_vector (COM linear [m/s], angular [rad/s]).
        body_world: ``(body,)`` int32 world of each body (−1 for global bodies, skipped).
        world_origin: ``(world,)`` vec3 origin of each world [m] (worlds may be laid out apart).
        config: speed and distance limits.
        unstable: ``(world,)`` int32 output, 1 for unstable worlds (zeroed first: a memset, no allocation).
    """
    unstable.zero_()
    wp.launch(
        detect_unstable_worlds_kernel,
        dim=body_q.shape[0],
        inputs=[body_q, body_qd, body_world, world_origin, config.max_body_speed, config.max_body_distance],
        outputs=[unstable],
        device=unstable.device,
    )
