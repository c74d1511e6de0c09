"""LocomotionEnv smoke tests on 2 CPU worlds: shapes, seeded determinism, masked resets, NaN recovery, and a saved
state continued exactly in another env (or refused by name).

Two environments built with the same seed are stepped in lockstep; every test changes one of them in one way
and checks that exactly the intended worlds differ.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest
import warp as wp
from grouped_state_checks import assert_grouped_buffers, fill_with_junk, state_bytes

from decplm.errors import DecplmError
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


def _assert_same_state(got: dict, want: dict) -> None:
    """Every array of two env states alike, bit for bit, and their other values equal."""
    assert set(got) == set(want)
    for part, arrays in want.items():
        if isinstance(arrays, dict) and part not in ("signature", "host_rng"):
            for name, value in arrays.items():
                np.testing.assert_array_equal(np.asarray(got[part][name]), np.asarray(value), err_msg=f"{part}.{name}")
        else:
            assert got[part] == arrays, part


def test_a_saved_state_continues_the_episodes_exactly_in_another_env():
    """``state_dict`` / ``load_state_dict``: env B, built like env A and stepped with other actions, every buffer the
    state leaves out (its own, Newton's, MuJoCo-Warp's, the observations) then set to NaN or 1, loads A's state; from
    there both step alike, bit for bit (Warp on the CPU is deterministic): observations, rewards, terminations, final
    observations, episode statistics, and the whole state after 30 steps with time-outs, a host reset and a
    ``randomize_dynamics`` in them, under frequent pad forces, kicks, command draws and pinch loads. A had drawn its
    dynamics twice more than B and changed its command distribution (B must take them, and its host RNG, from the
    state). The state is ~0.6 kB a world."""
    from dataclasses import replace

    from decplm.sim.locomotion_env import UNSAVED_BUFFERS
    from decplm.sim.locomotion_state import STATE_GROUPS

    W = 3
    config = LocomotionEnvConfig(
        world_count=W, seed=4, commands=L.VelocityCommandConfig(resample_time=0.2),
        pushes=L.PushConfig(pad_force_hold_time=0.1, push_interval=0.1), pinch_load=L.PinchLoadConfig(probability=0.5, ramp_time=0.1),
        terminations=replace(L.LocomotionTerminationConfig(), episode_length=0.5),
    )
    a, b = (LocomotionEnv(config, device="cpu") for _ in range(2))
    a.randomize_dynamics()
    a.randomize_dynamics()
    a.set_command_config(L.VelocityCommandConfig(lin_vel_x=0.5, lin_vel_y=0.3, ang_vel_z=0.8, resample_time=0.1))
    a.reset()
    b.reset()
    rng, other = np.random.default_rng(0), np.random.default_rng(9)
    for _ in range(30):
        a.actions.assign(rng.normal(scale=0.5, size=(W, 1, 12)).astype(np.float32))
        a.step()
    for _ in range(3):
        b.actions.assign(other.normal(scale=1.5, size=(W, 1, 12)).astype(np.float32))
        b.step()
    state = a.state_dict()
    assert state_bytes(state) / W < 700, f"{state_bytes(state) / W:.0f} bytes a world"

    for group, cls in STATE_GROUPS.items():
        for f in fields(cls):
            if f.name in UNSAVED_BUFFERS:
                fill_with_junk(getattr(getattr(b, group), f.name))
    for array in (b.state_0.body_q, b.state_0.body_qd, b.state_0.body_f, b.state_1.body_q, b.state_1.body_qd, b.state_1.body_f,
                  b.state_1.joint_q, b.state_1.joint_qd, b.control.joint_target_q, b.clean_policy_observations,
                  *b.observations.values(), *b.final_observations.values(), *b.episode_stats.values()):
        fill_with_junk(array)
    for name in ("qpos", "qvel", "qacc", "ctrl", "qfrc_applied", "xfrc_applied"):
        fill_with_junk(getattr(b.solver.mjw_data, name))
    b.load_state_dict(state)
    np.testing.assert_array_equal(b.friction, a.friction)
    np.testing.assert_array_equal(b.model.body_mass.numpy(), a.model.body_mass.numpy())
    for group in ("policy", "critic"):
        np.testing.assert_array_equal(b.observations[group].numpy(), a.observations[group].numpy())

    ended = kicked = 0
    for step in range(30):
        if step == 8:
            for env in (a, b):
                env.reset(np.array([False, True, False]))
        if step == 15:  # a rollout's start: both draw the same dynamics from the restored host RNG
            for env in (a, b):
                env.randomize_dynamics()
        actions = rng.normal(scale=0.5, size=(W, 1, 12)).astype(np.float32)
        for env in (a, b):
            env.actions.assign(actions)
            env.step()
        for name in ("reward", "reward_terms", "terminated", "truncated"):
            np.testing.assert_array_equal(getattr(b, name).numpy(), getattr(a, name).numpy(), err_msg=f"{name} at step {step}")
        for group in ("policy", "critic"):
            np.testing.assert_array_equal(b.observations[group].numpy(), a.observations[group].numpy(), err_msg=f"{group} at step {step}")
            np.testing.assert_array_equal(b.final_observations[group].numpy(), a.final_observations[group].numpy())
        for name, value in a.episode_stats.items():
            np.testing.assert_array_equal(b.episode_stats[name].numpy(), value.numpy(), err_msg=f"{name} at step {step}")
        ended += int((a.terminated.numpy() | a.truncated.numpy()).sum())
        kicked += int(np.abs(a.push_velocities.numpy()).sum() > 0)
    assert ended and kicked and a.pinch_loaded.numpy().any() and np.abs(a.pad_forces.numpy()).sum() > 0
    _assert_same_state(b.state_dict(), a.state_dict())


def test_a_state_for_another_env_is_refused_naming_what_differs_and_changes_nothing(pair):
    env = pair[0]
    state = env.state_dict()
    friction = env.model.shape_material_mu.numpy().copy()
    other_env = {**state, "signature": {**state["signature"], "world_count": 3, "arm_preset": "d1"}}
    with pytest.raises(DecplmError, match=r"world_count: saved 3, this env has 2; arm_preset: saved 'd1', this env has 'sim'"):
        env.load_state_dict(other_env)
    resized = {**state, "disturbances": {**state["disturbances"], "pinch_load": np.zeros((3, 1, 3), np.float32)},
               "dynamics": {**state["dynamics"], "friction": np.zeros(2, np.float64)}}
    with pytest.raises(DecplmError, match=r"disturbances\.pinch_load: saved float32 \(3, 1, 3\), this env has float32 \(2, 1, 3\); "
                                          r"dynamics\.friction: saved float64 \(2,\), this env has float32 \(2,\)"):
        env.load_state_dict(resized)
    with pytest.raises(DecplmError, match=r"host_rng: saved .*this env draws from PCG64"):
        env.load_state_dict({**state, "host_rng": {"bit_generator": "MT19937", "state": {"key": [], "pos": 0}}})
    with pytest.raises(DecplmError, match="the env state has no dynamics: it is no LocomotionEnv state"):
        env.load_state_dict({key: value for key, value in state.items() if key != "dynamics"})
    with pytest.raises(DecplmError, match="format 0, this decplm reads format 1"):
        env.load_state_dict({**state, "format": 0})
    with pytest.raises(DecplmError, match="a checkpoint from before a LocomotionEnv kept one"):
        env.load_state_dict({})
    # Every refused state was refused before anything was written.
    _assert_same_state(env.state_dict(), state)
    np.testing.assert_array_equal(env.model.shape_material_mu.numpy(), friction)
