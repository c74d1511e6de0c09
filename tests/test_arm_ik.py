"""The IK arm reference (``PLMEnvConfig.arm_reference_ik``): the device chain matches the host's kinematics, the
solver reaches a reachable pad goal, and with the zero action a team lifts the 2 kg box."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from decplm.kernels import arm_ik
from decplm.usd.robot import PAD_OFFSET, RobotConfig, build_link_specs, nominal_leg_angles, pad_pose_in_base


@wp.kernel
def _pad_frames(q: wp.array2d(dtype=float), mount: wp.vec3, origins: wp.array(dtype=wp.vec3), axes: wp.array(dtype=int),
                pad_offset: float, frames: wp.array(dtype=wp.transform)):
    i = wp.tid()
    angles = arm_ik.vec6()
    for j in range(6):
        angles[j] = q[i, j]
    frames[i] = arm_ik.pad_frame(angles, mount, origins, axes, pad_offset)


@pytest.fixture(scope="module")
def chain():
    links = build_link_specs(RobotConfig())
    mount, origins, axes = arm_ik.arm_chain(links)
    return links, (wp.vec3(*mount), wp.array(origins, dtype=wp.vec3, device="cpu"), wp.array(axes, dtype=int, device="cpu"))


def _host_pad(links, arm):
    return pad_pose_in_base(links, np.concatenate([nominal_leg_angles(), arm]))


def test_the_device_chain_matches_the_host_kinematics(chain):
    links, device_chain = chain
    rng = np.random.default_rng(0)
    q = rng.uniform(-1.2, 1.2, size=(16, 6)).astype(np.float32)
    frames = wp.zeros(16, dtype=wp.transform, device="cpu")
    wp.launch(_pad_frames, dim=16, inputs=[wp.array(q, dtype=float, device="cpu"), *device_chain, PAD_OFFSET], outputs=[frames], device="cpu")
    for pose, arm in zip(frames.numpy(), q):
        host = _host_pad(links, arm.astype(np.float64))
        np.testing.assert_allclose(pose[:3], host[:3, 3], atol=1e-5)
        x, y, z, w = pose[3:]
        rotation = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])
        np.testing.assert_allclose(rotation, host[:3, :3], atol=1e-5)


@pytest.mark.parametrize("squeeze", [0.0, 0.03])
def test_the_solver_reaches_a_reachable_pad_goal(chain, squeeze):
    """Goals are pad frames of random arm poses; the solver starts 0.3 rad away on every joint. With a squeeze (past
    its ramp), each robot's frame sits its share of the squeeze behind the goal (random shares), so reaching the
    goal means pushing exactly ``squeeze × share`` along the normal."""
    from scipy.spatial.transform import Rotation

    links, device_chain = chain
    rng = np.random.default_rng(1)
    count = 12
    goal_arms = rng.uniform(-0.8, 0.8, size=(count, 6))
    goal_arms[:, 1] = rng.uniform(0.6, 1.3, size=count)  # a reaching shoulder, as at the contact poses
    start = goal_arms + rng.choice([-0.3, 0.3], size=goal_arms.shape)
    goals = [_host_pad(links, arm) for arm in goal_arms]
    shares = rng.uniform(0.0, 1.0, (count, 1))
    cf = np.zeros((count, 1, 7), dtype=np.float32)
    for i, g in enumerate(goals):
        cf[i, 0, :3], cf[i, 0, 3:] = g[:3, 3] - squeeze * shares[i, 0] * g[:3, 0], Rotation.from_matrix(g[:3, :3]).as_quat()
    dev = "cpu"
    f32 = lambda a: wp.array(np.asarray(a, dtype=np.float32), dtype=float, device=dev)
    limits = np.array([(-2.36, 2.36)] * 12 + [(-2.36, 2.36), (-1.57, 1.57), (-1.57, 1.57), (-2.36, 2.36), (-1.57, 1.57), (-2.36, 2.36)])
    lower, upper = (f32(np.broadcast_to(limits[:, k], (count, 1, 18))) for k in (0, 1))
    solution = f32(start[:, None, :])
    hold = wp.array(cf, dtype=wp.transform, device=dev)  # the goal's height: the shown frame's at the first step
    rest_pose = np.zeros((count, 7), dtype=np.float32)
    rest_pose[:, 6] = 1.0
    for _ in range(10):  # control steps, not a fresh episode: episode_step 1
        arm_ik.solve_arm_ik(
            wp.array(cf, dtype=wp.transform, device=dev), wp.zeros((count, 1), dtype=wp.vec4, device=dev), wp.ones(count, dtype=wp.int32, device=dev),
            f32(np.full(count, 3.5 if squeeze else 1.0)),
            wp.array(rest_pose, dtype=wp.transform, device=dev), f32(np.zeros(count)), f32(goal_arms[:, None, :]), lower, upper,
            device_chain, PAD_OFFSET, squeeze, f32(shares), 2.0, 1.0, 8, 0.0, 0.0, 0.0, 0.0, 0.0, hold,
            wp.zeros((count, 1), dtype=wp.vec2, device=dev), solution,
            wp.zeros((count, 1), dtype=wp.vec3, device=dev),
        )
    for arm, goal in zip(solution.numpy()[:, 0], goals):
        reached = _host_pad(links, arm.astype(np.float64))
        assert np.linalg.norm(reached[:3, 3] - goal[:3, 3]) < 0.003
        assert reached[:3, 0] @ goal[:3, 0] > 0.999


def _random_frames(seed: int, count: int) -> tuple[np.random.Generator, np.ndarray, np.ndarray]:
    """``(rng, yaw (count,), frames (count, 1, 7))``: contact frames at random points within 0.6 m of the base,
    turned by ``yaw`` about z."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    yaw = rng.uniform(-np.pi, np.pi, count)
    frames = np.zeros((count, 1, 7), dtype=np.float32)
    frames[:, 0, :3] = rng.uniform(-0.6, 0.6, (count, 3))
    frames[:, 0, 3:] = Rotation.from_euler("z", yaw[:, None]).as_quat()
    return rng, yaw, frames


def test_the_feed_forward_is_the_velocity_of_a_base_held_to_the_frame(chain):
    """Before the squeeze the holds are zero and the base reference is the feed-forward alone: the planar velocity
    of the base's origin, rigidly attached to the shown frame as the frame moves by its command (v_cf in the frame's
    heading, w_z), in the base's axes, and the yaw rate."""
    from scipy.spatial.transform import Rotation

    _, device_chain = chain
    count = 8
    rng, yaw, frames = _random_frames(5, count)
    commands = rng.uniform(-0.4, 0.4, (count, 1, 4)).astype(np.float32)
    dev = "cpu"
    f32 = lambda a: wp.array(np.asarray(a, dtype=np.float32), dtype=float, device=dev)
    limits = np.broadcast_to(np.array([-2.0, 2.0]), (count, 1, 18, 2))
    reference = wp.zeros((count, 1), dtype=wp.vec3, device=dev)
    rest_pose = np.zeros((count, 7), dtype=np.float32)
    rest_pose[:, 6] = 1.0
    arm_ik.solve_arm_ik(
        wp.array(frames, dtype=wp.transform, device=dev), wp.array(commands, dtype=wp.vec4, device=dev),
        wp.ones(count, dtype=wp.int32, device=dev), f32(np.full(count, 0.5)), wp.array(rest_pose, dtype=wp.transform, device=dev),
        f32(np.zeros(count)), f32(np.zeros((count, 1, 6))), f32(limits[..., 0]), f32(limits[..., 1]), device_chain, PAD_OFFSET,
        0.06, f32(np.ones((count, 1))), 2.0, 1.0, 1, arm_ik.BASE_HOLD_GAIN, arm_ik.BASE_YAW_GAIN, 0.0, 1.0, 0.0,
        wp.array(frames, dtype=wp.transform, device=dev), wp.zeros((count, 1), dtype=wp.vec2, device=dev), f32(np.zeros((count, 1, 6))), reference,
    )
    for got, frame, command, angle in zip(reference.numpy()[:, 0], frames[:, 0], commands[:, 0], yaw):
        frame_velocity = Rotation.from_euler("z", angle).apply([command[0], command[1], 0.0])  # frame heading -> base axes
        base_velocity = frame_velocity + np.cross([0.0, 0.0, command[2]], -frame[:3])  # the base's origin is at 0
        np.testing.assert_allclose(got, [base_velocity[0], base_velocity[1], command[2]], atol=1e-5)


def test_the_base_hold_walks_back_along_the_normal_and_the_face_at_their_own_gains(chain):
    """After the squeeze starts, the base reference's x-y is the base hold's gain times the shown frame's drift off
    the held one along the held normal, plus the tangential gain times the drift across it (the feed-forward off)."""
    _, device_chain = chain
    count = 8
    rng, yaw, held = _random_frames(7, count)
    shown = held.copy()
    drift = rng.uniform(-0.05, 0.05, (count, 2))
    shown[:, 0, :2] += drift
    dev = "cpu"
    f32 = lambda a: wp.array(np.asarray(a, dtype=np.float32), dtype=float, device=dev)
    limits = np.broadcast_to(np.array([-2.0, 2.0]), (count, 1, 18, 2))
    rest_pose = np.zeros((count, 7), dtype=np.float32)
    rest_pose[:, 6] = 1.0
    for gain, tangential in ((3.0, 0.0), (0.0, 2.0), (1.5, 0.5)):
        reference = wp.zeros((count, 1), dtype=wp.vec3, device=dev)
        arm_ik.solve_arm_ik(
            wp.array(shown, dtype=wp.transform, device=dev), wp.zeros((count, 1), dtype=wp.vec4, device=dev),
            wp.ones(count, dtype=wp.int32, device=dev), f32(np.full(count, 3.5)), wp.array(rest_pose, dtype=wp.transform, device=dev),
            f32(np.zeros(count)), f32(np.zeros((count, 1, 6))), f32(limits[..., 0]), f32(limits[..., 1]), device_chain, PAD_OFFSET,
            0.06, f32(np.ones((count, 1))), 2.0, 1.0, 1, gain, arm_ik.BASE_YAW_GAIN, tangential, 0.0, 0.0,
            wp.array(held, dtype=wp.transform, device=dev), wp.zeros((count, 1), dtype=wp.vec2, device=dev), f32(np.zeros((count, 1, 6))), reference,
        )
        normal = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
        along = np.sum(drift * normal, axis=1, keepdims=True) * normal
        expected = gain * along + tangential * (drift - along)
        np.testing.assert_allclose(reference.numpy()[:, 0, :2], expected, atol=1e-5)
        np.testing.assert_allclose(reference.numpy()[:, 0, 2], 0.0, atol=1e-5)  # the frame did not turn


def _heading(frames: np.ndarray) -> np.ndarray:
    """Angle [rad] of each contact frame's normal (its x axis) in the base's x-y plane, from ``(..., 7)`` transforms."""
    from scipy.spatial.transform import Rotation

    normals = Rotation.from_quat(frames.reshape(-1, 7)[:, 3:]).apply([1.0, 0.0, 0.0])
    return np.arctan2(normals[:, 1], normals[:, 0]).reshape(frames.shape[:-1])


TURN_CHECKED = 0.004
"""Smallest turn [rad] of a shown frame off its held heading at which the heading hold's command is checked (the
stage-5 low level stands firm enough that the frames of this test turn at most 0.009 rad; stage 4's turned more)."""


def test_with_the_ik_reference_the_zero_action_lifts_the_box(tmp_path):
    """No randomization, 2 kg, 2 robots, the frozen low level: the zero action's arm targets are the solver's, its
    base command is the base hold (none before the squeeze, then walking toward the held frame along its normal and
    turning back to its heading), and the box rises with the target in every world (14-15 cm at 4.5 s with the 6 cm
    squeeze when this was written; without the base hold, the pad slid up the box)."""
    from pathlib import Path

    from decplm.kernels.randomization import RandomizationConfig
    from decplm.sim.low_level import FrozenLocomotionController
    from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
    from decplm.train.plm_task import training_scene_config
    from decplm.usd.scene import write_scene_usd

    path = write_scene_usd(tmp_path / "scene.usda", training_scene_config(2))
    config = PLMEnvConfig(world_count=2, device="cpu", phase=2, seed=3, randomize=False, observation_noise=False,
                          randomization=RandomizationConfig(payload_mass_range=(2.0, 2.0)), arm_reference_ik=True, arm_squeeze_reference=0.06)
    # Stage 5 of the low level, the one the shipped team bundles and TURN_CHECKED was measured on (the stage-6
    # locomotion.pt gives way faster under the squeeze's couple, so the one-step lag below outgrows its tolerance).
    low_level = FrozenLocomotionController.from_checkpoint(str(Path(__file__).parents[1] / "assets/policies/high_level.pt"), 2, 2, "cpu")
    env = PLMEnv(path, config, low_level=low_level)
    env.reset()
    rest = env.payload_rest_height.numpy()
    raised, held, offsets, turns = [], [], [], []
    squeeze_start = config.timeline.lift_start_time - config.arm_squeeze_ramp
    for _ in range(round(4.5 / config.control_dt)):
        time = env.episode_time.numpy()[0]
        env.actions.zero_()
        env.step()
        assert not env.terminated.numpy().any() and not env.unstable.numpy().any()
        limits = env.joint_lower.numpy()[..., 12:], env.joint_upper.numpy()[..., 12:]
        np.testing.assert_allclose(env.joint_targets.numpy()[..., 12:], np.clip(env.arm_ik_solution.numpy(), *limits), atol=1e-6)
        command, reference = env.base_commands.numpy(), env.base_reference.numpy()
        np.testing.assert_allclose(command, np.clip(reference, -1.0, 1.0), atol=1e-6)
        shown, hold = env.held_contact_frames.numpy(), env.arm_ik_hold.numpy()
        drift = (shown[..., :2] - hold[..., :2]).reshape(-1, 2)
        across = np.stack([np.cos(_heading(hold)), np.sin(_heading(hold))], axis=-1).reshape(-1, 2)
        along = np.sum(drift * across, axis=1, keepdims=True) * across  # the hold's share: along the frame's normal
        assert config.arm_reference_tangential_hold_gain == arm_ik.BASE_HOLD_TANGENTIAL_GAIN == 0.0
        drift = along  # a drift along the face is left alone as shipped
        turn = (_heading(shown) - _heading(hold) + np.pi) % (2 * np.pi) - np.pi
        if time < squeeze_start - 1e-6:
            assert not reference.any(), "a base hold before the squeeze"
        else:  # the step's solver saw the frame one physics step earlier than this: direction and size, not digits
            walk = reference[..., :2].reshape(-1, 2)
            for w_z, angle in zip(reference[..., 2].ravel(), turn.ravel()):  # the heading hold turns the base back
                if abs(angle) > TURN_CHECKED:
                    expected = arm_ik.BASE_YAW_GAIN * angle  # within 30 %, and 0.005 rad/s for the step's lag
                    assert w_z * angle > 0 and abs(w_z - expected) < 0.3 * abs(expected) + 0.005, f"w_z {w_z} for a turn of {angle} rad"
            turns.append(np.abs(turn).max())
            for w, d in zip(walk, drift):
                if np.linalg.norm(d) > 0.005:
                    assert w @ d / (np.linalg.norm(w) * np.linalg.norm(d)) > 0.9, f"the base walks {w}, the frame went {d}"
                    assert abs(np.linalg.norm(w) / (arm_ik.BASE_HOLD_GAIN * np.linalg.norm(d)) - 1.0) < 0.2
            held.append(np.linalg.norm(drift, axis=1).max())
            offsets.append(env.arm_ik_lift.numpy()[..., 1])
        raised.append(env.payload_poses.numpy()[:, 2] - rest)
    raised = np.array(raised)
    assert raised[: round(2.9 / config.control_dt)].max() < 0.01, "the box rose before the lift"
    assert raised[-1].min() > 0.08, f"the zero action did not lift the box: {raised[-1]}"
    assert max(held) > 0.005, "the pad's push never moved the base: the hold went untested"
    assert max(turns) > TURN_CHECKED, "the shown frame never turned: the heading hold went untested"
    offsets = np.array(offsets)
    assert offsets.min() >= 0.0 and offsets.max() <= 0.1 + 1e-6, "the lift hold left its range"
    assert offsets.max() > 0.005, "the lift hold never raised the goal (the box lags the ramping target)"


def test_the_base_hold_waits_for_a_frame_shown_every_step(tmp_path):
    """With ``bT_cf`` refreshed at 5 Hz (cf_init's annealing) a drift would hold between refreshes and keep the base
    walking: the base and lift holds are off, and the zero action's base command stays zero through the squeeze and
    into the lift."""
    from decplm.kernels.observations import ObservationConfig
    from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
    from decplm.train.plm_task import training_scene_config
    from decplm.usd.scene import write_scene_usd

    path = write_scene_usd(tmp_path / "scene.usda", training_scene_config(2))
    config = PLMEnvConfig(world_count=1, device="cpu", phase=2, seed=3, randomize=False, observation_noise=False, arm_reference_ik=True,
                          arm_squeeze_reference=0.06, observation=ObservationConfig(contact_frame_update_rate=5.0))
    env = PLMEnv(path, config)
    env.reset()
    for _ in range(round(3.5 / config.control_dt)):  # into the lift
        env.actions.zero_()
        env.step()
        assert not env.base_reference.numpy().any() and not env.base_commands.numpy().any()
        assert not env.arm_ik_lift.numpy()[..., 1].any(), "a lift hold on a frame shown at 5 Hz"
    assert env.pad_normal_force.numpy().max() > 5.0, "the squeeze never pressed: the test saw no push to hold against"


@pytest.mark.parametrize("name", ["arm_reference_base_hold_gain", "arm_reference_feedforward", "arm_reference_tangential_hold_gain",
                                  "arm_reference_grip_gain", "arm_reference_grip_margin", "arm_reference_grip_floor"])
def test_the_reference_gains_must_be_finite_and_not_negative(name):
    from decplm.errors import DecplmError
    from decplm.sim.plm_env import PLMEnvConfig

    for bad in (-0.5, float("nan"), float("inf")):
        with pytest.raises(DecplmError, match=f"{name} must be a finite number >= 0"):
            PLMEnvConfig(**{name: bad})
    assert getattr(PLMEnvConfig(**{name: 0.0}), name) == 0.0


@wp.kernel
def _grip_steps(depth: wp.array(dtype=float), forces: wp.array(dtype=wp.vec3), poses: wp.array(dtype=wp.transform), gain: float,
                margin: float, floor: float, dt: float, pushed: float, out: wp.array(dtype=float)):
    i = wp.tid()
    out[i] = arm_ik.grip_depth(depth[i], forces[i], poses[i], gain, margin, floor, dt, pushed)


def test_the_grip_loop_presses_for_its_load_against_a_numpy_reference():
    """One step of the grip loop against the law written out in NumPy: the depth moves by gain × dt × (max(floor,
    margin × tangential) − normal), the normal force pressing along the pad's −x, the tangential what is left of the
    force; clamped to [−pushed, GRIP_MAX_DEPTH]; a NaN force leaves the depth."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(4)
    count = 64
    rotations = Rotation.random(count, random_state=5)
    outward = rotations.apply([1.0, 0.0, 0.0])
    normal = rng.uniform(-5.0, 80.0, count)  # a negative one: the pad pulled (a sticky solver) reads as 0 N pressed
    tangent = np.cross(outward, rng.normal(size=(count, 3)))
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    tangential = rng.uniform(0.0, 40.0, count)
    forces = -normal[:, None] * outward + tangential[:, None] * tangent
    forces[0] = np.nan
    depth = rng.uniform(-0.03, 0.03, count)
    depth[1], depth[2] = 0.0599, -0.0299  # next to the clamps
    poses = np.zeros((count, 7))
    poses[:, :3] = rng.uniform(-1.0, 1.0, (count, 3))
    poses[:, 3:] = rotations.as_quat()
    gain, margin, floor, dt, pushed = 0.002, 2.5, 20.0, 0.02, 0.03
    out = wp.zeros(count, dtype=float, device="cpu")
    wp.launch(_grip_steps, dim=count, inputs=[wp.array(depth.astype(np.float32), dtype=float, device="cpu"),
                                              wp.array(forces.astype(np.float32), dtype=wp.vec3, device="cpu"),
                                              wp.array(poses.astype(np.float32), dtype=wp.transform, device="cpu"),
                                              gain, margin, floor, dt, pushed], outputs=[out], device="cpu")
    target = np.maximum(floor, margin * tangential)
    expected = np.clip(depth + gain * dt * (target - np.maximum(normal, 0.0)), -pushed, 0.06)
    expected[0] = depth[0]
    np.testing.assert_allclose(out.numpy(), expected, atol=2e-6)
    big = wp.zeros(1, dtype=float, device="cpu")  # a pad far short of its load goes deeper, to the clamp at most
    wp.launch(_grip_steps, dim=1, inputs=[wp.array([0.0599], dtype=float, device="cpu"), wp.array([wp.vec3(0.0, 0.0, 0.0)], dtype=wp.vec3, device="cpu"),
                                          wp.array(poses[:1].astype(np.float32), dtype=wp.transform, device="cpu"), 1.0, margin, floor, dt, pushed],
              outputs=[big], device="cpu")
    assert big.numpy()[0] == pytest.approx(0.06)


def test_the_grip_loop_needs_the_ik_reference():
    from decplm.errors import DecplmError
    from decplm.sim.plm_env import PLMEnvConfig

    with pytest.raises(DecplmError, match="arm_reference_grip_gain needs the IK arm reference"):
        PLMEnvConfig(arm_reference_grip_gain=0.002)
    assert PLMEnvConfig(arm_reference_grip_gain=0.002, arm_reference_ik=True).arm_reference_grip_gain == 0.002


def test_with_the_grip_loop_the_pads_press_what_it_asks(tmp_path):
    """The zero action on the IK reference lifting the 2 kg box (no randomization, 2 robots, the frozen low level),
    the grip loop asking a fixed force of every pad (margin 0, so the floor alone): a second after the lift starts,
    the pads press within 30 % of 25 N with a floor of 25 N and of 70 N with one of 70 N (the fixed 6 cm squeeze
    alone presses 41 N here, the loop 23.7 and 69.7 N when this was written), and the box is up in both."""
    from pathlib import Path

    from decplm.kernels.randomization import RandomizationConfig
    from decplm.sim.low_level import FrozenLocomotionController
    from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
    from decplm.train.plm_task import training_scene_config
    from decplm.usd.scene import write_scene_usd

    path = write_scene_usd(tmp_path / "scene.usda", training_scene_config(2))
    legs = str(Path(__file__).parents[1] / "assets/policies/high_level.pt")
    for floor in (25.0, 70.0):
        config = PLMEnvConfig(world_count=1, device="cpu", phase=2, seed=3, randomize=False, observation_noise=False,
                              randomization=RandomizationConfig(payload_mass_range=(2.0, 2.0)), arm_reference_ik=True,
                              arm_squeeze_reference=0.06, arm_reference_grip_gain=0.004, arm_reference_grip_margin=0.0,
                              arm_reference_grip_floor=floor)
        env = PLMEnv(path, config, low_level=FrozenLocomotionController.from_checkpoint(legs, 1, 2, "cpu"))
        env.reset()
        pressed = []
        for _ in range(round((config.timeline.lift_start_time + 1.5) / config.control_dt)):
            env.actions.zero_()
            env.step()
            assert not env.terminated.numpy().any()
            if env.episode_time.numpy()[0] > config.timeline.lift_start_time + 1.0:
                pressed.append(env.pad_normal_force.numpy()[0])
        pressed = np.mean(pressed, axis=0)
        assert np.all(np.abs(pressed - floor) < 0.3 * floor), f"pads pressed {pressed} N for a floor of {floor} N"
        depth = env.arm_ik_grip.numpy()[0]
        assert np.all(depth > -0.06) and np.all(depth < 0.06), f"the grip depth {depth} sits at a clamp"
        assert env.payload_poses.numpy()[0, 2] - env.payload_rest_height.numpy()[0] > 0.03, "the box is not up"
