"""Randomization kernels against a NumPy reference of Warp's random streams; ranges and reproducibility."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from test_kernels_reference import SIZES, PcgStream, from_warp, stream_for

from decplm.errors import DecplmError
from decplm.kernels import randomization
from decplm.kernels.commands import PHASE_LIFT, PHASE_PINCH

LINKS = 7
CONFIG = randomization.RandomizationConfig()


def allocate(world_count, robot_count, device):
    return dict(
        payload_mass=wp.full(world_count, -1.0, dtype=float, device=device),
        friction=wp.full(world_count, -1.0, dtype=float, device=device),
        payload_force=wp.zeros(world_count, dtype=wp.vec3, device=device),
        payload_torque=wp.zeros(world_count, dtype=wp.vec3, device=device),
        link_mass_scale=wp.zeros((world_count, robot_count, LINKS), dtype=float, device=device),
        base_com=wp.zeros((world_count, robot_count), dtype=wp.vec3, device=device),
        pd_gain_scale=wp.zeros((world_count, robot_count), dtype=wp.vec2, device=device),
        base_force=wp.zeros((world_count, robot_count), dtype=wp.vec3, device=device),
        base_torque=wp.zeros((world_count, robot_count), dtype=wp.vec3, device=device),
        initial_pose_offset=wp.zeros((world_count, robot_count), dtype=wp.vec3, device=device),
    )


def reference(world_count, robot_count, seed, step, config):
    s = PcgStream(stream_for(seed, step, np.arange(world_count)))
    sym = lambda half: s.randf(-half, half)
    out = {
        "payload_mass": s.randf(*config.payload_mass_range),
        "friction": s.randf(*config.friction_range),
        "payload_force": np.stack([sym(config.payload_force) for _ in range(3)], -1),
        "payload_torque": np.stack([sym(config.payload_torque) for _ in range(3)], -1),
    }
    per_robot = {k: [] for k in ("link_mass_scale", "base_com", "pd_gain_scale", "base_force", "base_torque", "initial_pose_offset")}
    for _ in range(robot_count):
        per_robot["link_mass_scale"].append(np.stack([s.randf(*config.link_mass_scale_range) for _ in range(LINKS)], -1))
        per_robot["base_com"].append(np.stack([sym(h) for h in config.base_com_offset], -1))
        per_robot["pd_gain_scale"].append(np.stack([s.randf(*config.kp_scale_range), s.randf(*config.kd_scale_range)], -1))
        per_robot["base_force"].append(np.stack([sym(config.base_force) for _ in range(3)], -1))
        per_robot["base_torque"].append(np.stack([sym(config.base_torque) for _ in range(3)], -1))
        p, yaw = config.initial_position_offset, config.initial_yaw_offset
        per_robot["initial_pose_offset"].append(np.stack([s.randf(-p, 0.0), sym(p), sym(yaw)], -1))
    out.update({k: np.stack(v, axis=1) for k, v in per_robot.items()})
    return out


@pytest.mark.parametrize("world_count,robot_count", SIZES)
def test_world_randomization_matches_reference(device, world_count, robot_count):
    rng = np.random.default_rng(world_count + robot_count)
    mask = (rng.uniform(size=world_count) < 0.5).astype(np.int32)
    mask[0] = 1
    out = allocate(world_count, robot_count, device)
    config = CONFIG.for_phase(PHASE_LIFT)
    randomization.sample_world_randomization(wp.array(mask, device=device), 3, wp.array([11], dtype=wp.int32, device=device), config, **out)
    expected = reference(world_count, robot_count, 3, 11, config)
    reset = mask == 1
    for name, array in out.items():
        np.testing.assert_allclose(from_warp(array)[reset], expected[name][reset], atol=1e-5, err_msg=name)
    # Worlds that did not reset keep their previous values.
    assert np.all(out["payload_mass"].numpy()[~reset] == -1.0)
    mass = out["payload_mass"].numpy()[reset]
    assert np.all((mass >= config.payload_mass_range[0]) & (mass <= config.payload_mass_range[1]))
    # No robot starts nearer its contact frame than its standoff; sideways and in yaw either way.
    offsets = out["initial_pose_offset"].numpy()[reset]
    assert np.all(offsets[..., 0] <= 0.0) and np.all(offsets[..., 0] >= -config.initial_position_offset)
    assert np.abs(offsets[..., 1]).max() <= config.initial_position_offset


def test_phase_one_payload_is_heavy(device):
    out = allocate(16, 2, device)
    randomization.sample_world_randomization(
        wp.ones(16, dtype=wp.int32, device=device), 0, wp.zeros(1, dtype=wp.int32, device=device), CONFIG.for_phase(PHASE_PINCH), **out
    )
    np.testing.assert_allclose(out["payload_mass"].numpy(), CONFIG.pinch_payload_mass)


def _action_noise(device, seed, step, shape=(4096, 10, 9)):
    out = wp.empty(shape, dtype=float, device=device)
    randomization.add_action_noise(wp.zeros(shape, dtype=float, device=device), CONFIG.action_noise_std, seed, wp.array([step], dtype=wp.int32, device=device), out)
    return out.numpy()


def test_action_noise_matches_reference_and_statistics(device):
    sample = _action_noise(device, 21, 4)
    stream = PcgStream(stream_for(21, 4, np.arange(4096 * 10)))
    expected = CONFIG.action_noise_std * np.stack([stream.randn() for _ in range(9)], -1).reshape(sample.shape)
    np.testing.assert_allclose(sample, expected, atol=1e-6)
    # 368640 draws: the sample std is within ~0.2 % of the configured value, the mean within ~0.5 % of it.
    np.testing.assert_allclose(sample.std() / CONFIG.action_noise_std, 1.0, atol=0.01)
    np.testing.assert_allclose(sample.mean() / CONFIG.action_noise_std, 0.0, atol=0.01)
    np.testing.assert_array_equal(sample, _action_noise(device, 21, 4))
    assert not np.allclose(sample, _action_noise(device, 22, 4))


def test_correlated_action_noise_is_an_ar1_process_restarted_at_each_episode(device):
    """ρ > 0: n ← ρ n + √(1 − ρ²) σ ε from step to step, drawn afresh (σ ε) where the episode's step is 0; the
    same draws ε as the independent noise. Over many steps its std stays σ and its lag-1 correlation is ρ."""
    W, R, A, rho, std = 512, 2, 9, 0.9, CONFIG.action_noise_std
    actions = np.random.default_rng(1).normal(size=(W, R, A)).astype(np.float32)
    episode_step = np.zeros(W, np.int32)
    noise = wp.zeros((W, R, A), dtype=float, device=device)
    out = wp.empty((W, R, A), dtype=float, device=device)
    expected_noise = np.zeros((W, R, A))
    samples = []
    for step in range(40):
        episode_step[: W // 4] = 0 if step == 20 else episode_step[: W // 4]  # a quarter of the worlds restart at 20
        randomization.add_action_noise(
            wp.array(actions, dtype=float, device=device), std, 7, wp.array([step], dtype=wp.int32, device=device), out,
            correlation=rho, episode_step=wp.array(episode_step, dtype=wp.int32, device=device), noise=noise,
        )
        stream = PcgStream(stream_for(7, step, np.arange(W * R)))
        draws = std * np.stack([stream.randn() for _ in range(A)], -1).reshape(W, R, A)
        fresh = (episode_step == 0)[:, None, None]
        expected_noise = np.where(fresh, draws, rho * expected_noise + np.sqrt(1 - rho * rho) * draws)
        np.testing.assert_allclose(out.numpy(), actions + expected_noise, atol=1e-5)
        samples.append(noise.numpy().copy())
        episode_step += 1
    series = np.stack(samples[1:20])  # one stretch without restarts
    np.testing.assert_allclose(series.std() / std, 1.0, atol=0.05)
    lag1 = np.mean(series[1:] * series[:-1]) / np.mean(series * series)
    assert abs(lag1 - rho) < 0.03
    with pytest.raises(DecplmError, match="action_noise_correlation"):
        randomization.RandomizationConfig(action_noise_correlation=1.0)


@pytest.mark.parametrize("before_the_lift", [False, True])
def test_a_light_payloads_disturbance_is_capped_by_its_weight(before_the_lift):
    """... and it acts from the lift start on (before, only the bases' act)."""
    from decplm.kernels import actuation

    dev = "cpu"
    masses = np.array([0.2, 2.0, 100.0], dtype=np.float32)
    drawn_force, drawn_torque = np.array([2.0, -2.0, 1.0], dtype=np.float32), np.array([0.5, -0.25, 0.5], dtype=np.float32)
    body_f = wp.zeros(4 + 3, dtype=wp.spatial_vector, device=dev)  # 3 payloads, then 3 one-robot bases, one spare
    base_body = wp.array(np.array([[3], [4], [5]], dtype=np.int32), dtype=wp.int32, device=dev)
    base_force = wp.array(np.tile([1.0, 2.0, 3.0], (3, 1, 1)).astype(np.float32), dtype=wp.vec3, device=dev)
    actuation.apply_external_wrenches(
        wp.array(np.array([0, 1, 2], dtype=np.int32), dtype=wp.int32, device=dev),
        wp.array(np.tile(drawn_force, (3, 1)), dtype=wp.vec3, device=dev), wp.array(np.tile(drawn_torque, (3, 1)), dtype=wp.vec3, device=dev),
        base_body, base_force, wp.zeros((3, 1), dtype=wp.vec3, device=dev),
        wp.array(np.concatenate([masses, np.full(4, 15.0, np.float32)]), dtype=float, device=dev),
        (CONFIG.payload_force, CONFIG.payload_torque), CONFIG.payload_wrench_weight_limits,
        wp.array(np.full(3, 2.99 if before_the_lift else 3.0, dtype=np.float32), dtype=float, device=dev), 3.0, body_f,
    )
    f = body_f.numpy()
    np.testing.assert_allclose(f[3:6, :3], np.tile([1.0, 2.0, 3.0], (3, 1)))  # bases: the drawn wrench, always, uncapped
    if before_the_lift:
        np.testing.assert_array_equal(f[:3], 0.0)
        return
    weight = masses * 9.81
    limits = np.array(CONFIG.payload_wrench_weight_limits)
    for k, w in enumerate(weight):
        scale = np.minimum(1.0, limits * w / np.array([CONFIG.payload_force, CONFIG.payload_torque]))
        np.testing.assert_allclose(f[k, :3], scale[0] * drawn_force, rtol=1e-5)
        np.testing.assert_allclose(f[k, 3:], scale[1] * drawn_torque, rtol=1e-5)
    # The 0.2 kg box: at most 0.1 of its weight up (it cannot be lifted) and a torque far below its tipping torque.
    assert abs(f[0, 2]) <= 0.1 * weight[0] + 1e-6 and np.abs(f[0, 3:]).max() <= 0.025 * weight[0] + 1e-6
    np.testing.assert_allclose(f[2, :3], drawn_force)  # 100 kg: the drawn wrench as it is (the bases: checked above)


def test_start_offsets_that_crowd_two_robots_are_dropped_and_the_others_kept():
    """Hand case of :func:`decplm.kernels.resets.clear_crowded_start_offsets_kernel`: three robots facing +x, bases
    0.5 m apart along y (feet ±0.17 m to the side: a 0.16 m nominal gap), and a fourth 3 m away. World 0: robots 0
    and 1 step 5 cm toward each other (a 0.06 m gap, under the 0.1 m clearance): both start nominal; robot 2 steps
    away from robot 1 and the far robot turns, and both keep their offsets. World 1: robots 0 and 1 step apart and
    keep them. World 2 is not reset and is left as it is."""
    from decplm.kernels.resets import clear_crowded_start_offsets_kernel

    device = "cpu"
    identity = wp.transform_identity()
    rows = [[wp.transform(wp.vec3(0.0, y, 0.0), wp.quat_identity()) for y in (0.0, 0.5, 1.0, 4.0)]] * 3
    frames = wp.array(rows, dtype=wp.transform, device=device)
    stand = wp.array([[identity] * 4] * 3, dtype=wp.transform, device=device)
    feet = wp.array([[0.18, 0.17, 0.0], [0.18, -0.17, 0.0], [-0.27, 0.17, 0.0], [-0.27, -0.17, 0.0]], dtype=wp.vec3, device=device)
    drawn = np.array([
        [[0.0, 0.05, 0.0], [0.0, -0.05, 0.0], [0.0, 0.05, 0.0], [0.0, 0.0, 0.1]],
        [[0.0, -0.05, 0.0], [0.0, 0.05, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
        [[0.0, 0.05, 0.0], [0.0, -0.05, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
    ], dtype=np.float32)
    offsets = wp.array(drawn, dtype=wp.vec3, device=device)
    reset = wp.array([1, 1, 0], dtype=wp.int32, device=device)
    wp.launch(clear_crowded_start_offsets_kernel, dim=3, inputs=[reset, identity, frames, stand, feet, 0.1],
              outputs=[offsets], device=device)
    expected = drawn.copy()
    expected[0, :2] = 0.0
    np.testing.assert_array_equal(offsets.numpy(), expected)
