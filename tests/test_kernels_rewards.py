"""Reward kernel against a NumPy reference: every term, the schedule gates and the weighted total."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import warp as wp
from test_kernels_reference import (
    SIZES,
    from_warp,
    quat_conjugate,
    quat_multiply,
    quat_rotate,
    quat_rotate_inv,
    random_transforms,
    rotate_planar,
    to_warp,
    transform_inverse,
    transform_multiply,
    transform_point,
    yaw_of_quat,
)

from decplm.kernels import rewards
from decplm.kernels.commands import PHASES

JOINTS, ACTIONS = 18, 9


def make_inputs(rng: np.random.Generator, world_count: int, robot_count: int) -> dict[str, np.ndarray]:
    shape = (world_count, robot_count)
    payload = random_transforms(rng, (world_count,), scale=0.5)
    pl_T_cf = random_transforms(rng, shape, scale=0.5)
    cf_world = transform_multiply(payload[:, None], pl_T_cf)
    # Pads near their frames (small position and orientation error) so the region test sees both sides.
    pad = cf_world.copy()
    pad[..., :3] += rng.normal(scale=0.05, size=(*shape, 3))
    pad[..., 3:] += rng.normal(scale=0.1, size=(*shape, 4))
    pad[..., 3:] /= np.linalg.norm(pad[..., 3:], axis=-1, keepdims=True)
    target = random_transforms(rng, (world_count,), scale=0.5)
    target[:, 2] = payload[:, 2] + rng.uniform(-0.1, 0.1, size=world_count)  # heights near: height_tracking ~0..1
    return {
        "pad_poses": pad,
        "base_poses": random_transforms(rng, shape),
        "payload_poses": payload,
        "target_payload_poses": target,
        "payload_T_contact_frame": pl_T_cf,
        "contact_frame_T_base": random_transforms(rng, shape, scale=0.5),
        "in_contact": (rng.uniform(size=shape) < 0.6).astype(np.int32),
        "contact_established": (rng.uniform(size=shape) < 0.6).astype(np.int32),
        "pad_normal_force": rng.uniform(0.0, 90.0, size=shape),  # both sides of the 50 N target
        "pad_hold_force": rng.uniform(5.0, 40.0, size=world_count),  # both sides of the excess margin
        "robot_gap": rng.uniform(0.0, 0.2, size=shape),  # both sides of the clearance (0.12 m below)
        "joint_torques": rng.normal(scale=10.0, size=(*shape, JOINTS)),
        "joint_velocities": rng.normal(scale=2.0, size=(*shape, JOINTS)),
        "previous_joint_velocities": rng.normal(scale=2.0, size=(*shape, JOINTS)),
        "actions": rng.normal(size=(*shape, ACTIONS)),
        "previous_actions": rng.normal(size=(*shape, ACTIONS)),
        "payload_velocities": rng.normal(scale=0.3, size=(world_count, 6)),
        "previous_payload_velocities": rng.normal(scale=0.3, size=(world_count, 6)),
        "active_commands": rng.uniform(-0.4, 0.4, size=(world_count, 4)),
        "episode_time": rng.uniform(0.0, 14.0, size=world_count),
    }


DTYPES = {
    "pad_poses": wp.transform, "base_poses": wp.transform, "payload_poses": wp.transform,
    "target_payload_poses": wp.transform, "payload_T_contact_frame": wp.transform,
    "contact_frame_T_base": wp.transform, "payload_velocities": wp.spatial_vector,
    "previous_payload_velocities": wp.spatial_vector, "active_commands": wp.vec4,
}


def run_kernel(inputs, config, phase, device):
    world_count, robot_count = inputs["in_contact"].shape
    arrays = {}
    for name, value in inputs.items():
        if value.dtype == np.int32:
            arrays[name] = wp.array(value, dtype=wp.int32, device=device)
        else:
            arrays[name] = to_warp(value, DTYPES.get(name, float), device)
    weights = wp.empty(rewards.TERM_COUNT, dtype=float, device=device)
    windows = wp.empty(rewards.TERM_COUNT, dtype=wp.vec2, device=device)
    rewards.write_reward_term_tables(config, phase, weights, windows)
    terms = wp.empty((world_count, robot_count, rewards.TERM_COUNT), dtype=float, device=device)
    total = wp.empty((world_count, robot_count), dtype=float, device=device)
    rewards.compute_reward_terms(**arrays, term_weights=weights, term_windows=windows, config=config, terms=terms, total=total)
    return from_warp(terms), from_warp(total)


def rotation_angle(q):
    return 2.0 * np.arccos(np.clip(np.abs(q[..., 3]), 0.0, 1.0))


def reference(inputs, config: rewards.RewardConfig, phase: int):
    x = inputs
    geometry = config.constellation
    cf = transform_multiply(x["payload_poses"][:, None], x["payload_T_contact_frame"])
    base_target = transform_multiply(
        transform_multiply(x["target_payload_poses"][:, None], x["payload_T_contact_frame"]), x["contact_frame_T_base"]
    )
    offsets = np.zeros((geometry.contact_point_count, 3))
    offsets[:, 0] = np.linspace(0.0, geometry.contact_span, geometry.contact_point_count)
    contact_d = np.mean(np.sum((transform_point(x["pad_poses"][..., None, :], offsets) - transform_point(cf[..., None, :], offsets)) ** 2, -1), -1)
    half = 0.5 * geometry.base_cube_edge
    corners = np.array([[half, half, half], [-half, half, half], [half, -half, half]])
    base_d = np.mean(np.sum((transform_point(x["base_poses"][..., None, :], corners) - transform_point(base_target[..., None, :], corners)) ** 2, -1), -1)
    ex = np.array([1.0, 0.0, 0.0])
    pad_normal = quat_rotate(x["pad_poses"][..., 3:], np.broadcast_to(ex, cf[..., :3].shape))
    cf_normal = quat_rotate(cf[..., 3:], np.broadcast_to(ex, cf[..., :3].shape))
    base_angle = rotation_angle(quat_multiply(quat_conjugate(x["base_poses"][..., 3:]), base_target[..., 3:]))

    command = x["active_commands"]
    payload_q = x["payload_poses"][:, 3:]
    linear, angular = x["payload_velocities"][:, :3], x["payload_velocities"][:, 3:]
    linear_heading = rotate_planar(-yaw_of_quat(payload_q), linear)
    height_error = x["payload_poses"][:, 2] - x["target_payload_poses"][:, 2]
    velocity_error_sq = (linear_heading[:, 0] - command[:, 0]) ** 2 + (linear_heading[:, 1] - command[:, 1]) ** 2
    yaw_error = angular[:, 2] - command[:, 2]
    dt = config.control_dt
    acceleration_sq = np.sum(((x["payload_velocities"] - x["previous_payload_velocities"]) / dt) ** 2, -1)
    gravity = quat_rotate_inv(payload_q, np.broadcast_to([0.0, 0.0, -1.0], linear.shape))
    pad_local = transform_point(transform_inverse(cf), x["pad_poses"][..., :3])
    tangential = np.hypot(pad_local[..., 1], pad_local[..., 2])
    touching = x["in_contact"] != 0
    per_world = lambda v: np.broadcast_to(v[:, None], touching.shape)

    raw = {
        "contact_constellation": -contact_d,
        "base_constellation": -base_d,
        "contact_position": -np.sum((x["pad_poses"][..., :3] - cf[..., :3]) ** 2, -1),
        "contact_orientation": -(1.0 - np.sum(pad_normal * cf_normal, -1)),
        "base_position": -np.sum((x["base_poses"][..., :3] - base_target[..., :3]) ** 2, -1),
        "base_orientation": -(base_angle**2),
        "contact": touching.astype(float),
        "height_tracking": per_world(np.exp(-(height_error**2) / config.height_sigma**2)),
        "linear_velocity_tracking": per_world(np.exp(-velocity_error_sq / config.linear_velocity_sigma**2)),
        "yaw_rate_tracking": per_world(np.exp(-(yaw_error**2) / config.yaw_rate_sigma**2)),
        "joint_torques": -np.sum(x["joint_torques"] ** 2, -1),
        "joint_velocities": -np.sum(x["joint_velocities"] ** 2, -1),
        "joint_accelerations": -np.sum(((x["joint_velocities"] - x["previous_joint_velocities"]) / dt) ** 2, -1),
        "action_rate": -np.sum((x["actions"] - x["previous_actions"]) ** 2, -1),
        "leg_motion": -np.sum(x["joint_velocities"][..., :12] ** 2, -1),
        "payload_levelness": per_world(-(gravity[:, 0] ** 2 + gravity[:, 1] ** 2)),
        "payload_acceleration": per_world(-acceleration_sq),
        "outside_contact_region": np.where(touching & (tangential > config.contact_region_radius), -1.0, 0.0),
        "lost_contact": np.where((x["contact_established"] != 0) & ~touching, -1.0, 0.0),
        "pad_force": np.where(touching, np.minimum(x["pad_normal_force"] / config.pad_force_target, 1.0), 0.0),
        "pad_force_excess": np.where(
            touching, -np.maximum(x["pad_normal_force"] / (config.pad_force_excess_margin * x["pad_hold_force"][:, None]) - 1.0, 0.0), 0.0
        ),
        "robot_clearance": -np.maximum(1.0 - x["robot_gap"] / config.robot_clearance_distance, 0.0),
        "termination": np.zeros_like(touching, dtype=float),  # written later, by apply_termination_penalty
    }
    t = x["episode_time"][:, None]
    terms = np.zeros((*touching.shape, rewards.TERM_COUNT))
    total = np.zeros(touching.shape)
    for k, name in enumerate(rewards.TERM_NAMES):
        term = config.term(name)
        weight = term.weight_in_phase(phase) if config.uses_term(name) else 0.0
        active = (weight != 0.0) & (t >= term.start_time) & (t < term.end_time)
        terms[..., k] = np.where(active, raw[name], 0.0)
        total += weight * terms[..., k]
    return terms, total


def _tolerance(expected):
    # float32 kernel vs float64 reference: relative error on large penalties (accelerations ~1e4).
    return dict(rtol=2e-4, atol=2e-4)


@pytest.mark.parametrize("world_count,robot_count", SIZES)
@pytest.mark.parametrize("phase", PHASES)
def test_reward_terms_match_reference(device, world_count, robot_count, phase):
    rng = np.random.default_rng(world_count * 100 + robot_count * 10 + phase)
    inputs = make_inputs(rng, world_count, robot_count)
    # The defaults leave pad_force and pad_force_excess off (weight 0, the paper's terms); on here, so the reference
    # checks them too.
    config = rewards.RewardConfig(pad_force=rewards.RewardTerm(0.5, start_time=3.0, phases=(2, 3)), pad_force_target=40.0,
                                  pad_force_excess=rewards.RewardTerm(0.3, start_time=3.0, phases=(2, 3)), pad_force_excess_margin=1.5,
                                  robot_clearance=rewards.RewardTerm(2.0, phases=(2, 3)), robot_clearance_distance=0.12)
    terms, total = run_kernel(inputs, config, phase, device)
    expected_terms, expected_total = reference(inputs, config, phase)
    np.testing.assert_allclose(terms, expected_terms, **_tolerance(expected_terms))
    np.testing.assert_allclose(total, expected_total, rtol=2e-4, atol=2e-3)


def test_weighted_terms_sum_to_total(device):
    rng = np.random.default_rng(11)
    inputs = make_inputs(rng, 64, 3)
    config = rewards.RewardConfig()
    terms, total = run_kernel(inputs, config, 2, device)
    np.testing.assert_allclose(terms @ config.weights_in_phase(2).astype(np.float64), total, rtol=1e-5, atol=1e-4)


def test_terms_outside_window_or_phase_are_zero(device):
    rng = np.random.default_rng(12)
    inputs = make_inputs(rng, 32, 2)
    config = rewards.RewardConfig()
    index = {name: k for k, name in enumerate(rewards.TERM_NAMES)}
    # Before the lift starts, height tracking is off in every phase; leg motion is on (phase 1, t < 4 s).
    inputs["episode_time"][:] = 0.5 * config.height_tracking.start_time
    inputs["joint_velocities"][:] = 1.0
    terms, _ = run_kernel(inputs, config, 1, device)
    assert np.all(terms[..., index["height_tracking"]] == 0.0)
    assert np.all(terms[..., index["leg_motion"]] == -12.0)  # 12 leg joints at 1 rad/s
    # Phase 3 switches leg motion off; velocity tracking is in phase 3 only, and only after move start.
    terms, _ = run_kernel(inputs, config, 3, device)
    assert np.all(terms[..., index["leg_motion"]] == 0.0)
    assert np.all(terms[..., index["linear_velocity_tracking"]] == 0.0)
    inputs["episode_time"][:] = config.linear_velocity_tracking.start_time + 1.0
    terms, _ = run_kernel(inputs, config, 3, device)
    assert np.all(terms[..., index["linear_velocity_tracking"]] > 0.0)
    terms, _ = run_kernel(inputs, config, 2, device)
    assert np.all(terms[..., index["linear_velocity_tracking"]] == 0.0)


def test_const_minus_switch_swaps_alignment_terms(device):
    rng = np.random.default_rng(13)
    inputs = make_inputs(rng, 16, 2)
    index = {name: k for k, name in enumerate(rewards.TERM_NAMES)}
    for use_constellation in (True, False):
        config = dataclasses.replace(rewards.RewardConfig(), use_constellation=use_constellation)
        terms, _ = run_kernel(inputs, config, 1, device)
        on, off = (rewards.CONSTELLATION_TERMS, rewards.SEPARATE_ERROR_TERMS)[:: 1 if use_constellation else -1]
        for name in on:
            assert np.all(terms[..., index[name]] < 0.0), name
        for name in off:
            assert np.all(terms[..., index[name]] == 0.0), name


def test_phase_one_leg_motion_is_heavier():
    config = rewards.RewardConfig()
    k = rewards.TERM_NAMES.index("leg_motion")
    assert config.weights_in_phase(1)[k] > config.weights_in_phase(2)[k] > 0.0 == config.weights_in_phase(3)[k]


def test_term_names_are_unique_and_complete():
    assert len(set(rewards.TERM_NAMES)) == rewards.TERM_COUNT
    config = rewards.RewardConfig()
    for name in rewards.TERM_NAMES:
        assert isinstance(config.term(name), rewards.RewardTerm)


def test_contact_latch(device):
    reset = wp.array([0, 1], dtype=wp.int32, device=device)
    in_contact = wp.array([[1, 0], [0, 0]], dtype=wp.int32, device=device)
    established = wp.array([[0, 1], [1, 1]], dtype=wp.int32, device=device)
    rewards.update_contact_established(reset, in_contact, established)
    # World 0 latches its new contact and keeps the old one; world 1 resets and has no contact.
    np.testing.assert_array_equal(established.numpy(), [[1, 1], [0, 0]])


def test_termination_penalty_hits_every_robot_of_an_ended_world(device):
    config = rewards.RewardConfig()
    weights = wp.zeros(rewards.TERM_COUNT, dtype=float, device=device)
    windows = wp.zeros(rewards.TERM_COUNT, dtype=wp.vec2, device=device)
    rewards.write_reward_term_tables(config, 2, weights, windows)
    terms = wp.zeros((3, 2, rewards.TERM_COUNT), dtype=float, device=device)
    total = wp.array(np.full((3, 2), 0.5, np.float32), dtype=float, device=device)
    terminated = wp.array([0, 1, 0], dtype=wp.int32, device=device)
    episode_time = wp.array([1.0, 2.0, 3.0], dtype=float, device=device)
    # A 14 s episode ended at 2 s, 12 s left: -(1 + 5/s * 12 s) = -61 per robot, times the weight.
    rewards.apply_termination_penalty(terminated, episode_time, 14.0, 5.0, weights, windows, terms, total)
    k = rewards.TERM_NAMES.index("termination")
    np.testing.assert_allclose(terms.numpy()[..., k], [[0, 0], [-61, -61], [0, 0]])
    np.testing.assert_allclose(total.numpy(), [[0.5, 0.5], [0.5 - 61 * config.termination.weight] * 2, [0.5, 0.5]], rtol=1e-6)


def test_termination_penalty_never_pays_less_than_staying_in_a_steady_penalty(device):
    """Ending an episode with T s left costs at least what T s of a steady 2-per-step penalty would (default
    config, 50 Hz): a policy cannot raise its return by ending episodes early, whatever the time left; past the
    episode's end (a time-out is not a termination, but the clock may pass it) only the fixed part is left."""
    config = rewards.RewardConfig()
    weights = wp.zeros(rewards.TERM_COUNT, dtype=float, device=device)
    windows = wp.zeros(rewards.TERM_COUNT, dtype=wp.vec2, device=device)
    rewards.write_reward_term_tables(config, 2, weights, windows)
    times = np.array([0.02, 4.0, 7.0, 13.98, 15.0], np.float32)
    terms = wp.zeros((len(times), 1, rewards.TERM_COUNT), dtype=float, device=device)
    total = wp.zeros((len(times), 1), dtype=float, device=device)
    terminated = wp.array(np.ones(len(times), np.int32), dtype=wp.int32, device=device)
    rewards.apply_termination_penalty(
        terminated, wp.array(times, dtype=float, device=device), 14.0, config.termination_remaining_rate,
        weights, windows, terms, total,
    )
    penalty = -total.numpy()[:, 0]
    steps_left = np.maximum(14.0 - times, 0.0) / config.control_dt
    assert np.all(penalty >= 2.0 * steps_left - 1e-3) and penalty[-1] == config.termination.weight


def test_pad_force_target_must_be_a_positive_force():
    with pytest.raises(ValueError, match="pad_force_target"):
        rewards.RewardConfig(pad_force_target=0.0)


@wp.kernel
def _segment_distances(segments: wp.array2d(dtype=wp.vec3), out: wp.array(dtype=float)):
    i = wp.tid()
    out[i] = rewards.segment_distance(segments[i, 0], segments[i, 1], segments[i, 2], segments[i, 3])


def _sampled_segment_distance(p0, p1, q0, q1, samples=801):
    s = np.linspace(0.0, 1.0, samples)[:, None]
    a, b = p0 + s * (p1 - p0), q0 + s * (q1 - q0)
    return np.sqrt(((a[:, None] - b[None]) ** 2).sum(-1)).min()


def test_segment_distance_matches_hand_cases_and_dense_sampling(device):
    """The least distance between two segments (robot_clearance's measure): hand cases (crossing, parallel, an end
    nearest, points), then random segments against dense sampling of both."""
    hand = [  # p0, p1, q0, q1, distance
        ((0, 0, 0), (1, 0, 0), (0.5, -1, 0.3), (0.5, 1, 0.3), 0.3),  # crossing at a height of 0.3
        ((0, 0, 0), (1, 0, 0), (0, 0.2, 0), (1, 0.2, 0), 0.2),  # parallel, side by side
        ((0, 0, 0), (1, 0, 0), (1.5, 0.0, 0), (2.5, 0, 0), 0.5),  # collinear, end to end
        ((0, 0, 0), (1, 0, 0), (1.3, 0.4, 0), (1.3, 2.0, 0), 0.5),  # the ends (1, 0, 0) and (1.3, 0.4, 0) nearest
        ((0, 0, 0), (0, 0, 0), (0.3, 0.4, 0), (0.3, 0.4, 0), 0.5),  # two points
        ((0.5, 0.1, 0), (0.5, 0.1, 0), (0, 0, 0), (1, 0, 0), 0.1),  # a point over a segment's middle
    ]
    rng = np.random.default_rng(3)
    random = rng.normal(scale=0.3, size=(40, 4, 3))
    segments = np.concatenate([np.array([case[:4] for case in hand], dtype=float), random])
    out = wp.zeros(len(segments), dtype=float, device=device)
    wp.launch(_segment_distances, dim=len(segments), inputs=[wp.array(segments.astype(np.float32), dtype=wp.vec3, device=device)],
              outputs=[out], device=device)
    got = out.numpy()
    np.testing.assert_allclose(got[: len(hand)], [case[4] for case in hand], atol=1e-6)
    expected = [_sampled_segment_distance(*segment) for segment in random]
    # sampling can only overestimate, by at most half a sample step of each segment
    step = np.linalg.norm(random[:, 1] - random[:, 0], axis=-1) / 800 + np.linalg.norm(random[:, 3] - random[:, 2], axis=-1) / 800
    assert np.all(got[len(hand):] <= np.array(expected) + 1e-5)
    assert np.all(got[len(hand):] >= np.array(expected) - step - 1e-5)


def test_robot_clearance_distance_must_be_positive():
    with pytest.raises(ValueError, match="robot_clearance_distance"):
        rewards.RewardConfig(robot_clearance_distance=0.0)
    assert not rewards.RewardConfig().uses_robot_gaps()  # off by default: the env measures no gaps
    assert rewards.RewardConfig(robot_clearance=rewards.RewardTerm(1.0, phases=(3,))).uses_robot_gaps()
