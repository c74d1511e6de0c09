"""Constellation kernels against NumPy references, plus hand-checked distances."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from test_kernels_reference import (
    SIZES,
    from_warp,
    quat_from_axis_angle,
    random_transforms,
    to_warp,
    transform_multiply,
    transform_point,
)

from decplm.kernels import constellation

CONFIG = constellation.ConstellationConfig()


def contact_points_reference(frames: np.ndarray, config: constellation.ConstellationConfig) -> np.ndarray:
    offsets = np.zeros((config.contact_point_count, 3))
    offsets[:, 0] = np.linspace(0.0, config.contact_span, config.contact_point_count)
    return transform_point(frames[..., None, :], offsets)


def base_corners(edge: float) -> np.ndarray:
    half = 0.5 * edge
    return np.array([[half, half, half], [-half, half, half], [half, -half, half]])


def base_targets_reference(target_payload, pl_T_cf, cf_T_base, edge):
    target = transform_multiply(transform_multiply(target_payload[:, None, :], pl_T_cf), cf_T_base)
    return transform_point(target[..., None, :], base_corners(edge))


def distance_reference(points, targets):
    return np.mean(np.sum((points - targets) ** 2, axis=-1), axis=-1)


@pytest.mark.parametrize("world_count,robot_count", SIZES)
def test_points_targets_and_distances_match_reference(device, world_count, robot_count):
    rng = np.random.default_rng(world_count * 13 + robot_count)
    shape = (world_count, robot_count)
    pad = random_transforms(rng, shape)
    payload = random_transforms(rng, (world_count,))
    pl_T_cf = random_transforms(rng, shape, scale=0.5)
    cf_T_base = random_transforms(rng, shape, scale=0.5)
    base = random_transforms(rng, shape)

    cf_world = wp.empty(shape, dtype=wp.transform, device=device)
    constellation.compute_contact_frame_world_poses(to_warp(payload, wp.transform, device), to_warp(pl_T_cf, wp.transform, device), cf_world)
    cf_expected = transform_multiply(payload[:, None, :], pl_T_cf)
    np.testing.assert_allclose(from_warp(cf_world)[..., :3], cf_expected[..., :3], atol=2e-5)

    k = CONFIG.contact_point_count
    pad_points = wp.empty((*shape, k), dtype=wp.vec3, device=device)
    cf_points = wp.empty((*shape, k), dtype=wp.vec3, device=device)
    constellation.compute_contact_constellation_points(to_warp(pad, wp.transform, device), CONFIG, pad_points)
    constellation.compute_contact_constellation_points(cf_world, CONFIG, cf_points)
    np.testing.assert_allclose(from_warp(pad_points), contact_points_reference(pad, CONFIG), atol=2e-5)
    np.testing.assert_allclose(from_warp(cf_points), contact_points_reference(cf_expected, CONFIG), atol=5e-5)

    base_points = wp.empty((*shape, 3), dtype=wp.vec3, device=device)
    base_targets = wp.empty((*shape, 3), dtype=wp.vec3, device=device)
    constellation.compute_base_constellation_points(to_warp(base, wp.transform, device), CONFIG, base_points)
    constellation.compute_base_constellation_targets(
        to_warp(payload, wp.transform, device), to_warp(pl_T_cf, wp.transform, device),
        to_warp(cf_T_base, wp.transform, device), CONFIG, base_targets,
    )
    np.testing.assert_allclose(from_warp(base_points), transform_point(base[..., None, :], base_corners(0.1)), atol=2e-5)
    expected_targets = base_targets_reference(payload, pl_T_cf, cf_T_base, 0.1)
    np.testing.assert_allclose(from_warp(base_targets), expected_targets, atol=5e-5)

    distances = wp.empty(shape, dtype=float, device=device)
    constellation.compute_constellation_distances(pad_points, cf_points, distances)
    np.testing.assert_allclose(
        from_warp(distances), distance_reference(from_warp(pad_points), from_warp(cf_points)), rtol=1e-5, atol=1e-6
    )


def _contact_distance(device, pad: np.ndarray, frame: np.ndarray) -> float:
    pad_points = wp.empty((1, 1, CONFIG.contact_point_count), dtype=wp.vec3, device=device)
    cf_points = wp.empty_like(pad_points)
    distances = wp.empty((1, 1), dtype=float, device=device)
    constellation.compute_contact_constellation_points(to_warp(pad[None, None], wp.transform, device), CONFIG, pad_points)
    constellation.compute_contact_constellation_points(to_warp(frame[None, None], wp.transform, device), CONFIG, cf_points)
    constellation.compute_constellation_distances(pad_points, cf_points, distances)
    return float(distances.numpy()[0, 0])


def test_pad_on_its_frame_gives_zero(device):
    rng = np.random.default_rng(0)
    frame = random_transforms(rng, ())
    assert _contact_distance(device, frame, frame) == pytest.approx(0.0, abs=1e-10)


def test_pad_rotated_about_a_tangent_by_90_degrees(device):
    # Points sit at x_i = 0, 0.125, 0.25, 0.375, 0.5 m along +x. Turning the pad 90° about its tangent z
    # moves point i from x_i·e_x to x_i·e_y, so ||Δ_i||² = 2 x_i².
    # d = (2 / 5) · (0 + 0.015625 + 0.0625 + 0.140625 + 0.25) = (2 / 5) · 0.46875 = 0.1875 m².
    frame = np.array([0.3, -0.2, 0.5, 0.0, 0.0, 0.0, 1.0])
    pad = frame.copy()
    pad[3:] = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.pi / 2)
    assert _contact_distance(device, pad, frame) == pytest.approx(0.1875, rel=1e-5)
    # About the other tangent (y) the points go to −x_i·e_z instead: same distance.
    pad[3:] = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.pi / 2)
    assert _contact_distance(device, pad, frame) == pytest.approx(0.1875, rel=1e-5)
    # Turning about the normal (x) itself moves no point: the constellation leaves that rotation free.
    pad[3:] = quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), np.pi / 2)
    assert _contact_distance(device, pad, frame) == pytest.approx(0.0, abs=1e-10)


def test_base_on_its_target_gives_zero_and_shift_gives_square(device):
    rng = np.random.default_rng(1)
    payload = random_transforms(rng, (1,))
    pl_T_cf = random_transforms(rng, (1, 1), scale=0.5)
    cf_T_base = random_transforms(rng, (1, 1), scale=0.5)
    base = transform_multiply(transform_multiply(payload[:, None], pl_T_cf), cf_T_base)
    targets = wp.empty((1, 1, 3), dtype=wp.vec3, device=device)
    points = wp.empty_like(targets)
    distances = wp.empty((1, 1), dtype=float, device=device)
    constellation.compute_base_constellation_targets(
        to_warp(payload, wp.transform, device), to_warp(pl_T_cf, wp.transform, device),
        to_warp(cf_T_base, wp.transform, device), CONFIG, targets,
    )
    for shift, expected in ((0.0, 0.0), (0.2, 0.04)):  # a rigid shift by s moves every point by s: d = s²
        shifted = base.copy()
        shifted[..., 0] += shift
        constellation.compute_base_constellation_points(to_warp(shifted, wp.transform, device), CONFIG, points)
        constellation.compute_constellation_distances(points, targets, distances)
        assert float(distances.numpy()[0, 0]) == pytest.approx(expected, abs=1e-5)
