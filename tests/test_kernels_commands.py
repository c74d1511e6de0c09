"""Command kernels against NumPy references, plus hand-checked cases."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from test_kernels_reference import (
    SIZES,
    PcgStream,
    from_warp,
    quat_from_axis_angle,
    quat_multiply,
    random_transforms,
    rotate_planar,
    stream_for,
    to_warp,
    yaw_of_quat,
)

from decplm.kernels import commands

ATOL = 2e-5


def contact_frame_commands_reference(payload_commands: np.ndarray, pl_T_cf: np.ndarray) -> np.ndarray:
    offset = pl_T_cf[..., :3]
    w_z = payload_commands[:, None, 2]
    velocity = np.stack(
        [
            payload_commands[:, None, 0] - w_z * offset[..., 1],
            payload_commands[:, None, 1] + w_z * offset[..., 0],
            np.zeros_like(offset[..., 0]),
        ],
        axis=-1,
    )
    velocity_cf = rotate_planar(-yaw_of_quat(pl_T_cf[..., 3:]), velocity)
    h = payload_commands[:, None, 3] + offset[..., 2]
    return np.stack([velocity_cf[..., 0], velocity_cf[..., 1], np.broadcast_to(w_z, h.shape), h], axis=-1)


@pytest.mark.parametrize("world_count,robot_count", SIZES)
def test_contact_frame_commands_match_reference(device, world_count, robot_count):
    rng = np.random.default_rng(world_count * 31 + robot_count)
    payload_commands = rng.uniform(-0.5, 0.5, size=(world_count, 4))
    pl_T_cf = random_transforms(rng, (world_count, robot_count))
    out = wp.empty((world_count, robot_count), dtype=wp.vec4, device=device)
    commands.compute_contact_frame_commands(to_warp(payload_commands, wp.vec4, device), to_warp(pl_T_cf, wp.transform, device), out)
    np.testing.assert_allclose(from_warp(out), contact_frame_commands_reference(payload_commands, pl_T_cf), atol=ATOL)


def test_pure_yaw_command_gives_w_cross_offset(device):
    # Contact frame at p = (0.5, -0.3, 0.2) with identity rotation, command w_z = 0.4 only:
    # v_cf = w × p = (−w_z p_y, w_z p_x, 0) = (0.12, 0.2, 0); w_cf = 0.4; h_cf = 0 + p_z = 0.2.
    pl_T_cf = np.array([[[0.5, -0.3, 0.2, 0.0, 0.0, 0.0, 1.0]]])
    out = wp.empty((1, 1), dtype=wp.vec4, device=device)
    commands.compute_contact_frame_commands(
        to_warp(np.array([[0.0, 0.0, 0.4, 0.0]]), wp.vec4, device), to_warp(pl_T_cf, wp.transform, device), out
    )
    np.testing.assert_allclose(from_warp(out)[0, 0], [0.12, 0.2, 0.4, 0.2], atol=1e-6)
    # The same frame yawed by +90°: the world-frame velocity (0.12, 0.2) reads (0.2, −0.12) in its heading.
    pl_T_cf[0, 0, 3:] = quat_from_axis_angle([0.0, 0.0, 1.0], np.pi / 2)
    commands.compute_contact_frame_commands(
        to_warp(np.array([[0.0, 0.0, 0.4, 0.0]]), wp.vec4, device), to_warp(pl_T_cf, wp.transform, device), out
    )
    np.testing.assert_allclose(from_warp(out)[0, 0], [0.2, -0.12, 0.4, 0.2], atol=1e-6)


@pytest.mark.parametrize("world_count", [1, 4096])
def test_active_commands_follow_timeline(device, world_count):
    rng = np.random.default_rng(world_count)
    timeline = commands.CommandTimeline()
    held = rng.uniform(-0.5, 0.5, size=(world_count, 4))
    episode_time = rng.uniform(0.0, 8.0, size=world_count)
    episode_time[0] = timeline.lift_start_time  # the window opens at its start time exactly
    out = wp.empty(world_count, dtype=wp.vec4, device=device)
    commands.compute_active_commands(to_warp(held, wp.vec4, device), to_warp(episode_time, float, device), timeline, out)
    expected = held.copy()
    expected[:, :3] *= (episode_time >= timeline.move_start_time)[:, None]
    expected[:, 3] *= episode_time >= timeline.lift_start_time
    np.testing.assert_allclose(from_warp(out), expected, atol=1e-7)


def sample_reference(reset_mask, seed, step, phase, sampling: commands.CommandSampling, previous):
    world_count = reset_mask.shape[0]
    stream = PcgStream(stream_for(seed, step, np.arange(world_count)))
    values = []
    for low, high in (sampling.lin_vel_x_range, sampling.lin_vel_y_range, sampling.yaw_rate_range, sampling.height_range):
        gate = stream.randf()
        value = stream.randf(low, high)
        values.append(np.where(gate < sampling.zero_probability, 0.0, value))
    sampled = np.stack(values, axis=-1)
    sampled[:, :3] *= phase >= commands.PHASE_MOVE
    sampled[:, 3] *= phase >= commands.PHASE_LIFT
    return np.where(reset_mask[:, None] != 0, sampled, previous)


@pytest.mark.parametrize("world_count", [1, 4096])
@pytest.mark.parametrize("phase", commands.PHASES)
def test_sampled_commands_match_reference(device, world_count, phase):
    rng = np.random.default_rng(phase * 7 + world_count)
    sampling = commands.CommandSampling()
    reset_mask = (rng.uniform(size=world_count) < 0.7).astype(np.int32)
    reset_mask[0] = 1
    previous = rng.uniform(5.0, 6.0, size=(world_count, 4))  # out of every range: untouched worlds show
    out = to_warp(previous, wp.vec4, device)
    step = wp.array([123], dtype=wp.int32, device=device)
    commands.sample_payload_commands(wp.array(reset_mask, device=device), 42, step, phase, sampling, out)
    result = from_warp(out)
    np.testing.assert_allclose(result, sample_reference(reset_mask, 42, 123, phase, sampling, previous), atol=1e-6)
    sampled = result[reset_mask == 1]
    if phase == commands.PHASE_PINCH:
        assert np.all(sampled == 0.0)
    if phase == commands.PHASE_LIFT:
        assert np.all(sampled[:, :3] == 0.0) and np.all(sampled[:, 3] >= 0.0)


def test_evaluation_sampling_ranges(device):
    world_count = 4096
    sampling = commands.CommandSampling.evaluation()
    out = wp.zeros(world_count, dtype=wp.vec4, device=device)
    commands.sample_payload_commands(
        wp.ones(world_count, dtype=wp.int32, device=device), 7, wp.zeros(1, dtype=wp.int32, device=device),
        commands.PHASE_MOVE, sampling, out,
    )
    result = from_warp(out)
    assert np.all(np.abs(result[:, :3]) <= 0.4) and np.all((result[:, 3] >= 0.1) & (result[:, 3] <= 0.3))
    assert np.all(result != 0.0)  # evaluation never zeroes a component
    # Uniform on [-0.4, 0.4]: mean 0, std 0.8/sqrt(12); 4096 draws put the sample mean within ~0.02.
    np.testing.assert_allclose(result[:, 0].mean(), 0.0, atol=0.02)
    np.testing.assert_allclose(result[:, 0].std(), 0.8 / np.sqrt(12.0), rtol=0.05)


def integrate_reference(active, rest_height, dt, target, lift_rate=0.0):
    yaw = yaw_of_quat(target[:, 3:])
    velocity = rotate_planar(yaw, np.stack([active[:, 0], active[:, 1], np.zeros(len(active))], axis=-1))
    out = target.copy()
    out[:, :2] += velocity[:, :2] * dt
    goal = rest_height + active[:, 3]
    out[:, 2] = goal if lift_rate == 0.0 else target[:, 2] + np.clip(goal - target[:, 2], -lift_rate * dt, lift_rate * dt)
    out[:, 3:] = quat_multiply(quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), active[:, 2] * dt), target[:, 3:])
    return out


@pytest.mark.parametrize("world_count, lift_rate", [(1, 0.0), (4096, 0.0), (4096, 0.15)])
def test_integrated_target_payload_pose_matches_reference(device, world_count, lift_rate):
    rng = np.random.default_rng(world_count + 5)
    active = rng.uniform(-0.4, 0.4, size=(world_count, 4))
    rest_height = rng.uniform(0.2, 0.5, size=world_count)
    # Level payloads with a random yaw, as at the start of an episode; heights around the commanded one, so a
    # rate-limited target meets both cases (within one step of its goal, and farther).
    target = np.zeros((world_count, 7))
    target[:, :2] = rng.uniform(-2.0, 2.0, size=(world_count, 2))
    target[:, 2] = rest_height + active[:, 3] + rng.uniform(-0.01, 0.01, size=world_count)
    target[:, 3:] = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), rng.uniform(-np.pi, np.pi, size=world_count))
    out = to_warp(target, wp.transform, device)
    commands.integrate_target_payload_poses(
        to_warp(active, wp.vec4, device), to_warp(rest_height, float, device), 0.02, out, lift_rate=lift_rate
    )
    result = from_warp(out)
    expected = integrate_reference(active, rest_height, 0.02, target, lift_rate)
    np.testing.assert_allclose(result[:, :3], expected[:, :3], atol=ATOL)
    # q and −q are the same rotation.
    sign = np.sign(np.sum(result[:, 3:] * expected[:, 3:], axis=-1, keepdims=True))
    np.testing.assert_allclose(result[:, 3:] * sign, expected[:, 3:], atol=ATOL)


def test_constant_command_circles_back(device):
    # A pure yaw rate w for 2π/w seconds with v = (v, 0) traces a full circle: back to the start pose.
    yaw_rate, speed, dt = 0.4, 0.3, 0.001
    steps = int(round(2.0 * np.pi / yaw_rate / dt))
    target = wp.array([wp.transform(wp.vec3(1.0, 2.0, 0.3), wp.quat_identity())], dtype=wp.transform, device=device)
    active = to_warp(np.array([[speed, 0.0, yaw_rate, 0.1]]), wp.vec4, device)
    rest = to_warp(np.array([0.3]), float, device)
    for _ in range(steps):
        commands.integrate_target_payload_poses(active, rest, dt, target)
    pose = from_warp(target)[0]
    # Euler integration of a circle of radius v/w = 0.75 m drifts by O(dt · v) per revolution.
    np.testing.assert_allclose(pose[:2], [1.0, 2.0], atol=5e-3)
    np.testing.assert_allclose(pose[2], 0.4, atol=1e-6)


def test_target_height_ramps_at_the_lift_rate(device):
    """From rest, a 0.3 m command: the target height rises 0.15 m/s · t, reaches rest + 0.3 at 2 s and stays."""
    dt, rate = 0.02, 0.15
    target = wp.array([wp.transform(wp.vec3(0.0, 0.0, 0.35), wp.quat_identity())], dtype=wp.transform, device=device)
    active = to_warp(np.array([[0.0, 0.0, 0.0, 0.3]]), wp.vec4, device)
    rest = to_warp(np.array([0.35]), float, device)
    heights = []
    for _ in range(150):
        commands.integrate_target_payload_poses(active, rest, dt, target, lift_rate=rate)
        heights.append(from_warp(target)[0, 2] - 0.35)
    t = dt * np.arange(1, 151)
    np.testing.assert_allclose(heights, np.minimum(rate * t, 0.3), atol=1e-5)
    with pytest.raises(ValueError, match="lift_rate"):
        commands.integrate_target_payload_poses(active, rest, dt, target, lift_rate=-1.0)
    with pytest.raises(ValueError, match="lift_rate"):
        commands.CommandTimeline(lift_rate=-0.1)


def test_reset_target_payload_poses(device):
    rng = np.random.default_rng(3)
    payload = random_transforms(rng, (8,))
    target = random_transforms(rng, (8,))
    mask = np.array([1, 0, 1, 0, 0, 1, 1, 0], dtype=np.int32)
    out = to_warp(target, wp.transform, device)
    commands.reset_target_payload_poses(wp.array(mask, device=device), to_warp(payload, wp.transform, device), out)
    np.testing.assert_allclose(from_warp(out), np.where(mask[:, None] == 1, payload, target), atol=1e-7)


def test_target_stays_on_its_leash(device):
    """A payload that stands still under a 0.4 m/s, 0.4 rad/s command for 9 s: without the leash the target runs
    3.6 m and 3.6 rad away; with it, it stops 0.25 m and 0.25 rad ahead and keeps pointing along the command."""
    dt, steps = 0.02, 450
    start = np.array([[1.0, -0.5, 0.3, *quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), 0.7)]])
    payload = to_warp(start, wp.transform, device)
    active = to_warp(np.array([[0.4, 0.0, 0.4, 0.0]]), wp.vec4, device)
    rest = to_warp(np.array([0.3]), float, device)
    free = to_warp(start, wp.transform, device)
    leashed = to_warp(start, wp.transform, device)
    gaps, yaw_gaps = [], []
    for _ in range(steps):
        commands.integrate_target_payload_poses(active, rest, dt, free)
        commands.integrate_target_payload_poses(active, rest, dt, leashed, 0.0, payload, 0.25, 0.25)
        pose = from_warp(leashed)[0]
        gaps.append(np.linalg.norm(pose[:2] - start[0, :2]))
        yaw_gaps.append(np.angle(np.exp(1j * (yaw_of_quat(pose[None, 3:])[0] - 0.7))))
    free_pose = from_warp(free)[0]
    free_yaw = yaw_of_quat(free_pose[None, 3:])[0]
    assert np.linalg.norm(free_pose[:2] - start[0, :2]) > 1.0 and abs(np.angle(np.exp(1j * (free_yaw - 0.7)))) > 0.5
    assert max(gaps) == pytest.approx(0.25, abs=1e-5) and gaps[-1] == pytest.approx(0.25, abs=1e-5)
    assert max(yaw_gaps) == pytest.approx(0.25, abs=1e-5) and yaw_gaps[-1] == pytest.approx(0.25, abs=1e-5)
    # Below the leash the target moves as the free one does: the first step is the same.
    np.testing.assert_allclose(gaps[0], 0.4 * dt, atol=1e-6)
    # The height is not leashed: z stays where the command puts it, and a level payload's target stays level.
    np.testing.assert_allclose(from_warp(leashed)[0, 2], 0.3, atol=1e-6)
    np.testing.assert_allclose(from_warp(leashed)[0, 3:5], 0.0, atol=1e-6)


def test_leash_is_checked(device):
    target = wp.array([wp.transform_identity()], dtype=wp.transform, device=device)
    active = to_warp(np.zeros((1, 4)), wp.vec4, device)
    rest = to_warp(np.array([0.0]), float, device)
    with pytest.raises(ValueError, match="needs payload_poses"):
        commands.integrate_target_payload_poses(active, rest, 0.02, target, 0.0, None, 0.25)
    with pytest.raises(ValueError, match="lead_distance and lead_yaw"):
        commands.integrate_target_payload_poses(active, rest, 0.02, target, 0.0, target, 0.0)
    with pytest.raises(ValueError, match="target_lead_distance"):
        commands.CommandTimeline(target_lead_yaw=-1.0)
