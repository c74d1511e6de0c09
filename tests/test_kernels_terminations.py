"""Termination and instability kernels against NumPy references, plus hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from test_kernels_reference import SIZES, from_warp, quat_from_axis_angle, quat_rotate, to_warp

from decplm.kernels import terminations

CONFIG = terminations.TerminationConfig()


def random_tilted_poses(rng, shape, max_angle, z_range):
    axis = rng.normal(size=(*shape, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    q = quat_from_axis_angle(axis, rng.uniform(0.0, max_angle, size=shape))
    p = np.concatenate([rng.uniform(-1, 1, size=(*shape, 2)), rng.uniform(*z_range, size=(*shape, 1))], -1)
    return np.concatenate([p, q], -1)


def tilt(q):
    return np.arccos(np.clip(quat_rotate(q, np.broadcast_to([0.0, 0.0, 1.0], q[..., :3].shape))[..., 2], -1, 1))


def payload_tilt(q, roll_axis):
    if not np.any(roll_axis):
        return tilt(q)
    axis = quat_rotate(q, np.broadcast_to(roll_axis, q[..., :3].shape))
    return np.arcsin(np.clip(np.abs(axis[..., 2]) / np.linalg.norm(axis, axis=-1), 0, 1))


@pytest.mark.parametrize("roll_axis", [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.6, 0.8, 0.0)])
@pytest.mark.parametrize("world_count,robot_count", SIZES)
def test_terminations_match_reference(device, world_count, robot_count, roll_axis):
    rng = np.random.default_rng(world_count * 2 + robot_count)
    payload = random_tilted_poses(rng, (world_count,), 1.2, (0.1, 0.8))
    rest = rng.uniform(0.3, 0.4, size=world_count)
    commands = rng.uniform(0.0, 0.3, size=(world_count, 4))
    # Mostly upright robots so that worlds with no fallen robot exist even with 10 robots.
    base = random_tilted_poses(rng, (world_count, robot_count), 1.1, (0.12, 0.4))
    time = rng.uniform(0.0, 16.0, size=world_count)
    excused = (rng.random((world_count, robot_count)) < 0.2).astype(np.int32)  # robots lost mid-carry
    outputs = [wp.empty(world_count, dtype=wp.int32, device=device), wp.empty((world_count, robot_count), dtype=wp.int32, device=device),
               wp.empty(world_count, dtype=wp.int32, device=device), wp.empty(world_count, dtype=wp.int32, device=device)]
    terminations.compute_terminations(
        to_warp(payload, wp.transform, device), to_warp(rest, float, device), to_warp(commands, wp.vec4, device),
        to_warp(base, wp.transform, device), to_warp(time, float, device), CONFIG, *outputs, payload_roll_axis=roll_axis,
        excused=wp.array(excused, dtype=wp.int32, device=device),
    )
    dropped, fallen, terminated, truncated = (o.numpy() for o in outputs)
    height = payload[:, 2] - rest
    expected_dropped = (payload_tilt(payload[:, 3:], np.array(roll_axis)) > CONFIG.max_payload_tilt) | (
        (time >= CONFIG.height_check_time) & (commands[:, 3] - height > CONFIG.max_height_deficit)
    )
    expected_fallen = ((base[..., 2] < CONFIG.min_base_height) | (tilt(base[..., 3:]) > CONFIG.max_base_tilt)) & (excused == 0)
    expected_terminated = expected_dropped | expected_fallen.any(-1)
    np.testing.assert_array_equal(dropped, expected_dropped)
    np.testing.assert_array_equal(fallen, expected_fallen)
    np.testing.assert_array_equal(terminated, expected_terminated)
    np.testing.assert_array_equal(truncated, ~expected_terminated & (time >= CONFIG.episode_length))
    assert not np.any(terminated & truncated)


def test_a_log_rolled_about_its_length_has_not_tilted_and_one_dipping_an_end_has(device):
    """Rolled 1.2 rad about its length (in the pinch, or on the ground) the log is the same log: no drop. Pitched
    1.0 rad (one end down) it is. Without a roll axis (a box) the roll is a tilt."""
    def ends(q, roll_axis):
        payload = wp.array([wp.transform(wp.vec3(0.0, 0.0, 0.35), wp.quat(*q))], dtype=wp.transform, device=device)
        base = wp.array([[wp.transform(wp.vec3(1.0, 0.0, 0.3), wp.quat_identity())] * 2], dtype=wp.transform, device=device)
        outs = [wp.empty(1, dtype=wp.int32, device=device), wp.empty((1, 2), dtype=wp.int32, device=device),
                wp.empty(1, dtype=wp.int32, device=device), wp.empty(1, dtype=wp.int32, device=device)]
        terminations.compute_terminations(
            payload, wp.array([0.35], dtype=float, device=device), wp.zeros(1, dtype=wp.vec4, device=device), base,
            wp.array([1.0], dtype=float, device=device), CONFIG, *outs, payload_roll_axis=roll_axis,
        )
        return outs[0].numpy()[0]

    rolled = quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), 1.2)
    pitched = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), 1.0)
    assert ends(rolled, (1.0, 0.0, 0.0)) == 0 and ends(pitched, (1.0, 0.0, 0.0)) == 1
    assert ends(rolled, (0.0, 0.0, 0.0)) == 1 and ends(pitched, (0.0, 0.0, 0.0)) == 1


def test_upright_team_at_time_out_is_truncated_only(device):
    payload = wp.array([wp.transform(wp.vec3(0.0, 0.0, 0.35), wp.quat_identity())], dtype=wp.transform, device=device)
    base = wp.array([[wp.transform(wp.vec3(1.0, 0.0, 0.3), wp.quat_identity())] * 2], dtype=wp.transform, device=device)
    outs = [wp.empty(1, dtype=wp.int32, device=device), wp.empty((1, 2), dtype=wp.int32, device=device),
            wp.empty(1, dtype=wp.int32, device=device), wp.empty(1, dtype=wp.int32, device=device)]
    for t, expect_truncated in ((CONFIG.episode_length - 0.02, 0), (CONFIG.episode_length, 1)):
        terminations.compute_terminations(
            payload, wp.array([0.35], dtype=float, device=device), wp.zeros(1, dtype=wp.vec4, device=device), base,
            wp.array([t], dtype=float, device=device), CONFIG, *outs,
        )
        assert outs[2].numpy()[0] == 0 and outs[3].numpy()[0] == expect_truncated


def test_unstable_worlds_flag_only_the_bad_world(device):
    world_count, bodies_per_world = 6, 5
    rng = np.random.default_rng(0)
    body_q = np.zeros((world_count * bodies_per_world + 1, 7))
    body_q[:, 6] = 1.0
    body_q[:, :3] = rng.uniform(-1, 1, size=(len(body_q), 3))
    body_qd = rng.normal(scale=0.5, size=(len(body_q), 6))
    body_world = np.concatenate([np.repeat(np.arange(world_count), bodies_per_world), [-1]]).astype(np.int32)
    body_q[1 * bodies_per_world + 2, 0] = np.nan  # world 1: a NaN position
    body_qd[3 * bodies_per_world, 4] = 2.0 * CONFIG.max_body_speed  # world 3: spinning too fast
    body_q[4 * bodies_per_world + 1, 2] = 2.0 * CONFIG.max_body_distance  # world 4: flew away
    body_qd[-1, 0] = np.inf  # the global body (world −1) is ignored
    unstable = wp.full(world_count, 7, dtype=wp.int32, device=device)  # stale values must be cleared
    terminations.detect_unstable_worlds(
        to_warp(body_q, wp.transform, device), to_warp(body_qd, wp.spatial_vector, device),
        wp.array(body_world, device=device), wp.zeros(world_count, dtype=wp.vec3, device=device), CONFIG, unstable,
    )
    np.testing.assert_array_equal(unstable.numpy(), [0, 1, 0, 1, 1, 0])


def test_unstable_worlds_large(device):
    world_count, bodies_per_world = 4096, 41
    rng = np.random.default_rng(1)
    body_q = np.zeros((world_count * bodies_per_world, 7))
    body_q[:, 6] = 1.0
    body_qd = rng.normal(size=(len(body_q), 6))
    bad = rng.choice(len(body_q), 50, replace=False)
    body_qd[bad, 1] = np.nan
    body_world = np.repeat(np.arange(world_count), bodies_per_world).astype(np.int32)
    unstable = wp.empty(world_count, dtype=wp.int32, device=device)
    terminations.detect_unstable_worlds(
        to_warp(body_q, wp.transform, device), to_warp(body_qd, wp.spatial_vector, device),
        wp.array(body_world, device=device), wp.zeros(world_count, dtype=wp.vec3, device=device), CONFIG, unstable,
    )
    expected = np.zeros(world_count, dtype=np.int32)
    expected[body_world[bad]] = 1
    np.testing.assert_array_equal(unstable.numpy(), expected)
    assert from_warp(unstable).sum() == len(np.unique(body_world[bad]))
