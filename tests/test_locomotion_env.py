"""LocomotionEnv smoke tests on 2 CPU worlds: shapes, seeded determinism, masked resets, NaN recovery.

Two environments built with the same seed are stepped in lockstep; every test changes one of them in one way
and checks that exactly the intended worlds differ.
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from grouped_state_checks import assert_grouped_buffers

from decplm.kernels import locomotion as L
from decplm.sim.locomotion_env import LocomotionEnv, LocomotionEnvConfig
from decplm.sim.torch_bridge import TorchVecEnv

WORLDS = 2


@pytest.fixture(scope="module")
def pair():
    config = LocomotionEnvConfig(world_count=WORLDS, seed=3)
    envs = (LocomotionEnv(config, device="cpu"), LocomotionEnv(config, device="cpu"))
    for env in envs:
        env.reset()
    return envs


def step_both(envs, steps, rng):
    for _ in range(steps):
        actions = rng.normal(scale=0.5, size=(WORLDS, 1, 12)).astype(np.float32)
        for env in envs:
            env.actions.assign(actions)
            env.step()
    wp.synchronize()


def snapshot(env):
    return {
        "policy": env.observations["policy"].numpy().copy(),
        "critic": env.observations["critic"].numpy().copy(),
        "joint_q": env.state_0.joint_q.numpy().reshape(WORLDS, -1).copy(),
        "reward": env.reward.numpy().copy(),
        "episode_step": env.episode_step.numpy().copy(),
    }


def test_shapes_and_contract(pair):
    env = pair[0]
    assert env.observations["policy"].shape == (WORLDS, 1, L.OBSERVATION_SIZE)
    assert env.observations["critic"].shape == (WORLDS, 1, L.CRITIC_SIZE)
    assert env.reward_terms.shape == (WORLDS, 1, len(env.reward_term_names))
    assert env.terminated.dtype == wp.bool and env.terminated.shape == (WORLDS,)
    vec = TorchVecEnv(env)
    assert vec.observation_layout.size("policy") == 54 and vec.observation_layout.size("critic") == 59
    obs = env.observations["policy"].numpy()
    assert np.isfinite(obs).all()
    # Standing at reset: gravity straight down in the base frame, legs near nominal.
    critic = env.observations["critic"].numpy()[:, 0]
    np.testing.assert_allclose(critic[:, 6:9], [[0, 0, -1]] * WORLDS, atol=1e-3)
    assert np.abs(critic[:, 12:24]).max() <= 0.05 + 1e-6


def test_seeded_runs_are_identical(pair):
    rng = np.random.default_rng(0)
    step_both(pair, 6, rng)  # eager first step, then the captured graph
    assert pair[0]._graph is not None
    a, b = snapshot(pair[0]), snapshot(pair[1])
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert np.isfinite(a["reward"]).all() and (a["episode_step"] == 6).all()
    assert not np.array_equal(a["policy"][0], a["policy"][1])  # worlds draw their own numbers


def test_masked_reset_touches_only_masked_worlds(pair):
    rng = np.random.default_rng(1)
    step_both(pair, 2, rng)
    pair[0].reset(np.array([False, True]))
    a, b = snapshot(pair[0]), snapshot(pair[1])
    for key in ("policy", "critic", "joint_q", "episode_step"):
        np.testing.assert_array_equal(a[key][0], b[key][0], err_msg=key)
    assert a["episode_step"][1] == 0 and b["episode_step"][1] == 8
    assert not np.array_equal(a["joint_q"][1], b["joint_q"][1])
    # world 0 keeps evolving identically in both envs afterwards
    step_both(pair, 3, rng)
    np.testing.assert_array_equal(snapshot(pair[0])["joint_q"][0], snapshot(pair[1])["joint_q"][0])


def test_nan_world_is_reset_alone(pair):
    rng = np.random.default_rng(2)
    env, reference = pair
    q = env.state_0.joint_q.numpy()
    coords = q.size // WORLDS
    q[coords : coords + 3] = np.nan  # world 1's base position
    env.state_0.joint_q.assign(q)
    step_both(pair, 1, rng)
    a, b = snapshot(env), snapshot(reference)
    assert bool(env.terminated.numpy()[1]) and not bool(env.terminated.numpy()[0])
    assert a["episode_step"][1] == 0
    assert np.isfinite(a["joint_q"]).all() and np.isfinite(a["policy"]).all() and np.isfinite(a["reward"]).all()
    assert np.isfinite(env.final_observations["critic"].numpy()).all()
    for key in ("policy", "critic", "joint_q", "reward", "episode_step"):
        np.testing.assert_array_equal(a[key][0], b[key][0], err_msg=key)
    step_both(pair, 2, rng)
    assert np.isfinite(snapshot(env)["joint_q"]).all()


def test_pinch_load_holds_the_arm_in_the_pinch_pose_and_pushes_the_pad_back_along_the_heading():
    load = L.PinchLoadConfig(probability=1.0, arm_pose_spread=0.0, back=(40.0, 40.0), down=(10.0, 10.0), side=0.0, ramp_time=0.04)
    config = LocomotionEnvConfig(
        world_count=WORLDS, seed=5, pinch_load=load, arm=L.ArmDisturbanceConfig(max_speed=40.0),
        pushes=L.PushConfig(pad_force=0.0, push_velocity=0.0),
    )
    env = LocomotionEnv(config, device="cpu")
    env.reset()
    for _ in range(40):  # 0.8 rad a step: the arm's target arrives within 3 steps, the load is whole 2 steps later
        env.actions.zero_()
        env.step()
    wp.synchronize()
    assert (env.pinch_loaded.numpy() == 1).all() and (env.pinch_load_scale.numpy() == 1.0).all()
    np.testing.assert_allclose(env.arm_targets.numpy()[:, 0], np.tile(load.arm_pose, (WORLDS, 1)), atol=1e-6)
    # The arm follows its targets (PD), so it stands reaching forward like a pinching arm.
    arm = env.joint_positions.numpy()[:, 0, 12:]
    np.testing.assert_allclose(arm[:, 1], load.arm_pose[1], atol=0.25)
    # The force on the pad is 40 N back along the base's heading and 10 N down, in the world frame.
    quat = env.base_poses.numpy()[:, 0, 3:]
    x, y, z, w = quat.T
    heading = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    expected = np.stack([-40 * np.cos(heading), -40 * np.sin(heading), np.full(WORLDS, -10.0)], -1)
    np.testing.assert_allclose(env.applied_pad_forces.numpy()[:, 0], expected, atol=0.5)
    assert np.isfinite(env.observations["policy"].numpy()).all()


def test_buffers_are_grouped_and_readable_by_their_own_names(pair):
    from decplm.sim.locomotion_state import STATE_GROUPS

    assert_grouped_buffers(pair[0], STATE_GROUPS, rebind=("actions", "last_actions"))


def test_a_buffer_name_in_two_groups_is_refused_when_the_env_class_is_made():
    from dataclasses import dataclass

    from decplm.sim.grouped_state import GroupedState

    @dataclass(frozen=True)
    class One:
        reward: object

    @dataclass(frozen=True)
    class Two:
        reward: object

    with pytest.raises(TypeError, match="buffer 'reward' is in both 'a' and 'b'"):
        type("TwoRewards", (GroupedState,), {"state_groups": {"a": One, "b": Two}})
