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


@pytest.mark.parametrize("world_count,robot_count", SIZES)
def test_team_state_gather_matches_numpy_indexing(device, world_count, robot_count):
    """The fused gather the environment step uses gives what the separate gathers' NumPy references give."""
    rng = np.random.default_rng(3 * world_count + robot_count)
    joints, body_count = 18, world_count * (robot_count * 3 + 1)
    body_q = random_transforms(rng, (body_count,))
    body_qd = rng.normal(size=(body_count, 6))
    bodies = rng.permutation(body_count)
    base = bodies[: world_count * robot_count].reshape(world_count, robot_count).astype(np.int32)
    pad = bodies[world_count * robot_count : 2 * world_count * robot_count].reshape(world_count, robot_count).astype(np.int32)
    payload = bodies[-world_count:].astype(np.int32)
    # A floating base has 7 coordinates and 6 dofs before the robot's joints: the two starts differ.
    q_start = (np.arange(world_count * robot_count) * (joints + 7) + 7).reshape(world_count, robot_count).astype(np.int32)
    qd_start = (np.arange(world_count * robot_count) * (joints + 6) + 6).reshape(world_count, robot_count).astype(np.int32)
    joint_q = rng.normal(size=world_count * robot_count * (joints + 7))
    joint_qd = rng.normal(size=world_count * robot_count * (joints + 6))
    offset = random_transforms(rng, ())

    shape2, shape3 = (world_count, robot_count), (world_count, robot_count, joints)
    out = {
        "base": wp.empty(shape2, dtype=wp.transform, device=device),
        "base_qd": wp.empty(shape2, dtype=wp.spatial_vector, device=device),
        "pad": wp.empty(shape2, dtype=wp.transform, device=device),
        "payload": wp.empty(world_count, dtype=wp.transform, device=device),
        "payload_qd": wp.empty(world_count, dtype=wp.spatial_vector, device=device),
        "q": wp.empty(shape3, dtype=float, device=device),
        "qd": wp.empty(shape3, dtype=float, device=device),
    }
    index = {k: wp.array(v, dtype=wp.int32, device=device) for k, v in
             {"base": base, "pad": pad, "payload": payload, "q": q_start, "qd": qd_start}.items()}
    state.gather_team_state(
        to_warp(body_q, wp.transform, device), to_warp(body_qd, wp.spatial_vector, device),
        to_warp(joint_q, float, device), to_warp(joint_qd, float, device),
        index["base"], index["pad"], index["payload"], index["q"], index["qd"], wp.transform(*offset.astype(np.float32)),
        *out.values(),
    )
    np.testing.assert_allclose(from_warp(out["base"]), body_q[base], atol=1e-7)
    np.testing.assert_allclose(from_warp(out["base_qd"]), body_qd[base], atol=1e-7)
    pad_expected = transform_multiply(body_q[pad], offset)
    np.testing.assert_allclose(from_warp(out["pad"])[..., :3], pad_expected[..., :3], atol=2e-5)
    np.testing.assert_allclose(np.abs(np.sum(from_warp(out["pad"])[..., 3:] * pad_expected[..., 3:], -1)), 1.0, atol=1e-5)
    np.testing.assert_allclose(from_warp(out["payload"]), body_q[payload], atol=1e-7)
    np.testing.assert_allclose(from_warp(out["payload_qd"]), body_qd[payload], atol=1e-7)
    np.testing.assert_allclose(from_warp(out["q"]), joint_q[q_start[..., None] + np.arange(joints)], atol=1e-6)
    np.testing.assert_allclose(from_warp(out["qd"]), joint_qd[qd_start[..., None] + np.arange(joints)], atol=1e-6)
