"""Constellations: point sets rigidly attached to a frame, and the mean-squared distance between matched sets.

* **Contact constellation** (SPEC 4): ``contact_point_count`` collinear points spanning ``contact_span``
  from the frame origin along the frame's +x, which is the pad's outward normal for a pad frame and the
  payload's inward surface normal for a contact frame (docs/conventions.md). A pad pressing exactly at its
  contact frame has both sets equal.
* **Base constellation**: 3 non-collinear points on the robot base, adjacent corners of a cube of edge
  ``base_cube_edge`` centred on the base origin: the corner ``(+e, +e, +e)/2`` and its neighbours along −x and
  −y. Their targets are where they would be if the robot were rigidly attached to the commanded payload:
  ``T_payload_target ∘ plT_cf ∘ cfT_base ∘ corner``.
* **Distance** ``d(P, P*) = mean_i ||p_i − p_i*||²`` [m²].
"""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

# Nothing differentiates through these kernels: no adjoint code to generate and compile (a cold start compiles
# every module of the step).
wp.set_module_options({"enable_backward": False})

BASE_POINT_COUNT = wp.constant(3)
"""Points in the base constellation."""


@dataclass(frozen=True)
class ConstellationConfig:
    """Geometry of the two constellations."""

    contact_point_count: int = 5
    """Collinear points [-] in each contact constellation (>= 2)."""
    contact_span: float = 0.5
    """Length [m] the contact points span along the frame's +x, starting at the frame origin."""
    base_cube_edge: float = 0.1
    """Edge [m] of the cube whose adjacent corners form the base constellation."""

    def __post_init__(self) -> None:
        if self.contact_point_count < 2:
            raise ValueError("ConstellationConfig.contact_point_count must be >= 2 (a span needs two ends)")

    @property
    def contact_point_spacing(self) -> float:
        """Distance [m] between neighbouring contact points."""
        return self.contact_span / (self.contact_point_count - 1)


# ----------------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------------


@wp.func
def contact_constellation_point(frame: wp.transform, index: int, spacing: float) -> wp.vec3:
    """Point ``index`` of a contact constellation: ``index * spacing`` [m] along the frame's +x."""
    return wp.transform_point(frame, wp.vec3(float(index) * spacing, 0.0, 0.0))


@wp.func
def base_corner(index: int, edge: float) -> wp.vec3:
    """Corner ``index`` (0, 1, 2) of the base cube in the base frame [m]: (+,+,+), (−,+,+), (+,−,+) · edge/2."""
    half = 0.5 * edge
    x = wp.where(index == 1, -half, half)
    y = wp.where(index == 2, -half, half)
    return wp.vec3(x, y, half)


@wp.func
def contact_constellation_distance(pad_pose: wp.transform, contact_frame_pose: wp.transform, count: int, spacing: float) -> float:
    """Mean-squared distance [m²] between a pad's and a contact frame's contact constellations."""
    total = float(0.0)
    for i in range(count):
        delta = contact_constellation_point(pad_pose, i, spacing) - contact_constellation_point(
            contact_frame_pose, i, spacing
        )
        total += wp.dot(delta, delta)
    return total / float(count)


@wp.func
def base_constellation_distance(base_pose: wp.transform, base_target_pose: wp.transform, edge: float) -> float:
    """Mean-squared distance [m²] between a base's constellation and its rigid-attachment targets."""
    total = float(0.0)
    for i in range(BASE_POINT_COUNT):
        corner = base_corner(i, edge)
        delta = wp.transform_point(base_pose, corner) - wp.transform_point(base_target_pose, corner)
        total += wp.dot(delta, delta)
    return total / float(BASE_POINT_COUNT)


@wp.func
def base_target_pose(
    target_payload_pose: wp.transform, payload_T_contact_frame: wp.transform, contact_frame_T_base: wp.transform
) -> wp.transform:
    """Where the base would be if rigidly attached to the target payload: ``T_target ∘ plT_cf ∘ cfT_base``."""
    return wp.transform_multiply(wp.transform_multiply(target_payload_pose, payload_T_contact_frame), contact_frame_T_base)


# ----------------------------------------------------------------------------------------------------
# kernels
# ----------------------------------------------------------------------------------------------------


@wp.kernel
def compute_contact_frame_world_poses_kernel(
    payload_poses: wp.array(dtype=wp.transform),
    payload_T_contact_frame: wp.array2d(dtype=wp.transform),
    contact_frame_poses: wp.array2d(dtype=wp.transform),
):
    world, robot = wp.tid()
    contact_frame_poses[world, robot] = wp.transform_multiply(payload_poses[world], payload_T_contact_frame[world, robot])


@wp.kernel
def compute_contact_constellation_points_kernel(
    frame_poses: wp.array2d(dtype=wp.transform),
    spacing: float,
    points: wp.array3d(dtype=wp.vec3),
):
    world, robot, index = wp.tid()
    points[world, robot, index] = contact_constellation_point(frame_poses[world, robot], index, spacing)


@wp.kernel
def compute_base_constellation_points_kernel(
    base_poses: wp.array2d(dtype=wp.transform),
    edge: float,
    points: wp.array3d(dtype=wp.vec3),
):
    world, robot, index = wp.tid()
    points[world, robot, index] = wp.transform_point(base_poses[world, robot], base_corner(index, edge))


@wp.kernel
def compute_base_constellation_targets_kernel(
    target_payload_poses: wp.array(dtype=wp.transform),
    payload_T_contact_frame: wp.array2d(dtype=wp.transform),
    contact_frame_T_base: wp.array2d(dtype=wp.transform),
    edge: float,
    points: wp.array3d(dtype=wp.vec3),
):
    world, robot, index = wp.tid()
    target = base_target_pose(
        target_payload_poses[world], payload_T_contact_frame[world, robot], contact_frame_T_base[world, robot]
    )
    points[world, robot, index] = wp.transform_point(target, base_corner(index, edge))


@wp.kernel
def compute_constellation_distances_kernel(
    points: wp.array3d(dtype=wp.vec3),
    target_points: wp.array3d(dtype=wp.vec3),
    distances: wp.array2d(dtype=float),
):
    world, robot = wp.tid()
    count = points.shape[2]
    total = float(0.0)
    for i in range(count):
        delta = points[world, robot, i] - target_points[world, robot, i]
        total += wp.dot(delta, delta)
    distances[world, robot] = total / float(count)


# ----------------------------------------------------------------------------------------------------
# launch wrappers
# ----------------------------------------------------------------------------------------------------


def compute_contact_frame_world_poses(
    payload_poses: wp.array, payload_T_contact_frame: wp.array, contact_frame_poses: wp.array
) -> None:
    """Contact frames in the world: ``payload pose ∘ plT_cf``.

    Args:
        payload_poses: ``(world,)`` transform, payload root in the world [m, unit quaternion].
        payload_T_contact_frame: ``(world, robot)`` transform, ``plT_cf``.
        contact_frame_poses: ``(world, robot)`` transform output.
    """
    wp.launch(
        compute_contact_frame_world_poses_kernel,
        dim=contact_frame_poses.shape,
        inputs=[payload_poses, payload_T_contact_frame],
        outputs=[contact_frame_poses],
        device=contact_frame_poses.device,
    )


def compute_contact_constellation_points(frame_poses: wp.array, config: ConstellationConfig, points: wp.array) -> None:
    """Contact-constellation points of a pad pose or of a contact-frame pose (both use their +x).

    Args:
        frame_poses: ``(world, robot)`` transform, pad or contact frame in the world [m, unit quaternion].
        config: constellation geometry.
        points: ``(world, robot, contact_point_count)`` vec3 output [m, world].
    """
    if points.shape[2] != config.contact_point_count:
        raise ValueError(f"points has {points.shape[2]} per robot, config says {config.contact_point_count}")
    wp.launch(
        compute_contact_constellation_points_kernel,
        dim=points.shape,
        inputs=[frame_poses, config.contact_point_spacing],
        outputs=[points],
        device=points.device,
    )


def compute_base_constellation_points(base_poses: wp.array, config: ConstellationConfig, points: wp.array) -> None:
    """Base-constellation points (3 adjacent cube corners) in the world.

    Args:
        base_poses: ``(world, robot)`` transform, robot base in the world [m, unit quaternion].
        config: constellation geometry.
        points: ``(world, robot, 3)`` vec3 output [m, world].
    """
    wp.launch(
        compute_base_constellation_points_kernel,
        dim=points.shape,
        inputs=[base_poses, config.base_cube_edge],
        outputs=[points],
        device=points.device,
    )


def compute_base_constellation_targets(
    target_payload_poses: wp.array,
    payload_T_contact_frame: wp.array,
    contact_frame_T_base: wp.array,
    config: ConstellationConfig,
    points: wp.array,
) -> None:
    """Rigid-attachment targets of the base constellation: ``T_payload_target ∘ plT_cf ∘ cfT_base ∘ corner``.

    Args:
        target_payload_poses: ``(world,)`` transform, integrated target payload pose [m, unit quaternion].
        payload_T_contact_frame: ``(world, robot)`` transform, ``plT_cf``.
        contact_frame_T_base: ``(world, robot)`` transform, nominal base in its contact frame ``cfT_base``.
        config: constellation geometry.
        points: ``(world, robot, 3)`` vec3 output [m, world].
    """
    wp.launch(
        compute_base_constellation_targets_kernel,
        dim=points.shape,
        inputs=[target_payload_poses, payload_T_contact_frame, contact_frame_T_base, config.base_cube_edge],
        outputs=[points],
        device=points.device,
    )


def compute_constellation_distances(points: wp.array, target_points: wp.array, distances: wp.array) -> None:
    """Mean-squared distance between matched point sets, ``mean_i ||p_i − p_i*||²``.

    Args:
        points: ``(world, robot, point)`` vec3 [m].
        target_points: ``(world, robot, point)`` vec3 [m], matched index by index.
        distances: ``(world, robot)`` float output [m²].
    """
    wp.launch(
        compute_constellation_distances_kernel,
        dim=distances.shape,
        inputs=[points, target_points],
        outputs=[distances],
        device=distances.device,
    )
