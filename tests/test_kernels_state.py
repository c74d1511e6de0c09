"""Gather/scatter kernels against NumPy indexing."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from test_kernels_reference import SIZES, from_warp, random_transforms, to_warp, transform_multiply

from decplm.kernels import state


@pytest.mark.parametrize("world_count,robot_count", SIZES)
def test_gathers_match_numpy_indexing(device, world_count, robot_count):
    rng = np.random.default_rng(world_count + robot_count)
    body_count = world_count * (robot_count * 3 + 1) + 1
    body_q = random_transforms(rng, (body_count,))
    body_qd = rng.normal(size=(body_count, 6))
    index = rng.permutation(body_count)[: world_count * robot_count].reshape(world_count, robot_count).astype(np.int32)
    payload_index = rng.integers(0, body_count, size=world_count).astype(np.int32)
    offset = random_transforms(rng, ())
    wq, wqd = to_warp(body_q, wp.transform, device), to_warp(body_qd, wp.spatial_vector, device)
    windex = wp.array(index, dtype=wp.int32, device=device)

    poses = wp.empty((world_count, robot_count), dtype=wp.transform, device=device)
    state.gather_body_poses(wq, windex, poses)
    np.testing.assert_allclose(from_warp(poses), body_q[index], atol=1e-7)
    state.gather_offset_poses(wq, windex, wp.transform(*offset.astype(np.float32)), poses)
    expected = transform_multiply(body_q[index], offset)
    np.testing.assert_allclose(from_warp(poses)[..., :3], expected[..., :3], atol=2e-5)
    velocities = wp.empty((world_count, robot_count), dtype=wp.spatial_vector, device=device)
    state.gather_body_velocities(wqd, windex, velocities)
    np.testing.assert_allclose(from_warp(velocities), body_qd[index], atol=1e-7)

    world_poses = wp.empty(world_count, dtype=wp.transform, device=device)
    world_velocities = wp.empty(world_count, dtype=wp.spatial_vector, device=device)
    wpayload = wp.array(payload_index, device=device)
    state.gather_world_body_poses(wq, wpayload, world_poses)
    state.gather_world_body_velocities(wqd, wpayload, world_velocities)
    np.testing.assert_allclose(from_warp(world_poses), body_q[payload_index], atol=1e-7)
    np.testing.assert_allclose(from_warp(world_velocities), body_qd[payload_index], atol=1e-7)


@pytest.mark.parametrize("world_count,robot_count", SIZES)
def test_joint_gather_and_scatter_round_trip(device, world_count, robot_count):
    rng = np.random.default_rng(7 * world_count + robot_count)
    joints = 18
    # Robots laid out with a 7-coordinate free joint before each (as a floating base has), so starts skip it.
    starts = (np.arange(world_count * robot_count) * (joints + 7) + 7).reshape(world_count, robot_count).astype(np.int32)
    flat = rng.normal(size=world_count * robot_count * (joints + 7))
    out = wp.empty((world_count, robot_count, joints), dtype=float, device=device)
    wstarts = wp.array(starts, device=device)
    state.gather_joint_values(to_warp(flat, float, device), wstarts, out)
    expected = flat[starts[..., None] + np.arange(joints)]
    np.testing.assert_allclose(from_warp(out), expected, atol=1e-6)
    targets = rng.normal(size=(world_count, robot_count, joints))
    flat_out = to_warp(flat, float, device)
    state.scatter_joint_values(to_warp(targets, float, device), wstarts, flat_out)
    expected_flat = flat.copy()
    expected_flat[starts[..., None] + np.arange(joints)] = targets
    np.testing.assert_allclose(from_warp(flat_out), expected_flat, atol=1e-6)
