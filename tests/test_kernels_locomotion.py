"""Locomotion kernels against NumPy references (exact PCG streams for the random ones), on (world, robot) arrays."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from test_kernels_reference import (
    PcgStream,
    from_warp,
    quat_from_axis_angle,
    quat_rotate,
    quat_rotate_inv,
    random_quats,
    random_transforms,
    stream_for,
    to_warp,
    transform_multiply,
    transform_point,
)

from decplm.errors import DecplmError
from decplm.kernels import locomotion as L

SIZES = [(1, 1), (5, 3), (300, 2)]
STEP = 17


def counter(device, step=STEP):
    return wp.array([step], dtype=wp.int32, device=device)


def spatial(rng, shape, scale=1.0):
    return rng.normal(scale=scale, size=(*shape, 6))


@pytest.mark.parametrize("world_count,robot_count", SIZES)
def test_observations_match_reference(device, world_count, robot_count):
    rng = np.random.default_rng(world_count + robot_count)
    W, R = world_count, robot_count
    poses = random_transforms(rng, (W, R))
    velocities = spatial(rng, (W, R))
    q = rng.normal(size=(W, R, 18))
    qd = rng.normal(size=(W, R, 18))
    nominal = rng.normal(size=18)
    commands = rng.uniform(-1, 1, size=(W, R, 3))
    last = rng.normal(size=(W, R, 12))
    contact = rng.integers(0, 2, size=(W, R, 4)).astype(np.int32)
    qd[0, 0, 3] = np.nan  # a non-finite input is written as 0
    obs = wp.zeros((W, R, 54), dtype=float, device=device)
    critic = wp.zeros((W, R, 59), dtype=float, device=device)
    L.assemble_locomotion_observations(
        to_warp(poses, wp.transform, device), to_warp(velocities, wp.spatial_vector, device), to_warp(q, float, device),
        to_warp(qd, float, device), to_warp(nominal, float, device), to_warp(commands, wp.vec3, device),
        to_warp(last, float, device), wp.array(contact, dtype=wp.int32, device=device), obs, critic,
    )
    rot = poses[..., 3:]
    expected = np.concatenate(
        [
            quat_rotate_inv(rot, velocities[..., :3]),
            quat_rotate_inv(rot, velocities[..., 3:]),
            quat_rotate_inv(rot, np.broadcast_to([0.0, 0.0, -1.0], rot[..., :3].shape)),
            commands,
            q[..., :12] - nominal[:12],
            np.nan_to_num(qd[..., :12], nan=0.0),
            last,
            q[..., 12:] - nominal[12:],
            poses[..., 2:3],
            contact,
        ],
        axis=-1,
    )
    assert expected.shape[-1] == L.CRITIC_SIZE == 59 and L.OBSERVATION_SIZE == 54
    np.testing.assert_allclose(from_warp(critic), expected, atol=2e-5)
    np.testing.assert_allclose(from_warp(obs), expected[..., :54], atol=2e-5)
    assert [n for n, _ in L.OBSERVATION_FIELDS][-1] == "arm_joint_pos"


@pytest.mark.parametrize("world_count,robot_count", SIZES)
def test_commands_drawn_at_reset_and_period(device, world_count, robot_count):
    rng = np.random.default_rng(1)
    W, R = world_count, robot_count
    reset = (rng.uniform(size=W) < 0.5).astype(np.int32)
    period = 10
    episode_step = rng.choice([0, 5, 10, 20], size=W).astype(np.int32)
    config = L.VelocityCommandConfig(lin_vel_x=0.4, lin_vel_y=0.3, ang_vel_z=0.2, standing_probability=0.3, resample_time=period * 0.02)
    parameters = config.parameters(0.02)
    assert parameters[4] == period
    old = rng.normal(size=(W, R, 3))
    commands = to_warp(old, wp.vec3, device)
    L.sample_velocity_commands(
        wp.array(reset, dtype=wp.int32, device=device), wp.array(episode_step, dtype=wp.int32, device=device),
        wp.array(parameters, dtype=float, device=device), 5, counter(device), commands,
    )
    s = PcgStream(stream_for(5, STEP, np.arange(W * R)))
    vx, vy, wz, u = s.randf(-0.4, 0.4), s.randf(-0.3, 0.3), s.randf(-0.2, 0.2), s.randf()
    drawn = np.where((u < 0.3)[:, None], 0.0, np.stack([vx, vy, wz], -1)).reshape(W, R, 3)
    draw = (reset == 1) | ((episode_step > 0) & (episode_step % period == 0))
    expected = np.where(draw[:, None, None], drawn, old)
    np.testing.assert_allclose(from_warp(commands), expected, atol=1e-6)


def test_foot_contacts_and_air_time(device):
    geometry = L.FootGeometry()
    # Three bodies: a foot on the ground, one in the air, one just landing after 0.3 s in the air.
    offset = np.array(geometry.offset)
    heights = np.array([geometry.radius, 0.1, geometry.radius + 0.001])
    body_q = np.zeros((3, 7))
    body_q[:, 6] = 1.0
    body_q[:, 2] = heights - offset[2]
    body_q[:, 0] = -offset[0]
    foot_body = np.array([[[0, 1, 2, 1]]], dtype=np.int32)
    air = np.array([[[0.0, 0.2, 0.3, 0.0]]])
    contact = wp.zeros((1, 1, 4), dtype=wp.int32, device=device)
    air_w = to_warp(air, float, device)
    last = wp.zeros((1, 1, 4), dtype=float, device=device)
    first = wp.zeros((1, 1, 4), dtype=wp.int32, device=device)
    L.update_foot_contacts(to_warp(body_q, wp.transform, device), wp.array(foot_body, dtype=wp.int32, device=device), geometry, 0.02, contact, air_w, last, first)
    np.testing.assert_array_equal(contact.numpy()[0, 0], [1, 0, 1, 0])
    np.testing.assert_allclose(air_w.numpy()[0, 0], [0.0, 0.22, 0.0, 0.02], atol=1e-6)
    np.testing.assert_array_equal(first.numpy()[0, 0], [0, 0, 1, 0])
    np.testing.assert_allclose(last.numpy()[0, 0], [0.0, 0.0, 0.3, 0.0], atol=1e-6)


def test_leg_torques_are_clipped_pd(device):
    """The legs' torque estimate is the PD estimate over each robot's first 12 joints (the arm's 6 after them unread)."""
    from decplm.kernels.actuation import estimate_pd_torques

    rng = np.random.default_rng(2)
    targets, q, qd = rng.normal(size=(4, 2, 12)), rng.normal(size=(4, 2, 18)), rng.normal(size=(4, 2, 18))
    kp, kd, limit = rng.uniform(20, 60, 12), rng.uniform(0.5, 2, 12), rng.uniform(5, 30, 12)
    out = wp.zeros((4, 2, 12), dtype=float, device=device)
    f = lambda a: to_warp(a, float, device)
    per_leg = lambda a: f(np.broadcast_to(a, (4, 2, 12)).copy())
    estimate_pd_torques(f(targets), f(q), f(qd), per_leg(kp), per_leg(kd), per_leg(limit), out)
    expected = np.clip(kp * (targets - q[..., :12]) - kd * qd[..., :12], -limit, limit)
    np.testing.assert_allclose(from_warp(out), expected, rtol=1e-5, atol=1e-4)
    assert (np.abs(expected) == limit).any()  # the clip is exercised


@pytest.mark.parametrize("world_count,robot_count", SIZES)
def test_reward_terms_match_reference(device, world_count, robot_count):
    rng = np.random.default_rng(3 + world_count)
    W, R = world_count, robot_count
    config = L.LocomotionRewardConfig(standing_feet_up=0.5)  # off by default; on here so that it is checked
    dt = 0.02
    poses = random_transforms(rng, (W, R))
    velocities = spatial(rng, (W, R), 0.5)
    commands = rng.uniform(-1, 1, size=(W, R, 3))
    commands[0, 0, :2] = 0.01  # below the air-time command threshold
    commands[-1, -1] = [0.05, -0.05, 0.08]  # a command to stand
    qd, qd_prev = rng.normal(size=(W, R, 18)), rng.normal(size=(W, R, 18))
    torques = rng.normal(scale=5, size=(W, R, 12))
    actions, last = rng.normal(size=(W, R, 12)), rng.normal(size=(W, R, 12))
    last_air = rng.uniform(0, 1, size=(W, R, 4))
    first = rng.integers(0, 2, size=(W, R, 4)).astype(np.int32)
    contact = rng.integers(0, 2, size=(W, R, 4)).astype(np.int32)
    contact[-1, -1] = [1, 0, 0, 1]
    q = rng.normal(scale=0.1, size=(W, R, 18))
    nominal = rng.normal(scale=0.1, size=18)
    lin_sum0, ang_sum0 = rng.uniform(size=(W, R)), rng.uniform(size=(W, R))
    terms = wp.zeros((W, R, L.TERM_COUNT), dtype=float, device=device)
    total = wp.zeros((W, R), dtype=float, device=device)
    lin_sum, ang_sum = to_warp(lin_sum0, float, device), to_warp(ang_sum0, float, device)
    f = lambda a: to_warp(a, float, device)
    L.compute_locomotion_reward_terms(
        to_warp(poses, wp.transform, device), to_warp(velocities, wp.spatial_vector, device), to_warp(commands, wp.vec3, device),
        f(qd), f(qd_prev), f(torques), f(actions), f(last), f(last_air), wp.array(first, dtype=wp.int32, device=device),
        wp.array(contact, dtype=wp.int32, device=device), f(q), f(nominal), wp.array(config.weights(), dtype=float, device=device),
        config, dt, terms, total, lin_sum, ang_sum,
    )
    rot = poses[..., 3:]
    v = quat_rotate_inv(rot, velocities[..., :3])
    w = quat_rotate_inv(rot, velocities[..., 3:])
    g = quat_rotate_inv(rot, np.broadcast_to([0.0, 0.0, -1.0], v.shape))
    e = commands - np.concatenate([v[..., :2], w[..., 2:3]], -1)
    moving = np.linalg.norm(commands[..., :2], axis=-1) > config.feet_air_time_min_command
    standing = (np.linalg.norm(commands[..., :2], axis=-1) <= 0.1) & (np.abs(commands[..., 2]) <= 0.1)
    assert standing[-1, -1]
    values = {
        "track_lin_vel_xy": np.exp(-(e[..., 0] ** 2 + e[..., 1] ** 2) / 0.25),
        "track_ang_vel_z": np.exp(-(e[..., 2] ** 2) / 0.25),
        "lin_vel_z": -v[..., 2] ** 2,
        "ang_vel_xy": -(w[..., 0] ** 2 + w[..., 1] ** 2),
        "joint_torques": -(torques**2).sum(-1),
        "joint_accelerations": -((((qd - qd_prev) / dt)[..., :12]) ** 2).sum(-1),
        "action_rate": -((actions - last) ** 2).sum(-1),
        "feet_air_time": np.where(moving, ((last_air - 0.5) * first).sum(-1), 0.0),
        "flat_orientation": -(g[..., 0] ** 2 + g[..., 1] ** 2),
        "base_height": -((poses[..., 2] - config.base_height_target) ** 2),
        "hip_deviation": -((q[..., [0, 3, 6, 9]] - nominal[[0, 3, 6, 9]]) ** 2).sum(-1),  # abduction joints only
        "standing_feet_up": np.where(standing, -(1 - contact).sum(-1), 0.0),
    }
    expected = np.stack([getattr(config, n) * values[n] * dt for n in L.TERM_NAMES], -1)
    np.testing.assert_allclose(from_warp(terms), expected, rtol=2e-4, atol=1e-6)
    assert from_warp(terms)[-1, -1, L.TERM_NAMES.index("standing_feet_up")] == pytest.approx(-0.5 * 2 * dt)
    np.testing.assert_allclose(from_warp(total), np.maximum(expected.sum(-1), 0.0), rtol=2e-4, atol=1e-5)
    if W * R > 16:
        assert (expected.sum(-1) < 0).any() and (expected.sum(-1) > 0).any()  # both sides of the clip are exercised
    np.testing.assert_allclose(from_warp(lin_sum), lin_sum0 + 0.5 * (e[..., 0] ** 2 + e[..., 1] ** 2), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(from_warp(ang_sum), ang_sum0 + e[..., 2] ** 2, rtol=1e-5, atol=1e-6)


def test_reward_of_non_finite_state_is_zero(device):
    config = L.LocomotionRewardConfig()
    z = lambda shape, dtype=float: wp.zeros(shape, dtype=dtype, device=device)
    poses = np.array([[[np.nan, 0, 0, 0, 0, 0, 1]]])
    velocities = np.full((1, 1, 6), np.nan)
    terms, total = z((1, 1, L.TERM_COUNT)), z((1, 1))
    L.compute_locomotion_reward_terms(
        to_warp(poses, wp.transform, device), to_warp(velocities, wp.spatial_vector, device), z((1, 1), wp.vec3),
        z((1, 1, 18)), z((1, 1, 18)), z((1, 1, 12)), z((1, 1, 12)), z((1, 1, 12)), z((1, 1, 4)), z((1, 1, 4), wp.int32),
        z((1, 1, 4), wp.int32), z((1, 1, 18)), z(18), wp.array(config.weights(), dtype=float, device=device), config, 0.02, terms, total, z((1, 1)), z((1, 1)),
    )
    assert np.isfinite(terms.numpy()).all() and np.isfinite(total.numpy()).all()


def test_terminations(device):
    config = L.LocomotionTerminationConfig(episode_length=1.0)
    dt = 0.02
    up = np.array([0, 0, 0, 1.0])
    tipped = quat_from_axis_angle(np.array([1.0, 0, 0]), np.array(1.2))
    # worlds: standing; tipped over; trunk on the ground; at its time limit; unstable; NaN pose
    positions = [[0, 0, 0.3], [0, 0, 0.3], [0, 0, 0.05], [0, 0, 0.3], [0, 0, 0.3], [np.nan, 0, 0.3]]
    rotations = [up, tipped, up, up, up, up]
    poses = np.array([[[*p, *q]] for p, q in zip(positions, rotations)])
    episode_step = np.array([3, 3, 3, 49, 3, 3], dtype=np.int32)
    unstable = np.array([0, 0, 0, 0, 1, 0], dtype=np.int32)
    W = len(positions)
    lin, ang = np.full((W, 1), 4.0), np.full((W, 1), 1.0)
    z = lambda shape, dtype=float: wp.zeros(shape, dtype=dtype, device=device)
    out = dict(terminated=z(W, wp.bool), truncated=z(W, wp.bool), reset_mask=z(W, wp.int32), solver=z(W + 1, wp.bool))
    stats = dict(fell=z(W), lin=z(W), ang=z(W), steps=z(W))
    steps_w = wp.array(episode_step, dtype=wp.int32, device=device)
    lin_w, ang_w = to_warp(lin, float, device), to_warp(ang, float, device)
    trunk = wp.transform(wp.vec3(0.0, 0.0, 0.0), wp.quat_identity())
    L.compute_locomotion_terminations(
        to_warp(poses, wp.transform, device), trunk, (0.19, 0.05, 0.057), wp.array(unstable, dtype=wp.int32, device=device),
        steps_w, config, dt, lin_w, ang_w, out["terminated"], out["truncated"], out["reset_mask"], out["solver"],
        stats["fell"], stats["lin"], stats["ang"], stats["steps"],
    )
    np.testing.assert_array_equal(out["terminated"].numpy(), [0, 1, 1, 0, 1, 1])
    np.testing.assert_array_equal(out["truncated"].numpy(), [0, 0, 0, 1, 0, 0])
    np.testing.assert_array_equal(out["reset_mask"].numpy(), [0, 1, 1, 1, 1, 1])
    np.testing.assert_array_equal(out["solver"].numpy()[:W], [0, 1, 1, 1, 1, 1])
    np.testing.assert_array_equal(steps_w.numpy(), [4, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(stats["steps"].numpy(), [4, 4, 4, 50, 4, 4])
    np.testing.assert_allclose(stats["lin"].numpy(), np.sqrt(4.0 / stats["steps"].numpy()), rtol=1e-6)
    np.testing.assert_allclose(stats["ang"].numpy(), np.sqrt(1.0 / stats["steps"].numpy()), rtol=1e-6)
    np.testing.assert_allclose(lin_w.numpy()[:, 0], [4, 0, 0, 0, 0, 0])


@pytest.mark.parametrize("world_count,robot_count", SIZES)
def test_arm_disturbance_matches_reference(device, world_count, robot_count):
    rng = np.random.default_rng(4)
    W, R = world_count, robot_count
    config = L.ArmDisturbanceConfig(hold_time=0.04, folded_probability=0.3)  # draw probability 0.5
    dt = 0.02
    nominal, lower, upper = rng.uniform(-0.5, 0.5, 6), np.full(6, -1.5), np.full(6, 1.5)
    reset = (rng.uniform(size=W) < 0.3).astype(np.int32)
    goals0, targets0 = rng.uniform(-1, 1, (W, R, 6)), rng.uniform(-1, 1, (W, R, 6))
    goals, targets = to_warp(goals0, float, device), to_warp(targets0, float, device)
    f = lambda a: to_warp(a, float, device)
    L.update_arm_disturbance(
        wp.array(reset, dtype=wp.int32, device=device), f(nominal), f(lower), f(upper), config, dt, 9, counter(device), goals, targets
    )
    s = PcgStream(stream_for(9, STEP, np.arange(W * R)))
    draw, folded = s.randf() < 0.5, s.randf() < 0.3
    u = np.stack([s.randf() for _ in range(6)], -1)
    low = nominal - config.range_fraction * (nominal - lower)
    high = nominal + config.range_fraction * (upper - nominal)
    new_goal = np.where(folded[:, None], nominal, low + u * (high - low)).reshape(W, R, 6)
    reset_b = np.repeat(reset == 1, R)
    redraw = (reset_b | draw).reshape(W, R, 1)
    goal = np.where(redraw, new_goal, goals0)
    start = np.where(reset_b.reshape(W, R, 1), nominal, targets0)
    step = config.max_speed * dt
    np.testing.assert_allclose(from_warp(goals), goal, atol=1e-6)
    np.testing.assert_allclose(from_warp(targets), start + np.clip(goal - start, -step, step), atol=1e-6)
    assert (new_goal >= low - 1e-6).all() and (new_goal <= high + 1e-6).all()


@pytest.mark.parametrize("world_count,robot_count", SIZES)
def test_pushes_match_reference_and_apply(device, world_count, robot_count):
    rng = np.random.default_rng(5)
    W, R = world_count, robot_count
    config = L.PushConfig(pad_force_hold_time=0.04, push_interval=0.04)
    reset = (rng.uniform(size=W) < 0.3).astype(np.int32)
    forces0 = rng.normal(size=(W, R, 3))
    forces, kicks = to_warp(forces0, wp.vec3, device), wp.zeros((W, R), dtype=wp.vec3, device=device)
    L.update_pushes(wp.array(reset, dtype=wp.int32, device=device), config, 0.02, 11, counter(device), forces, kicks)
    s = PcgStream(stream_for(11, STEP, np.arange(W * R)))
    F, P = config.pad_force, config.push_velocity
    force = np.stack([s.randf(-F, F) for _ in range(3)], -1)
    on, draw = s.randf() < 0.5, s.randf() < 0.5
    kick = np.stack([s.randf(-P, P), s.randf(-P, P), np.zeros(W * R)], -1)
    push = s.randf() < 0.5
    reset_b = np.repeat(reset == 1, R)
    expected_force = np.where(reset_b[:, None], 0.0, np.where(draw[:, None], np.where(on[:, None], force, 0.0), forces0.reshape(-1, 3)))
    expected_kick = np.where((push & ~reset_b)[:, None], kick, 0.0)
    np.testing.assert_allclose(from_warp(forces).reshape(-1, 3), expected_force, atol=1e-5)
    np.testing.assert_allclose(from_warp(kicks).reshape(-1, 3), expected_kick, atol=1e-6)
    # apply: forces land in body_f of the pad bodies, kicks add to the root velocities
    pad_body = (np.arange(W * R) * 2 + 1).reshape(W, R).astype(np.int32)
    root_qd = (np.arange(W * R) * 6).reshape(W, R).astype(np.int32)
    body_f = wp.zeros(2 * W * R, dtype=wp.spatial_vector, device=device)
    qd0 = rng.normal(size=6 * W * R)
    qd = to_warp(qd0, float, device)
    L.apply_pushes(forces, kicks, wp.array(pad_body, dtype=wp.int32, device=device), wp.array(root_qd, dtype=wp.int32, device=device), body_f, qd)
    f = body_f.numpy().reshape(-1, 2, 6)
    np.testing.assert_allclose(f[:, 1, :3], expected_force, atol=1e-5)
    assert (f[:, 0] == 0).all() and (f[:, 1, 3:] == 0).all()
    np.testing.assert_allclose(qd.numpy().reshape(-1, 6), qd0.reshape(-1, 6) + np.concatenate([expected_kick, np.zeros((W * R, 3))], -1), atol=1e-5)


def test_actions_targets_and_last_actions(device):
    rng = np.random.default_rng(6)
    W, R = 3, 2
    actions = rng.normal(size=(W, R, 12)) * 3
    actions[0, 0, 0] = np.nan
    arm = rng.normal(size=(W, R, 6))
    nominal = rng.normal(size=18)
    start = (np.arange(W * R) * 25 + 7).reshape(W, R).astype(np.int32)
    targets = wp.zeros((W, R, 12), dtype=float, device=device)
    flat0 = rng.normal(size=W * R * 25)
    flat = to_warp(flat0, float, device)
    L.apply_locomotion_actions(
        to_warp(actions, float, device), to_warp(arm, float, device), to_warp(nominal, float, device), 0.25, 2.0,
        wp.array(start, dtype=wp.int32, device=device), targets, flat,
    )
    legs = nominal[:12] + 0.25 * np.clip(np.nan_to_num(actions, nan=0.0), -2, 2)
    np.testing.assert_allclose(from_warp(targets), legs, atol=1e-6)
    expected = flat0.copy()
    for w in range(W):
        for r in range(R):
            expected[start[w, r] : start[w, r] + 18] = np.concatenate([legs[w, r], arm[w, r]])
    np.testing.assert_allclose(flat.numpy(), expected, atol=1e-6)
    last = wp.zeros((W, R, 12), dtype=float, device=device)
    L.update_last_actions(to_warp(actions, float, device), wp.array([0, 1, 0], dtype=wp.int32, device=device), last)
    exp_last = np.nan_to_num(actions, nan=0.0)
    exp_last[1] = 0.0
    np.testing.assert_allclose(from_warp(last), exp_last, atol=1e-6)


def test_reset_robot_states_matches_reference(device):
    W, R = 4, 2
    reset = np.array([1, 0, 1, 0], dtype=np.int32)
    nominal = np.linspace(-1, 1, 18)
    coords = 25 * R
    root_q = (np.arange(W)[:, None] * coords + np.arange(R) * 25).astype(np.int32)
    root_qd = (np.arange(W)[:, None] * 24 * R + np.arange(R) * 24).astype(np.int32)
    q0, qd0 = np.full(W * coords, 5.0), np.full(W * 24 * R, 5.0)
    q, qd = to_warp(q0, float, device), to_warp(qd0, float, device)
    L.reset_robot_states(
        wp.array(reset, dtype=wp.int32, device=device), to_warp(nominal, float, device), 0.33, 0.5, 3.0, 0.05, 13,
        counter(device), wp.array(root_q, dtype=wp.int32, device=device), wp.array(root_qd, dtype=wp.int32, device=device),
        wp.array(root_q + 7, dtype=wp.int32, device=device), wp.array(root_qd + 6, dtype=wp.int32, device=device), q, qd,
    )
    s = PcgStream(stream_for(13, STEP, np.arange(W * R)))
    x, y, yaw = s.randf(-0.5, 0.5), s.randf(-0.5, 0.5), s.randf(-3.0, 3.0)
    noise = np.stack([s.randf(-0.05, 0.05) for _ in range(18)], -1)
    rotation = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), yaw)
    expected_q, expected_qd = q0.copy(), qd0.copy()
    for w in range(W):
        for r in range(R):
            if not reset[w]:
                continue
            i = w * R + r
            joints = nominal + np.where(np.arange(18) < 12, noise[i], 0.0)
            expected_q[root_q[w, r] : root_q[w, r] + 25] = np.concatenate([[x[i], y[i], 0.33], rotation[i], joints])
            expected_qd[root_qd[w, r] : root_qd[w, r] + 24] = 0.0
    np.testing.assert_allclose(q.numpy(), expected_q, atol=1e-5)
    np.testing.assert_allclose(qd.numpy(), expected_qd, atol=0)


def test_reset_foot_state_and_step_counter(device):
    air = wp.full((2, 1, 4), 0.5, dtype=float, device=device)
    last = wp.full((2, 1, 4), 0.7, dtype=float, device=device)
    first = wp.full((2, 1, 4), 1, dtype=wp.int32, device=device)
    L.reset_foot_state(wp.array([0, 1], dtype=wp.int32, device=device), air, last, first)
    np.testing.assert_allclose(air.numpy()[:, 0, 0], [0.5, 0.0])
    np.testing.assert_allclose(last.numpy()[:, 0, 0], [0.7, 0.0])
    np.testing.assert_array_equal(first.numpy()[:, 0, 0], [1, 0])
    c = counter(device, 41)
    L.advance_step_counter(c)
    assert c.numpy()[0] == 42


def test_reward_config_weights_follow_isaac_lab_go2_flat():
    weights = dict(zip(L.TERM_NAMES, L.LocomotionRewardConfig().weights()))
    assert weights["track_lin_vel_xy"] == 1.5 and weights["track_ang_vel_z"] == 0.75
    assert weights["flat_orientation"] == 2.5 and weights["feet_air_time"] == 0.25
    assert np.isclose(weights["joint_torques"], 2e-4) and np.isclose(weights["joint_accelerations"], 2.5e-7)


# Unused helpers from the reference module are imported for the quaternion maths above.
_ = (quat_rotate, random_quats, transform_multiply, transform_point)


@pytest.mark.parametrize("world_count,robot_count", SIZES)
def test_pinch_load_draws_at_reset_swings_loaded_arms_then_ramps_the_load(device, world_count, robot_count):
    rng = np.random.default_rng(6)
    W, R = world_count, robot_count
    dt = 0.02
    config = L.PinchLoadConfig(probability=0.5, ramp_time=0.08, arrival_tolerance=0.05)  # ramp 0.25 a step
    arm = L.ArmDisturbanceConfig(max_speed=5.0)  # 0.1 rad a step
    nominal, lower, upper = rng.uniform(-0.3, 0.3, 6), np.full(6, -1.0), np.full(6, 0.8)
    pose = np.asarray(config.arm_pose)
    f = lambda a: to_warp(a, float, device)
    loaded = wp.zeros((W, R), dtype=wp.int32, device=device)
    goals, targets = wp.zeros((W, R, 6), dtype=float, device=device), wp.zeros((W, R, 6), dtype=float, device=device)
    load, scale = wp.zeros((W, R), dtype=wp.vec3, device=device), wp.zeros((W, R), dtype=float, device=device)
    arm_targets0 = rng.uniform(-1, 1, (W, R, 6))
    arm_targets = f(arm_targets0)

    def update(reset, step):
        L.update_pinch_load(
            wp.array(reset, dtype=wp.int32, device=device), f(nominal), f(lower), f(upper), f(pose), config, arm, dt, 13,
            counter(device, step), loaded, goals, load, scale, targets, arm_targets,
        )

    update(np.ones(W, dtype=np.int32), STEP)
    s = PcgStream(stream_for(13, STEP, np.arange(W * R)))
    on = s.randf() < 0.5
    offsets = np.stack([s.randf(-config.arm_pose_spread, config.arm_pose_spread) for _ in range(6)], -1)
    back, side, down = s.randf(*config.back), s.randf(-config.side, config.side), s.randf(*config.down)
    goal = np.clip(pose + offsets, lower, upper)
    np.testing.assert_array_equal(from_warp(loaded).ravel(), on.astype(np.int32))
    np.testing.assert_allclose(from_warp(goals).reshape(-1, 6), goal, atol=1e-6)
    np.testing.assert_allclose(from_warp(load).reshape(-1, 3), np.stack([-back, side, -down], -1), atol=1e-4)
    assert (from_warp(scale) == 0).all()
    assert (goal[:, 1] > 0.5).all() and (goal[:, 1] <= 0.8).all()  # J2 clamped to the upper limit
    # Loaded arms restart folded; the others' targets are the random arm motion's, untouched.
    expected = np.where(on[:, None], nominal, arm_targets0.reshape(-1, 6))
    np.testing.assert_allclose(from_warp(arm_targets).reshape(-1, 6), expected, atol=1e-6)
    if W * R > 1:
        assert 0 < on.sum() < W * R

    # Between resets a loaded arm moves 0.1 rad a step towards its goal, whatever the random motion wrote; the load
    # rises a quarter a step once the target is within 0.05 rad, up to all of it.
    own, rising = np.where(on[:, None], nominal, 0.0), np.zeros(W * R)
    for k in range(1, 25):
        scrambled = rng.uniform(-1, 1, (W, R, 6))
        arm_targets.assign(scrambled.astype(np.float32))
        update(np.zeros(W, dtype=np.int32), STEP + k)
        own = own + np.clip(goal - own, -0.1, 0.1)
        arrived = on & (np.abs(goal - own).max(-1) <= 0.05)
        rising = np.where(arrived, np.minimum(rising + 0.25, 1.0), rising)
        np.testing.assert_allclose(from_warp(arm_targets).reshape(-1, 6), np.where(on[:, None], own, scrambled.reshape(-1, 6)), atol=1e-5)
        np.testing.assert_allclose(from_warp(scale).ravel(), rising, atol=1e-6)
    assert (rising[on] == 1.0).all() and (rising[~on] == 0.0).all()

    # The load turns with the base's heading and adds to the random pad force.
    yaw = rng.uniform(-np.pi, np.pi, (W, R))
    poses = np.zeros((W, R, 7))
    poses[..., 3:] = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), yaw)
    random_force = rng.normal(size=(W, R, 3))
    applied = wp.zeros((W, R), dtype=wp.vec3, device=device)
    L.compose_pad_forces(to_warp(random_force, wp.vec3, device), load, scale, to_warp(poses, wp.transform, device), applied)
    full = from_warp(load) * from_warp(scale)[..., None]
    c, sn = np.cos(yaw), np.sin(yaw)
    turned = np.stack([c * full[..., 0] - sn * full[..., 1], sn * full[..., 0] + c * full[..., 1], full[..., 2]], -1)
    np.testing.assert_allclose(from_warp(applied), random_force + turned, atol=1e-4)


def test_pinch_load_config_refuses_impossible_values():
    with pytest.raises(DecplmError, match="probability"):
        L.PinchLoadConfig(probability=1.5)
    with pytest.raises(DecplmError, match="6 joint angles"):
        L.PinchLoadConfig(arm_pose=(0.0, 0.5))
    with pytest.raises(DecplmError, match="back must be a range"):
        L.PinchLoadConfig(back=(50.0, 20.0))
    with pytest.raises(DecplmError, match="ramp_time"):
        L.PinchLoadConfig(ramp_time=0.0)
