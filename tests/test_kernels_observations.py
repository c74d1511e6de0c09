"""Observation kernels against NumPy references; layout, hold/mask, and seeded noise statistics."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import warp as wp
from test_kernels_reference import (
    SIZES,
    PcgStream,
    from_warp,
    quat_rotate_inv,
    random_transforms,
    stream_for,
    to_warp,
    transform_inverse,
    transform_multiply,
)

from decplm.kernels import observations as obs

ACTOR = {field.name: field for field in obs.ACTOR_FIELDS}


def canonical(pose: np.ndarray) -> np.ndarray:
    return np.where(pose[..., 6:7] < 0.0, pose * np.array([1, 1, 1, -1, -1, -1, -1.0]), pose)


def make_inputs(rng, world_count, robot_count):
    shape = (world_count, robot_count)
    return {
        "base_poses": random_transforms(rng, shape),
        "base_velocities": rng.normal(size=(*shape, 6)),
        "joint_positions": rng.normal(size=(*shape, obs.JOINT_COUNT)),
        "nominal_joint_positions": rng.normal(size=obs.JOINT_COUNT),
        "joint_velocities": rng.normal(size=(*shape, obs.JOINT_COUNT)),
        "held_contact_frame_poses": random_transforms(rng, shape),
        "contact_frame_commands": rng.normal(size=(*shape, 4)),
        "episode_time": rng.uniform(0.0, 8.0, size=world_count),
        "previous_actions": rng.normal(size=(*shape, obs.ACTION_COUNT)),
    }


DTYPES = {
    "base_poses": wp.transform, "base_velocities": wp.spatial_vector, "held_contact_frame_poses": wp.transform,
    "contact_frame_commands": wp.vec4,
}


def actor_reference(x, config: obs.ObservationConfig) -> np.ndarray:
    q = x["base_poses"][..., 3:]
    t = x["episode_time"]
    world_count, robot_count = q.shape[:2]
    out = np.zeros((world_count, robot_count, obs.ACTOR_OBSERVATION_SIZE))
    out[..., ACTOR["base_linear_velocity"].slice] = quat_rotate_inv(q, x["base_velocities"][..., :3])
    out[..., ACTOR["base_angular_velocity"].slice] = quat_rotate_inv(q, x["base_velocities"][..., 3:])
    out[..., ACTOR["projected_gravity"].slice] = quat_rotate_inv(q, np.broadcast_to([0.0, 0.0, -1.0], q[..., :3].shape))
    out[..., ACTOR["joint_positions"].slice] = x["joint_positions"] - x["nominal_joint_positions"]
    out[..., ACTOR["joint_velocities"].slice] = x["joint_velocities"]
    masked = np.arange(len(t)) < config.masked_world_count(len(t))
    shown = ((t < config.visible_time) | ~masked)[:, None, None]
    out[..., ACTOR["contact_frame_pose"].slice] = np.where(shown, canonical(x["held_contact_frame_poses"]), 0.0)
    out[..., ACTOR["contact_frame_command"].slice] = x["contact_frame_commands"]
    out[..., ACTOR["t_sync"].start] = np.clip(t, 0.0, config.t_sync_clip)[:, None]
    out[..., ACTOR["previous_action"].slice] = x["previous_actions"]
    return out


def run_actor(x, config, device):
    arrays = {name: to_warp(value, DTYPES.get(name, float), device) for name, value in x.items()}
    world_count, robot_count = x["episode_time"].shape[0], x["base_poses"].shape[1]
    out = wp.empty((world_count, robot_count, obs.ACTOR_OBSERVATION_SIZE), dtype=float, device=device)
    obs.assemble_actor_observations(**arrays, config=config, observations=out)
    return out


def test_layout_sizes_and_record():
    sizes = {field.name: field.size for field in obs.ACTOR_FIELDS}
    assert sizes == {
        "base_linear_velocity": 3, "base_angular_velocity": 3, "projected_gravity": 3, "joint_positions": 18,
        "joint_velocities": 18, "contact_frame_pose": 7, "contact_frame_command": 4, "t_sync": 1, "previous_action": 9,
    }
    assert obs.ACTOR_OBSERVATION_SIZE == sum(sizes.values())
    critic = obs.critic_observation_layout(3)
    assert critic[-1].stop == obs.critic_observation_size(3) == 3 * obs.ACTOR_OBSERVATION_SIZE + 13
    assert all(a.stop == b.start for a, b in zip(critic, critic[1:]))  # contiguous, no gaps
    record = json.loads(json.dumps(obs.observation_layout_record(2)))
    assert record["critic_size"] == record["critic"][-1]["start"] + record["critic"][-1]["size"]


@pytest.mark.parametrize("world_count,robot_count", SIZES)
@pytest.mark.parametrize("cf_init,share", [(False, 1.0), (True, 1.0), (True, 0.3)])
def test_actor_observations_match_reference(device, world_count, robot_count, cf_init, share):
    rng = np.random.default_rng(world_count + robot_count + cf_init)
    x = make_inputs(rng, world_count, robot_count)
    config = obs.ObservationConfig(cf_init=cf_init, cf_init_world_share=share)
    out = run_actor(x, config, device)
    np.testing.assert_allclose(from_warp(out), actor_reference(x, config), atol=2e-5)
    if cf_init:  # masked after 2 s in the first share of the worlds: the seven pose entries are exact zeros
        late = x["episode_time"] >= config.cf_init_visible_time
        first = np.arange(world_count) < math.ceil(share * world_count)
        pose = from_warp(out)[..., ACTOR["contact_frame_pose"].slice]
        assert np.all(pose[late & first] == 0.0)
        assert not np.any(np.all(pose[late & ~first] == 0.0, axis=-1))  # the others still see a (unit-quaternion) pose


@pytest.mark.parametrize("hold,masked_share", [("base", None), ("odometry", None), ("lift", None), ("base", 0.5)])
@pytest.mark.parametrize("rate,expected_period", [(50.0, 1), (25.0, 2), (5.0, 10), (0.25, 200), (0.0, 0)])
def test_held_contact_frame_refresh_rate(device, rate, expected_period, hold, masked_share):
    # masked_share: cf_init in the first half of the worlds, which refresh at their first step only
    config = obs.ObservationConfig(contact_frame_update_rate=rate, contact_frame_hold=hold, cf_init=masked_share is not None,
                                   cf_init_world_share=masked_share or 1.0)
    assert config.contact_frame_update_period == expected_period
    rng = np.random.default_rng(int(rate * 4))
    world_count, robot_count = 256, 2
    base = random_transforms(rng, (world_count, robot_count))
    payload = random_transforms(rng, (world_count,))
    pl_T_cf = random_transforms(rng, (world_count, robot_count))
    episode_step = rng.integers(0, 400, size=world_count).astype(np.int32)
    episode_step[:5] = [0, 1, 200, 149, 150]
    held = random_transforms(rng, (world_count, robot_count))
    held_world = random_transforms(rng, (world_count, robot_count))
    out, out_world = to_warp(held, wp.transform, device), to_warp(held_world, wp.transform, device)
    obs.update_held_contact_frame_poses(
        to_warp(base, wp.transform, device), to_warp(payload, wp.transform, device), to_warp(pl_T_cf, wp.transform, device),
        wp.array(episode_step, device=device), config, out, out_world, lift_start_time=3.0,
    )
    world_frame = transform_multiply(payload[:, None], pl_T_cf)
    due = episode_step == 0
    if expected_period:
        periodic = episode_step % expected_period == 0
        if masked_share is not None:
            assert config.masked_world_count(world_count) == world_count // 2
            periodic &= np.arange(world_count) >= world_count // 2
        due |= periodic
    expected_world = np.where(due[:, None, None], world_frame, held_world)
    # base: a pose not due keeps its last value; odometry: the (kept) world frame in today's base frame, every step;
    # lift: odometry for the 150 steps (3 s at 50 Hz) before the lift, base after
    fresh = transform_multiply(transform_inverse(base), world_frame)
    kept = np.where(due[:, None, None], fresh, held)
    tracked = transform_multiply(transform_inverse(base), expected_world)
    in_world = {"base": np.zeros(world_count, bool), "odometry": np.ones(world_count, bool), "lift": episode_step < 150}[hold]
    assert config.contact_frame_odometry_steps(3.0) == {"base": 0, "odometry": 2**31 - 1, "lift": 150}[hold]
    expected = np.where(in_world[:, None, None], tracked, kept)
    for result, reference in ((from_warp(out), expected), (from_warp(out_world), expected_world)):
        np.testing.assert_allclose(result[..., :3], reference[..., :3], atol=5e-5)
        sign = np.sign(np.sum(result[..., 3:] * reference[..., 3:], -1, keepdims=True))
        np.testing.assert_allclose(result[..., 3:] * sign, reference[..., 3:], atol=5e-5)


def test_contact_frame_hold_is_checked():
    with pytest.raises(ValueError, match="contact_frame_hold must be one of base, odometry, lift"):
        obs.ObservationConfig(contact_frame_hold="world")


def noise_reference(clean, std, seed, step):
    world_count, robot_count, channels = clean.shape
    stream = PcgStream(stream_for(seed, step, np.arange(world_count * robot_count)))
    noise = np.stack([stream.randn() for _ in range(channels)], axis=-1).reshape(clean.shape)
    return clean + std * noise


@pytest.mark.parametrize("world_count,robot_count", SIZES)
def test_noise_matches_reference(device, world_count, robot_count):
    rng = np.random.default_rng(world_count * 3 + robot_count)
    clean = rng.normal(size=(world_count, robot_count, obs.ACTOR_OBSERVATION_SIZE))
    std = obs.ObservationNoiseConfig().channel_std()
    noisy = wp.empty(clean.shape, dtype=float, device=device)
    obs.add_observation_noise(to_warp(clean, float, device), wp.array(std, device=device), 9, wp.array([17], dtype=wp.int32, device=device), noisy)
    np.testing.assert_allclose(from_warp(noisy), noise_reference(clean, std, 9, 17), atol=1e-4)


def _noise(device, seed, step, std, shape=(4096, 10)):
    clean = wp.zeros((*shape, obs.ACTOR_OBSERVATION_SIZE), dtype=float, device=device)
    out = wp.empty_like(clean)
    obs.add_observation_noise(clean, wp.array(std, device=device), seed, wp.array([step], dtype=wp.int32, device=device), out)
    return out.numpy()


def test_noise_statistics_and_reproducibility(device):
    std = obs.ObservationNoiseConfig().channel_std()
    sample = _noise(device, 5, 3, std).reshape(-1, obs.ACTOR_OBSERVATION_SIZE)
    noisy_channels = std > 0
    # 40960 samples per channel: the standard error of the mean is std/202, of the std about std/286.
    np.testing.assert_allclose(sample.mean(0)[noisy_channels] / std[noisy_channels], 0.0, atol=0.02)
    np.testing.assert_allclose(sample.std(0)[noisy_channels] / std[noisy_channels], 1.0, atol=0.02)
    assert np.all(sample[:, ~noisy_channels] == 0.0)
    np.testing.assert_array_equal(sample, _noise(device, 5, 3, std).reshape(sample.shape))  # same seed, same step
    assert not np.allclose(sample, _noise(device, 6, 3, std).reshape(sample.shape))  # another seed
    assert not np.allclose(sample, _noise(device, 5, 4, std).reshape(sample.shape))  # another step


def critic_reference(actor, payload, target, payload_velocities):
    world_count, robot_count, size = actor.shape
    out = np.zeros((world_count, robot_count, obs.critic_observation_size(robot_count)))
    for r in range(robot_count):
        for k in range(robot_count):
            out[:, r, k * size : (k + 1) * size] = actor[:, (r + k) % robot_count]
    offset = robot_count * size
    out[:, :, offset : offset + 7] = canonical(transform_multiply(transform_inverse(target), payload))[:, None]
    q = payload[:, 3:]
    out[:, :, offset + 7 : offset + 10] = quat_rotate_inv(q, payload_velocities[:, :3])[:, None]
    out[:, :, offset + 10 : offset + 13] = quat_rotate_inv(q, payload_velocities[:, 3:])[:, None]
    return out


@pytest.mark.parametrize("world_count,robot_count", SIZES)
def test_critic_observations_match_reference(device, world_count, robot_count):
    rng = np.random.default_rng(world_count * 5 + robot_count)
    actor = rng.normal(size=(world_count, robot_count, obs.ACTOR_OBSERVATION_SIZE))
    payload = random_transforms(rng, (world_count,))
    target = random_transforms(rng, (world_count,))
    velocities = rng.normal(size=(world_count, 6))
    out = wp.empty((world_count, robot_count, obs.critic_observation_size(robot_count)), dtype=float, device=device)
    obs.assemble_critic_observations(
        to_warp(actor, float, device), to_warp(payload, wp.transform, device), to_warp(target, wp.transform, device),
        to_warp(velocities, wp.spatial_vector, device), out,
    )
    # The critic buffer is 66·N + 13 wide: check every world of small cases, 64 sampled worlds of large ones.
    worlds = np.arange(world_count) if world_count <= 64 else np.sort(rng.choice(world_count, 64, replace=False))
    expected = critic_reference(actor[worlds], payload[worlds], target[worlds], velocities[worlds])
    np.testing.assert_allclose(out.numpy()[worlds], expected, atol=5e-5)


def test_critic_observations_without_payload_state_are_the_robots_inputs_only(device):
    # PLMEnvConfig.critic_payload_state=False (the paper's critic): 66·N numbers, the same robots' blocks as with
    # the payload state, and nothing after them; a buffer sized for the payload state is refused.
    rng = np.random.default_rng(11)
    world_count, robot_count = 5, 3
    actor = rng.normal(size=(world_count, robot_count, obs.ACTOR_OBSERVATION_SIZE))
    payload, target = random_transforms(rng, (world_count,)), random_transforms(rng, (world_count,))
    velocities = rng.normal(size=(world_count, 6))
    inputs = (to_warp(actor, float, device), to_warp(payload, wp.transform, device), to_warp(target, wp.transform, device),
              to_warp(velocities, wp.spatial_vector, device))
    size = obs.critic_observation_size(robot_count, payload_state=False)
    assert size == robot_count * obs.ACTOR_OBSERVATION_SIZE
    layout = obs.critic_observation_layout(robot_count, payload_state=False)
    assert layout[-1].stop == size and layout[-1].name == f"other_{robot_count - 1}/previous_action"
    out = wp.full((world_count, robot_count, size), 7.0, dtype=float, device=device)
    obs.assemble_critic_observations(*inputs, out, payload_state=False)
    expected = critic_reference(actor, payload, target, velocities)[..., :size]
    np.testing.assert_allclose(out.numpy(), expected, atol=5e-5)
    too_wide = wp.empty((world_count, robot_count, size + obs.PRIVILEGED_SIZE), dtype=float, device=device)
    with pytest.raises(ValueError, match="critic observations need"):
        obs.assemble_critic_observations(*inputs, too_wide, payload_state=False)


def test_cf_init_world_share_is_checked_and_counts_the_first_worlds():
    assert obs.ObservationConfig(cf_init=False, cf_init_world_share=0.5).masked_world_count(10) == 0
    assert obs.ObservationConfig(cf_init=True).masked_world_count(10) == 10
    assert obs.ObservationConfig(cf_init=True, cf_init_world_share=0.3).masked_world_count(10) == 3
    assert obs.ObservationConfig(cf_init=True, cf_init_world_share=0.01).masked_world_count(10) == 1
    for bad in (0.0, 1.5, -0.1):
        with pytest.raises(ValueError, match="cf_init_world_share must lie in"):
            obs.ObservationConfig(cf_init=True, cf_init_world_share=bad)
