"""The pinch-lift-move environment: shapes, determinism, masked resets, reward sums, phases, NaN isolation,
graph == eager, and physics that can do the task (a scripted pinch lifts the box; 100 kg does not move)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from grouped_state_checks import assert_grouped_buffers, fill_with_junk, state_bytes

from decplm.errors import DecplmError
from decplm.kernels.observations import ACTOR_OBSERVATION_SIZE, critic_observation_size
from decplm.kernels.rewards import TERM_COUNT, TERM_NAMES
from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
from decplm.sim.scene import load_scene
from decplm.sim.scripted import ScriptedPinchLift
from decplm.usd.scene import SceneConfig, write_scene_usd


@pytest.fixture(scope="module")
def scene_path(tmp_path_factory):
    return write_scene_usd(tmp_path_factory.mktemp("plm") / "box2.usda", SceneConfig(payload="box", robot_count=2))


def make_env(scene_path, **overrides) -> PLMEnv:
    config = PLMEnvConfig(**{"world_count": 2, "device": "cpu", "phase": 3, **overrides})
    return PLMEnv(scene_path, config)


def random_actions(rng, env) -> np.ndarray:
    return rng.uniform(-0.3, 0.3, size=(env.world_count, env.robot_count, env.action_size)).astype(np.float32)


@pytest.fixture(scope="module")
def env(scene_path):
    return make_env(scene_path, seed=7)


def test_shapes_match_declared_sizes(env):
    W, R = 2, 2
    assert env.observations["policy"].shape == (W, R, ACTOR_OBSERVATION_SIZE)
    assert env.observations["critic"].shape == (W, R, critic_observation_size(R))
    assert sum(size for _, size in env.observation_fields["policy"]) == ACTOR_OBSERVATION_SIZE
    assert sum(size for _, size in env.observation_fields["critic"]) == critic_observation_size(R)
    env.actions.zero_()
    env.step()
    assert env.reward.shape == (W, R) and env.reward_terms.shape == (W, R, TERM_COUNT)
    assert env.terminated.shape == (W,) and env.truncated.shape == (W,)
    assert len(env.reward_term_names) == TERM_COUNT
    assert np.all(np.isfinite(env.observations["policy"].numpy()))


def test_critic_without_the_payload_state_sees_the_robots_clean_inputs_only(scene_path):
    # critic_payload_state=False, the paper's critic: robot r's critic group is robots r, r+1, ...'s clean actor
    # inputs and nothing more; the actor's group is unchanged.
    env = make_env(scene_path, critic_payload_state=False)
    env.actions.zero_()
    env.step()
    W, R = 2, 2
    assert env.observations["critic"].shape == (W, R, R * ACTOR_OBSERVATION_SIZE)
    assert [name for name, _ in env.observation_fields["critic"]][-1] == "other_1/previous_action"
    assert env.observations["policy"].shape == (W, R, ACTOR_OBSERVATION_SIZE)
    clean, critic = env.clean_actor_observations.numpy(), env.observations["critic"].numpy()
    for r in range(R):
        np.testing.assert_array_equal(critic[:, r], np.concatenate([clean[:, (r + k) % R] for k in range(R)], axis=-1))


def test_buffers_are_grouped_and_readable_by_their_own_names(env):
    """Every buffer sits in one group of the env's state; its own name on the env is the same array, and assigning
    that name (which would leave the step writing the old array) is refused."""
    from decplm.sim.plm_state import STATE_GROUPS

    assert_grouped_buffers(env, STATE_GROUPS, rebind=("actions", "noisy_actions"))


def test_per_term_rewards_sum_to_the_reward(env):
    rng = np.random.default_rng(0)
    for _ in range(5):
        env.actions.assign(random_actions(rng, env))
        env.step()
        weights = env.term_weights.numpy()
        np.testing.assert_allclose((env.reward_terms.numpy() * weights).sum(axis=2), env.reward.numpy(), rtol=1e-5, atol=1e-5)


def test_same_seed_same_observations_after_20_steps(scene_path, env):
    other = make_env(scene_path, seed=7, world_count=2)
    third = make_env(scene_path, seed=8, world_count=2)
    env.reset()
    env.step_counter.zero_()
    for e in (other, third):
        e.reset()
        e.step_counter.zero_()
    for e in (env, other, third):
        e.reset()
    rng_a, rng_b, rng_c = (np.random.default_rng(1) for _ in range(3))
    for _ in range(20):
        for e, rng in ((env, rng_a), (other, rng_b), (third, rng_c)):
            e.actions.assign(random_actions(rng, e))
            e.step()
    a, b, c = (e.observations["policy"].numpy() for e in (env, other, third))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c), "a different seed should give different noise and starts"


def _random_low_level(world_count: int, robot_count: int):
    """A frozen low-level policy of small random weights: its last actions are state the step carries."""
    from decplm.sim.low_level import FrozenLocomotionController
    from decplm.sim.policy_weights import MLPWeights

    rng = np.random.default_rng(5)
    sizes = [54, 32, 12]
    weights = MLPWeights(
        weights=tuple(rng.normal(0, 0.05, (o, i)).astype(np.float32) for i, o in zip(sizes[:-1], sizes[1:])),
        biases=tuple(rng.normal(0, 0.05, o).astype(np.float32) for o in sizes[1:]),
        input_mean=np.zeros(54, np.float32),
        input_inv_std=np.ones(54, np.float32),
    )
    return FrozenLocomotionController(weights, world_count, robot_count, "cpu")


def test_a_saved_state_continues_the_episodes_exactly_in_another_env(scene_path):
    """``state_dict`` / ``load_state_dict``: env B, built like env A and stepped with other actions, every buffer the
    state leaves out (its own, Newton's, MuJoCo-Warp's, the low level's) then set to NaN or 1, loads A's state; from
    there both step alike, bit for bit (Warp on the CPU is deterministic): observations, rewards, terminations,
    final observations, and the whole state after 30 steps with a forced reset and lost robots in them. A was put in
    another phase, contact-frame mode and payload-mass range than its config's (B must take them from the state),
    and one world started a new episode after A's model was last randomized (B must write the model from what it
    was written from, not from that world's new draws). The IK reference with its grip loop, the loss of a robot
    and a frozen low level each carry state of their own. The state is ~1 kB a robot."""
    from dataclasses import fields

    from decplm.sim.plm_env import UNSAVED_BUFFERS
    from decplm.sim.plm_state import STATE_GROUPS

    W, R = 3, 2
    config = PLMEnvConfig(world_count=W, device="cpu", phase=3, seed=3, stagger_episodes=True, arm_reference_ik=True,
                          arm_squeeze_reference=0.06, arm_reference_grip_gain=2e-4, robot_loss_time=0.3)
    a, b = (PLMEnv(load_scene(scene_path, W, "cpu"), config, low_level=_random_low_level(W, R)) for _ in range(2))
    a.set_phase(2)
    a.set_observation(replace(a.config.observation, cf_init=True, contact_frame_update_rate=5.0, cf_init_world_share=0.5))
    a.set_payload_mass_range((2.0, 8.0))
    a.reset()
    rng, other = np.random.default_rng(0), np.random.default_rng(9)
    for step in range(30):
        if step == 25:  # a rollout's start, then a world that draws anew before the save
            a.randomize_model()
            a.reset_worlds(np.array([True, False, False]))
        a.actions.assign(random_actions(rng, a))
        a.step()
    for _ in range(3):
        b.actions.assign(random_actions(other, b) * 3.0)
        b.step()
    state = a.state_dict()
    assert state_bytes(state) / W < 1100 * R + 300, f"{state_bytes(state) / W:.0f} bytes a world"

    for group, cls in STATE_GROUPS.items():
        for f in fields(cls):
            if f.name in UNSAVED_BUFFERS:
                fill_with_junk(getattr(getattr(b, group), f.name))
    for array in (b.state_0.body_q, b.state_0.body_qd, b.state_0.body_f, b.state_1.body_q, b.state_1.body_qd, b.state_1.body_f,
                  b.state_1.joint_q, b.state_1.joint_qd, b.clean_actor_observations, *b.observations.values(),
                  *b.final_observations.values(), b.low_level.policy.inputs, b.low_level.policy.outputs):
        fill_with_junk(array)
    for name in ("qpos", "qvel", "qacc", "ctrl", "qfrc_applied", "xfrc_applied"):
        fill_with_junk(getattr(b.solver.mjw_data, name))
    b.load_state_dict(state)
    assert b.phase == 2 and b.config.observation == a.config.observation and b.payload_mass_range_override == (2.0, 8.0)
    for group in ("policy", "critic"):
        np.testing.assert_array_equal(b.observations[group].numpy(), a.observations[group].numpy())

    for step in range(30):
        if step == 10:
            for env in (a, b):
                env.forced_reset.assign(np.array([0, 1, 0], np.int32))
        actions = random_actions(rng, a)
        for env in (a, b):
            env.actions.assign(actions)
            env.step()
        for name in ("reward", "reward_terms", "terminated", "truncated", "robot_lost"):
            np.testing.assert_array_equal(getattr(b, name).numpy(), getattr(a, name).numpy(), err_msg=f"{name} at step {step}")
        for group in ("policy", "critic"):
            np.testing.assert_array_equal(b.observations[group].numpy(), a.observations[group].numpy(), err_msg=f"{group} at step {step}")
            np.testing.assert_array_equal(b.final_observations[group].numpy(), a.final_observations[group].numpy())
    assert a.episode_step.numpy()[1] < 30 and a.robot_lost.numpy().any()  # the forced reset, the losses happened
    after_a, after_b = a.state_dict(), b.state_dict()
    for part, arrays in after_a.items():
        if isinstance(arrays, dict) and part != "signature":
            for name, value in arrays.items():
                np.testing.assert_array_equal(np.asarray(after_b[part][name]), np.asarray(value), err_msg=f"{part}.{name}")


def test_a_state_for_another_env_is_refused_naming_what_differs_and_changes_nothing(env):
    state = env.state_dict()
    other_env = {**state, "signature": {**state["signature"], "world_count": 3, "payload": "log"}}
    with pytest.raises(DecplmError, match=r"world_count: saved 3, this env has 2; payload: saved 'log', this env has 'box'"):
        env.load_state_dict(other_env)
    resized = {**state, "task": {**state["task"], "payload_commands": np.zeros((3, 4), np.float32)}}
    with pytest.raises(DecplmError, match=r"task\.payload_commands: saved float32 \(3, 4\), this env has float32 \(2, 4\)"):
        env.load_state_dict(resized)
    with pytest.raises(DecplmError, match=r"low_level: saved \['last_actions'\], which this env's low-level controller does not keep"):
        env.load_state_dict({**state, "low_level": {"last_actions": np.zeros((2, 2, 12), np.float32)}})
    with pytest.raises(DecplmError, match="format 0, this decplm reads format 1"):
        env.load_state_dict({**state, "format": 0})
    after = env.state_dict()  # every refused state was refused before anything was written
    for part, arrays in state.items():
        if isinstance(arrays, dict) and part != "signature":
            for name, value in arrays.items():
                np.testing.assert_array_equal(np.asarray(after[part][name]), np.asarray(value), err_msg=f"{part}.{name}")


def test_the_model_change_replayed_from_a_graph_is_the_eager_one(scene_path, device):
    """randomize_model's notification of the solver is recorded as a graph on its second call and replayed after:
    every MuJoCo-Warp model array, and the bodies a few steps on, as the eager notification (capture off) leaves them
    (on the CPU bit for bit; a GPU's atomics may order sums differently)."""
    import warp as wp

    envs = [make_env(scene_path, world_count=3, seed=5, capture_graph=capture, device=device) for capture in (True, False)]
    rng = np.random.default_rng(0)
    for _ in range(4):  # the first call is eager, the second records, the rest replay
        actions, masses = random_actions(rng, envs[0]), rng.uniform(0.2, 9.0, 3)
        for env in envs:
            env.reset()
            env.randomize_model()
            env.set_payload_mass(masses)
            env.actions.assign(actions)
            for _ in range(3):
                env.step()
        graphed, eager = (env.solver.mjw_model for env in envs)
        for name in dir(graphed):
            if isinstance(value := getattr(graphed, name, None), wp.array) and value.size:
                np.testing.assert_allclose(value.numpy(), getattr(eager, name).numpy(), rtol=0 if device == "cpu" else 1e-6,
                                           atol=0 if device == "cpu" else 1e-9, err_msg=name)
        np.testing.assert_allclose(envs[0].state_0.body_q.numpy(), envs[1].state_0.body_q.numpy(), atol=1e-5)
    assert set(envs[0]._notify_graphs) == {int(f) for f in envs[0]._notify_seen} and all(envs[0]._notify_graphs.values())
    assert not envs[1]._notify_graphs  # capture off: every notification eager


def test_a_model_change_that_cannot_be_recorded_runs_eagerly_with_a_warning(scene_path):
    import newton
    import warp as wp

    env = make_env(scene_path, world_count=2)
    real = env.solver.notify_model_changed
    calls = []

    def notify(flags):
        capturing = wp.get_device(env.device).is_capturing
        calls.append(capturing)
        if capturing:
            raise RuntimeError("a host read inside")
        real(flags)

    env.solver.notify_model_changed = notify
    flags = int(newton.ModelFlags.SHAPE_PROPERTIES)
    env._notify_model_changed(flags)  # a first call: eager
    with pytest.warns(RuntimeWarning, match="could not be captured as a graph .*a host read inside.*runs eagerly"):
        env._notify_model_changed(flags)  # the recording fails: eager instead
    env._notify_model_changed(flags)  # and eager from then on, never recorded again
    assert calls == [False, True, False, False] and env._notify_graphs[flags] is None


def test_masked_reset_touches_only_masked_worlds(env):
    rng = np.random.default_rng(2)
    env.reset()
    start = env.state_0.joint_q.numpy().copy()
    for _ in range(10):
        env.actions.assign(random_actions(rng, env))
        env.step()
    moved = env.state_0.joint_q.numpy().copy()
    time_before = env.episode_time.numpy().copy()
    env.reset_worlds(np.array([True, False]))
    after = env.state_0.joint_q.numpy()
    q_per_world = len(after) // 2
    np.testing.assert_array_equal(after[q_per_world:], moved[q_per_world:])  # world 1 untouched
    assert not np.allclose(after[:q_per_world], moved[:q_per_world])
    assert env.episode_time.numpy()[0] == 0.0 and env.episode_time.numpy()[1] == time_before[1]
    # The reset world starts where a reset puts it (payload at rest at the origin).
    payload = env.scene.payload_q_index[0]
    np.testing.assert_allclose(after[payload : payload + 3], start[payload : payload + 3], atol=1e-6)


def test_staggered_first_episodes_time_out_at_their_own_limits_and_are_not_counted(scene_path, env):
    """stagger_episodes: a reset of every world gives each first episode its own end, a time-out left out of the
    episode statistics; the world's next episode runs its full length."""
    assert not env.stagger_limit.numpy().any()  # off by default (evaluation)
    env = make_env(scene_path, world_count=3, phase=1, randomize=False, observation_noise=False, stagger_episodes=True)
    dt, length = env.config.control_dt, env.termination_config.episode_length
    limits = env.stagger_limit.numpy().copy()
    assert np.all((limits > dt) & (limits <= length)) and len(set(limits.tolist())) == 3
    env.reset()  # a second reset (a resume, a phase switch) draws new limits, the same for the same seed
    again = make_env(scene_path, world_count=3, phase=1, randomize=False, observation_noise=False, stagger_episodes=True)
    np.testing.assert_array_equal(again.stagger_limit.numpy(), limits)
    assert not np.array_equal(env.stagger_limit.numpy(), limits)
    # Worlds 0 and 2 cut short after 2 and 4 control steps, world 1 not at all.
    env.stagger_limit.assign(np.array([2 * dt, 0.0, 4 * dt], np.float32))
    env.actions.zero_()
    ended, counted = [], []
    for _ in range(5):
        env.step()
        ended.append(env.truncated.numpy().tolist())
        counted.append(env.episode_counted.numpy().tolist())
    assert ended == [[0, 0, 0], [1, 0, 0], [0, 0, 0], [0, 0, 1], [0, 0, 0]]
    assert counted[1][0] == 0 and counted[3][2] == 0 and counted[0] == [1, 1, 1]
    assert not env.terminated.numpy().any()
    # The reset cleared the limits: the worlds' next episodes run to the phase's length.
    assert not env.stagger_limit.numpy().any()
    np.testing.assert_allclose(env.episode_time.numpy(), [3 * dt, 5 * dt, dt], atol=1e-6)


def test_phases_switch_terms_and_episode_length(scene_path):
    env = make_env(scene_path, phase=1, randomize=False, observation_noise=False)
    weights = dict(zip(TERM_NAMES, env.term_weights.numpy()))
    assert weights["height_tracking"] == 0.0 and weights["linear_velocity_tracking"] == 0.0
    assert weights["leg_motion"] > 0.0 and weights["contact_constellation"] > 0.0
    assert np.all(env.payload_masses == 100.0)
    truncated_at = None
    env.actions.zero_()
    for step in range(1, 400):
        env.step()
        if env.truncated.numpy()[0]:
            truncated_at = step * env.config.control_dt
            break
    assert truncated_at == pytest.approx(7.0, abs=0.03)
    assert env.episode_time.numpy()[0] == 0.0  # it reset itself
    env.set_phase(3)
    weights = dict(zip(TERM_NAMES, env.term_weights.numpy()))
    assert weights["linear_velocity_tracking"] > 0.0 and weights["leg_motion"] == 0.0
    env.randomize_model()
    assert np.all(env.payload_masses < 100.0)


def test_target_height_ramps_from_the_lift_start_and_height_tracking_follows_it(scene_path):
    """Phase 2: the target payload height leaves the rest height at the lift start and rises at the timeline's
    lift rate to the commanded h; ``height_tracking`` scores the payload against that target, not against h."""
    env = make_env(scene_path, phase=2, randomize=False, observation_noise=False, seed=11)
    timeline, sigma = env.config.timeline, env.config.rewards.height_sigma
    index = TERM_NAMES.index("height_tracking")
    env.reset()
    env.actions.zero_()
    ramping = 0
    for _ in range(round(5.5 / env.config.control_dt)):
        env.step()
        t = env.episode_time.numpy()
        lift = env.target_payload_poses.numpy()[:, 2] - env.payload_rest_height.numpy()
        h = env.payload_commands.numpy()[:, 3]
        expected = np.minimum(h, timeline.lift_rate * np.maximum(t - timeline.lift_start_time, 0.0))
        np.testing.assert_allclose(lift, expected, atol=timeline.lift_rate * env.config.control_dt + 1e-5)
        ramping += int(np.any((lift > 0.01) & (lift < h - 0.01)))
        payload_z = env.payload_poses.numpy()[:, 2]
        target_z = env.target_payload_poses.numpy()[:, 2]
        on = t >= timeline.lift_start_time
        np.testing.assert_allclose(
            env.reward_terms.numpy()[on, :, index], np.exp(-((payload_z - target_z)[on, None] ** 2) / sigma**2).repeat(2, 1), atol=1e-5
        )
    assert ramping > 10, "no world was seen between its rest height and its command"


def test_target_payload_pose_stays_on_its_leash_in_the_move(scene_path):
    """Phase 3, a standing team under a 0.4 m/s, 0.4 rad/s command: from the move start the target payload pose runs
    ahead of the payload until the leash holds it (here 5 cm and 0.05 rad, so it binds within a second)."""
    from scipy.spatial.transform import Rotation

    from decplm.kernels.commands import CommandSampling, CommandTimeline

    lead = 0.05
    env = make_env(
        scene_path, randomize=False, observation_noise=False, seed=13,
        sampling=CommandSampling((0.4, 0.4), (0.0, 0.0), (0.4, 0.4), (0.1, 0.1), 0.0),
        timeline=CommandTimeline(target_lead_distance=lead, target_lead_yaw=lead),
    )
    env.reset()
    env.actions.zero_()
    gaps, yaw_gaps = [], []
    for _ in range(round(6.0 / env.config.control_dt)):
        env.step()
        target, payload = env.target_payload_poses.numpy(), env.payload_poses.numpy()
        gaps.append(np.linalg.norm(target[:, :2] - payload[:, :2], axis=1))
        turn = Rotation.from_quat(payload[:, 3:]).inv() * Rotation.from_quat(target[:, 3:])
        yaw_gaps.append(np.abs(turn.as_euler("ZYX")[:, 0]))
    gaps, yaw_gaps = np.array(gaps), np.array(yaw_gaps)
    assert gaps.max() <= lead + 1e-4 and yaw_gaps.max() <= lead + 1e-3
    # It binds: by 6 s both gaps sit at the leash (a free target would be 0.4 m and 0.4 rad ahead).
    np.testing.assert_allclose(gaps[-1], lead, atol=1e-4)
    np.testing.assert_allclose(yaw_gaps[-1], lead, atol=1e-3)


def test_lift_reference_moves_the_zero_action_s_arm_pose_with_the_target_height(scene_path):
    """``arm_lift_reference``: the arm pose the actions offset follows the target payload height from the contact
    pose toward one that raises the pad by the reference straight up; off (0), it stays at the contact pose."""
    from decplm.sim.plm_env import LIFT_REFERENCE_MAX_FRACTION
    from decplm.usd.robot import RobotConfig, build_link_specs, nominal_leg_angles, pad_pose_in_base

    reference = 0.2
    env = make_env(scene_path, phase=2, randomize=False, observation_noise=False, seed=11, arm_lift_reference=reference)
    links = build_link_specs(RobotConfig(arm_preset=env.scene.description.arm_preset))
    legs = nominal_leg_angles()
    for contact, lifted in zip(env.bank.arm_contact_pose.reshape(-1, 6), env.bank_arm_lift.numpy().reshape(-1, 6)):
        start, end = (pad_pose_in_base(links, np.concatenate([legs, arm])) for arm in (contact, lifted))
        np.testing.assert_allclose(end[:3, 3] - start[:3, 3], [0.0, 0.0, reference], atol=0.01)
        assert end[0, 0] > 0.99  # the pad still faces the payload
    env.reset()
    env.actions.zero_()
    lower, upper = env.joint_lower.numpy()[..., 12:], env.joint_upper.numpy()[..., 12:]
    contact, lifted = env.arm_contact_pose.numpy(), env.arm_lift_pose.numpy()
    fractions = []
    for _ in range(round(4.5 / env.config.control_dt)):
        raised = env.target_payload_poses.numpy()[:, 2] - env.payload_rest_height.numpy()
        env.step()
        if np.any(env.episode_step.numpy() == 0):
            break  # an episode ended: its world has a new contact set
        fraction = np.clip(raised / reference, 0.0, LIFT_REFERENCE_MAX_FRACTION)
        np.testing.assert_allclose(env.lift_fraction.numpy(), fraction, atol=1e-5)
        expected = np.clip(contact + fraction[:, None, None] * (lifted - contact), lower, upper)
        np.testing.assert_allclose(env.joint_targets.numpy()[..., 12:], expected, atol=1e-5)
        fractions.append(fraction)
    assert max(f.max() for f in fractions) > 0.3, "the target height never rose far enough to move the reference"
    off = make_env(scene_path, phase=2, randomize=False, observation_noise=False, seed=11)
    assert off.bank_arm_lift is off.bank_arm_contact
    with pytest.raises(DecplmError, match="arm_lift_reference"):
        PLMEnvConfig(arm_lift_reference=-0.1)


def test_squeeze_reference_pushes_the_pad_in_before_the_lift_and_keeps_it_through_the_lift(scene_path):
    """``arm_squeeze_reference``: the zero action's arm pose moves from the contact pose to one that pushes the pad
    the squeeze into the payload over the ramp before the lift start, and the lift reference's pose keeps it."""
    from decplm.usd.robot import RobotConfig, build_link_specs, nominal_leg_angles, pad_pose_in_base

    squeeze, lift, ramp = 0.03, 0.2, 1.0
    env = make_env(scene_path, phase=2, randomize=False, observation_noise=False, seed=11, arm_lift_reference=lift,
                   arm_squeeze_reference=squeeze, arm_squeeze_ramp=ramp)
    links = build_link_specs(RobotConfig(arm_preset=env.scene.description.arm_preset))
    legs = nominal_leg_angles()
    banks = zip(env.bank.arm_contact_pose.reshape(-1, 6), env.bank_arm_squeeze.numpy().reshape(-1, 6), env.bank_arm_lift.numpy().reshape(-1, 6))
    for contact, squeezed, lifted in banks:
        start, pushed, raised = (pad_pose_in_base(links, np.concatenate([legs, arm])) for arm in (contact, squeezed, lifted))
        np.testing.assert_allclose(pushed[:3, 3] - start[:3, 3], [squeeze, 0.0, 0.0], atol=0.005)
        np.testing.assert_allclose(raised[:3, 3] - start[:3, 3], [squeeze, 0.0, lift], atol=0.01)
        assert pushed[0, 0] > 0.99 and raised[0, 0] > 0.99
    env.reset()
    env.actions.zero_()
    lower, upper = env.joint_lower.numpy()[..., 12:], env.joint_upper.numpy()[..., 12:]
    contact, squeezed, lifted = env.arm_contact_pose.numpy(), env.arm_squeeze_pose.numpy(), env.arm_lift_pose.numpy()
    start_time = env.config.timeline.lift_start_time - ramp
    seen = set()
    for _ in range(round(4.0 / env.config.control_dt)):
        t = env.episode_time.numpy().copy()
        env.step()
        if np.any(env.episode_step.numpy() == 0):
            break  # an episode ended: its world has a new contact set
        s = np.clip((t - start_time) / ramp, 0.0, 1.0)
        f = env.lift_fraction.numpy()
        np.testing.assert_allclose(env.squeeze_fraction.numpy(), s, atol=1e-5)
        expected = np.clip(contact + s[:, None, None] * (squeezed - contact) + f[:, None, None] * (lifted - squeezed), lower, upper)
        np.testing.assert_allclose(env.joint_targets.numpy()[..., 12:], expected, atol=1e-5)
        seen.update({"before" if v == 0 else "ramp" if v < 1 else "full" for v in s})
    assert seen == {"before", "ramp", "full"}
    for bad in ({"arm_squeeze_reference": -0.01}, {"arm_squeeze_reference": 0.2}, {"arm_squeeze_ramp": 0.0}, {"arm_squeeze_ramp": 3.5}):
        with pytest.raises(DecplmError, match=next(iter(bad))):
            PLMEnvConfig(**bad)


def test_a_pad_with_nothing_opposite_squeezes_only_its_share(tmp_path):
    """In the 3-robot box scene one pad faces the +y side alone and two face each other on the x sides: the lone
    pad's squeeze is cut to the share floor (``balanced_squeeze_shares``), for the static squeeze pose and for every
    world's IK reference (``squeeze_share``, chosen with the contact set at reset)."""
    from decplm.usd.contacts import SQUEEZE_SHARE_FLOOR
    from decplm.usd.robot import RobotConfig, build_link_specs, nominal_leg_angles, pad_pose_in_base

    path = write_scene_usd(tmp_path / "box3.usda", SceneConfig(payload="box", robot_count=3))
    squeeze = 0.03
    env = make_env(path, phase=2, randomize=False, observation_noise=False, arm_squeeze_reference=squeeze)
    normals = env.bank.pl_T_cf[0, :, :3, 0]
    lone = int(np.argmax((normals @ normals.T).min(axis=1)))  # the pad no other faces: none of its dot products is -1
    expected = np.ones(3)
    expected[lone] = SQUEEZE_SHARE_FLOOR
    np.testing.assert_allclose(env.bank_squeeze_share.numpy()[0], expected, atol=1e-4)
    links = build_link_specs(RobotConfig(arm_preset=env.scene.description.arm_preset))
    legs = nominal_leg_angles()
    for robot, (contact, squeezed) in enumerate(zip(env.bank.arm_contact_pose[0], env.bank_arm_squeeze.numpy()[0])):
        start, pushed = (pad_pose_in_base(links, np.concatenate([legs, arm])) for arm in (contact, squeezed))
        np.testing.assert_allclose(pushed[:3, 3] - start[:3, 3], [squeeze * expected[robot], 0.0, 0.0], atol=0.003)
    env.reset()
    np.testing.assert_allclose(env.squeeze_share.numpy(), np.broadcast_to(expected, (env.world_count, 3)), atol=1e-4)
    two = make_env(write_scene_usd(tmp_path / "box2.usda", SceneConfig(payload="box", robot_count=2)), arm_squeeze_reference=squeeze)
    two.reset()
    np.testing.assert_allclose(two.squeeze_share.numpy(), 1.0)


def test_nan_in_one_world_resets_it_and_spares_the_other(scene_path):
    config = dict(randomize=False, observation_noise=False, seed=3)
    env, reference = make_env(scene_path, **config), make_env(scene_path, **config)
    for e in (env, reference):
        e.actions.zero_()
        for _ in range(5):
            e.step()
    qd = env.state_0.joint_qd.numpy()
    qd[: len(qd) // 2] = np.nan  # poison world 0
    env.state_0.joint_qd.assign(qd)
    env.step()
    reference.step()
    assert env.unstable_world_count == 1
    assert env.terminated.numpy()[0] == 1 and env.episode_time.numpy()[0] == 0.0
    assert np.all(np.isfinite(env.state_0.joint_q.numpy()))
    assert np.all(np.isfinite(env.reward.numpy())) and np.all(np.isfinite(env.observations["critic"].numpy()))
    half = len(qd) // 2
    np.testing.assert_allclose(env.state_0.joint_q.numpy()[half:], reference.state_0.joint_q.numpy()[half:], atol=1e-5)
    np.testing.assert_allclose(env.reward.numpy()[1], reference.reward.numpy()[1], atol=1e-5)


def test_torch_bridge_is_zero_copy(env):
    import torch

    from decplm.sim.torch_bridge import TorchVecEnv

    vec = TorchVecEnv(env)
    obs = vec.reset()
    assert obs["policy"].data_ptr() == env.observations["policy"].ptr
    actions = torch.full((2, 2, 9), 0.1)
    obs, reward, terminated, _truncated, extras = vec.step(actions)
    np.testing.assert_allclose(env.actions.numpy(), 0.1)
    assert reward.data_ptr() == env.reward.ptr and terminated.dtype == torch.bool
    assert extras["reward_terms"].shape == (2, 2, TERM_COUNT)
    assert vec.observation_layout.size("critic") == critic_observation_size(2)


def _scripted_lift(scene_path, phase: int, seconds: float):
    # One world: without randomization or noise a second world steps the same (its own contact set is the scene's),
    # and the host IK each step, per robot and world, is most of these tests' time.
    env = make_env(scene_path, phase=phase, randomize=False, observation_noise=False, world_count=1)
    controller = ScriptedPinchLift(env)
    rest = env.payload_poses.numpy()[:, 2].copy()
    heights, forces = [], []

    def record(e):
        heights.append(e.payload_poses.numpy()[:, 2] - rest)
        forces.append(e.pad_normal_force.numpy().copy())  # numpy() of a CPU array is a view: copy each step's

    controller.run(seconds, record)
    return env, np.array(heights), np.array(forces)


def test_scripted_pinch_lifts_the_2kg_box_and_holds_it(scene_path):
    """Contact-only pinching works: two robots lift the 2 kg box >= 10 cm and hold it for 3 s (lift ends at 4 s)."""
    env, heights, forces = _scripted_lift(scene_path, phase=2, seconds=7.5)
    dt = env.config.control_dt
    held = heights[int(4.5 / dt) :]  # from 4.5 s to 7.5 s: 3 s
    assert held.min() > 0.10, f"lowest height while holding: {held.min():.3f} m"
    assert forces[int(4.5 / dt) :].min() > 5.0  # both pads press the whole time
    assert env.unstable_world_count == 0


def test_100kg_payload_does_not_move_in_phase_1(scene_path):
    _env, heights, _ = _scripted_lift(scene_path, phase=1, seconds=5.0)
    assert np.abs(heights).max() < 0.005, f"the 100 kg payload moved {np.abs(heights).max() * 100:.1f} cm"


def test_frozen_low_level_policy_runs_inside_the_captured_step(scene_path):
    """The low-level MLP (random weights here) runs in the step; graph and eager agree; legs follow it."""
    from decplm.sim.low_level import ACTION_SCALE, FrozenLocomotionController
    from decplm.sim.policy_weights import MLPWeights

    rng = np.random.default_rng(5)
    sizes = [54, 128, 128, 128, 12]
    weights = MLPWeights(
        weights=tuple(rng.normal(0, 0.05, (o, i)).astype(np.float32) for i, o in zip(sizes[:-1], sizes[1:])),
        biases=tuple(rng.normal(0, 0.05, o).astype(np.float32) for o in sizes[1:]),
        input_mean=np.zeros(54, np.float32),
        input_inv_std=np.ones(54, np.float32),
    )
    envs = []
    for capture in (True, False):
        loaded = load_scene(scene_path, 2, "cpu")
        low = FrozenLocomotionController(weights, 2, 2, "cpu")
        envs.append(PLMEnv(loaded, PLMEnvConfig(world_count=2, device="cpu", randomize=False, observation_noise=False, capture_graph=capture), low_level=low))
    for _ in range(6):
        for e in envs:
            e.actions.assign(np.full((2, 2, 9), 0.1, np.float32))
            e.step()
    graph_env, eager_env = envs
    assert graph_env.graph is not None
    np.testing.assert_allclose(graph_env.leg_targets.numpy(), eager_env.leg_targets.numpy(), atol=1e-5)
    # Leg targets are nominal + 0.25·a with a = the MLP's output on the last observation (not the stand-in's nominal).
    low = graph_env.low_level
    offsets = graph_env.leg_targets.numpy() - low.nominal.numpy()[:12]
    np.testing.assert_allclose(offsets, ACTION_SCALE * low.last_actions.numpy(), atol=1e-6)
    assert np.abs(offsets).max() > 1e-4


def test_low_level_policy_with_the_wrong_layout_is_refused():
    from decplm.errors import CheckpointMismatchError
    from decplm.sim.low_level import FrozenLocomotionController
    from decplm.sim.policy_weights import MLPWeights

    weights = MLPWeights((np.zeros((12, 48), np.float32),), (np.zeros(12, np.float32),), np.zeros(48, np.float32), np.ones(48, np.float32))
    with pytest.raises(CheckpointMismatchError, match="48 -> 12"):
        FrozenLocomotionController(weights, 1, 2, "cpu")


def test_robot_collisions_are_detected_only_between_different_robots(scene_path):
    env = make_env(scene_path, randomize=False, observation_noise=False, detect_robot_collisions=True)
    env.actions.zero_()
    for _ in range(3):
        env.step()
    assert env.robot_collision.numpy().tolist() == [0, 0]  # standing apart, pads on the box: no robot-robot contact
    # Put robot 1 of world 0 right onto robot 0 (same base position, raised a little) and step.
    q = env.state_0.joint_q.numpy()
    r0, r1 = env.scene.root_q_index[0]
    q[r1 : r1 + 7] = q[r0 : r0 + 7]
    q[r1 + 2] += 0.05
    env.state_0.joint_q.assign(q)
    env.step()
    assert env.robot_collision.numpy().tolist() == [1, 0]


def _leg_segments(env, world: int, robot: int) -> np.ndarray:
    """``(8, 2, 3)`` a robot's thigh (hip to knee) and calf (knee to foot) segments in the world, from ``body_q``."""
    from scipy.spatial.transform import Rotation

    from decplm.usd.robot import GO2_FOOT_OFFSET

    body_q = env.state_0.body_q.numpy()
    thighs, calves = env.leg_bodies.numpy()[world, robot, :4], env.leg_bodies.numpy()[world, robot, 4:]
    foot = lambda b: body_q[b, :3] + Rotation.from_quat(body_q[b, 3:]).apply(GO2_FOOT_OFFSET)
    return np.array([(body_q[t, :3], body_q[c, :3]) for t, c in zip(thighs, calves)] + [(body_q[c, :3], foot(c)) for c in calves])


def test_robot_clearance_measures_the_least_leg_segment_distance_between_robots(scene_path):
    """With ``robot_clearance`` on, each robot's ``robot_gap`` is the least distance between its leg segments and the
    other robot's (against dense sampling of the segments); a robot put onto the other one gets a gap near 0 and the
    term near -1, and with the term off nothing is measured."""
    from decplm.kernels.rewards import NO_OTHER_ROBOT_GAP, RewardConfig, RewardTerm

    rewards = RewardConfig(robot_clearance=RewardTerm(1.0), robot_clearance_distance=3.0)  # wide: the gap shows in the term
    env = make_env(scene_path, randomize=False, observation_noise=False, rewards=rewards)
    env.actions.zero_()
    env.step()
    s = np.linspace(0.0, 1.0, 201)[:, None]
    points = lambda segments: (segments[:, None, 0] + s[None] * (segments[:, None, 1] - segments[:, None, 0])).reshape(-1, 3)
    gaps = env.reward_state.robot_gap.numpy()
    for w in range(2):
        a, b = points(_leg_segments(env, w, 0)), points(_leg_segments(env, w, 1))
        sampled = np.sqrt(((a[:, None] - b[None]) ** 2).sum(-1)).min()
        assert gaps[w, 0] == pytest.approx(gaps[w, 1]) and sampled - 2e-3 <= gaps[w, 0] <= sampled + 1e-5
    assert np.all(gaps > 0.5)  # two robots on opposite faces of the box stand far apart
    k = TERM_NAMES.index("robot_clearance")
    np.testing.assert_allclose(env.reward_terms.numpy()[..., k], -(1.0 - gaps / 3.0), rtol=1e-5)
    q = env.state_0.joint_q.numpy()
    r0, r1 = env.scene.root_q_index[0]
    q[r1 : r1 + 7] = q[r0 : r0 + 7]  # robot 1 of world 0 onto robot 0
    env.state_0.joint_q.assign(q)
    env.step()
    assert env.reward_state.robot_gap.numpy()[0].max() < 0.05 and env.reward_terms.numpy()[0, :, k].max() < -0.98
    # a lost robot is left out: world 0's pile measures nothing once robot 1 is lost, world 1 is unchanged
    import warp as wp

    from decplm.kernels.rewards import compute_robot_gaps
    from decplm.usd.robot import GO2_FOOT_OFFSET

    lost = wp.array(np.array([[0, 1], [0, 0]], dtype=np.int32), dtype=wp.int32, device=env.device)
    gaps = wp.zeros((2, 2), dtype=float, device=env.device)
    compute_robot_gaps(env.state_0.body_q, env.leg_bodies, lost, GO2_FOOT_OFFSET, gaps)
    assert np.all(gaps.numpy()[0] == np.float32(NO_OTHER_ROBOT_GAP))
    np.testing.assert_array_equal(gaps.numpy()[1], env.reward_state.robot_gap.numpy()[1])
    off = make_env(scene_path, randomize=False, observation_noise=False)
    off.actions.zero_()
    off.step()
    assert not off.measures_robot_gaps and np.all(off.reward_state.robot_gap.numpy() == np.float32(NO_OTHER_ROBOT_GAP))
    assert np.all(off.reward_terms.numpy()[..., k] == 0.0)


def test_a_fall_ends_the_episode_with_the_termination_penalty(scene_path):
    env = make_env(scene_path, randomize=False, observation_noise=False, phase=2)
    env.actions.zero_()
    env.step()
    q = env.state_0.joint_q.numpy()
    root = env.scene.root_q_index[1, 0]
    q[root + 3 : root + 7] = [0.7071068, 0.0, 0.0, 0.7071068]  # world 1, robot 0 rolled onto its side
    env.state_0.joint_q.assign(q)
    env.step()
    assert env.terminated.numpy().tolist() == [0, 1]
    k = TERM_NAMES.index("termination")
    # The fall ends the second control step of a 14 s phase-2 episode: the penalty grows with the time left.
    time_left = env.termination_config.episode_length - 2 * env.config.control_dt
    expected = -(1.0 + env.config.rewards.termination_remaining_rate * time_left)
    np.testing.assert_allclose(env.reward_terms.numpy()[..., k], [[0, 0], [expected, expected]], rtol=1e-5)
    weights = env.term_weights.numpy()
    np.testing.assert_allclose((env.reward_terms.numpy() * weights).sum(axis=2), env.reward.numpy(), rtol=1e-5, atol=1e-5)
    assert env.episode_stats["robot_fallen"].numpy().tolist() == [0.0, 1.0]


def test_model_randomization_changes_only_robot_links_and_payload_within_ranges(scene_path):
    env = make_env(scene_path, phase=2, seed=13)
    mass = env.model.body_mass.numpy()
    bodies = env.robot_bodies
    nominal = env._robot_mass0
    ratio = mass[bodies] / nominal
    low, high = env.config.randomization.link_mass_scale_range
    assert np.all(ratio >= low - 1e-6) and np.all(ratio <= high + 1e-6) and np.ptp(ratio) > 0.01
    np.testing.assert_allclose(ratio, env.link_mass_scale.numpy(), rtol=1e-5)
    com_shift = env.model.body_com.numpy()[env.scene.base_body] - env._base_com0
    np.testing.assert_allclose(com_shift, env.base_com.numpy(), atol=1e-6)
    assert np.all(np.abs(com_shift) <= np.array(env.config.randomization.base_com_offset) + 1e-6)
    payload_mass = mass[env.scene.payload_body]
    lo, hi = env.config.randomization.payload_mass_range
    assert np.all((payload_mass >= lo) & (payload_mass <= hi))
    # inertia scaled with each link's mass, and its inverse with it: each body's inverse inertia times its inertia is 1
    inertia, inv_inertia = env.model.body_inertia.numpy(), env.model.body_inv_inertia.numpy()
    np.testing.assert_allclose(inertia[bodies], env._robot_inertia0 * ratio[..., None, None], rtol=1e-5, atol=1e-9)
    for moved in (bodies, env.scene.payload_body):
        np.testing.assert_allclose(inv_inertia[moved] @ inertia[moved], np.broadcast_to(np.eye(3), inertia[moved].shape), atol=1e-5)
    # Without randomization the authored values come back.
    plain = make_env(scene_path, phase=2, randomize=False)
    np.testing.assert_allclose(plain.model.body_mass.numpy()[plain.robot_bodies], plain._robot_mass0, rtol=1e-6)


def test_payload_mass_range_override_maps_each_world_s_draw(scene_path):
    env = make_env(scene_path, phase=2, seed=13, world_count=4)
    drawn = env.rand_payload_mass.numpy().astype(np.float64)
    low, high = env.config.randomization.payload_mass_range
    env.set_payload_mass_range((2.0, 8.0))
    env.randomize_model()
    expected = 2.0 + (drawn - low) / (high - low) * 6.0
    np.testing.assert_allclose(env.payload_masses, expected, rtol=1e-5)
    assert np.all((env.payload_masses >= 2.0) & (env.payload_masses <= 8.0)) and np.ptp(env.payload_masses) > 0.1
    env.set_payload_mass_range(None)
    env.randomize_model()
    np.testing.assert_allclose(env.payload_masses, drawn, rtol=1e-5)
    with pytest.raises(DecplmError, match="payload mass range"):
        env.set_payload_mass_range((0.0, 1.0))
    env.set_phase(1)  # phase 1 keeps its 100 kg whatever the range
    env.set_payload_mass_range((2.0, 8.0))
    env.randomize_model()
    assert np.all(env.payload_masses == 100.0)


def test_joint_gains_are_randomized_per_robot_and_reach_the_solver(scene_path):
    import newton

    env = make_env(scene_path, phase=2, seed=21)
    dofs = env._robot_dof_index
    ratio_ke = env.model.joint_target_ke.numpy()[dofs] / env._joint_ke0[dofs]
    ratio_kd = env.model.joint_target_kd.numpy()[dofs] / env._joint_kd0[dofs]
    scale = env.pd_gain_scale.numpy()
    np.testing.assert_allclose(ratio_ke, np.broadcast_to(scale[..., :1], ratio_ke.shape), rtol=1e-5)
    np.testing.assert_allclose(ratio_kd, np.broadcast_to(scale[..., 1:], ratio_kd.shape), rtol=1e-5)
    assert np.ptp(scale[..., 0]) > 1e-3
    np.testing.assert_allclose(env.joint_stiffness.numpy(), env.model.joint_target_ke.numpy()[dofs], rtol=1e-6)

    # The solver uses them, also inside a step captured before they changed (the model's arrays are written in
    # place): with half the stiffness (and damping) a world's legs sag about twice as far.
    plain = make_env(scene_path, phase=2, randomize=False)
    for _ in range(3):
        plain.step()
    assert plain.graph is not None
    plain.pd_gain_scale.assign(np.array([[[1.0, 1.0]] * 2, [[0.5, 0.5]] * 2], dtype=np.float32))
    plain._write_joint_gains(randomized=True)  # the model's arrays; the caller notifies the solver
    plain._notify_model_changed(newton.ModelFlags.JOINT_DOF_FORCE_PROPERTIES)
    for _ in range(40):
        plain.step()
    error = np.abs(plain.joint_positions.numpy() - plain.joint_targets.numpy())[:, :, :12].mean(axis=(1, 2))
    assert error[1] > 1.6 * error[0], error


def test_solver_iteration_limit_share_is_counted_per_episode(scene_path):
    from decplm.sim.scene import SolverConfig

    starved = make_env(scene_path, phase=1, solver=SolverConfig(iterations=1, ls_iterations=1))
    for _ in range(5):
        starved.step()
    # One iteration never converges a scene with contacts and gravity: every step counts.
    np.testing.assert_array_equal(starved.solver_limit_steps.numpy(), [5.0, 5.0])
    np.testing.assert_allclose(starved.episode_stats["solver_iteration_limit"].numpy(), [1.0, 1.0])
    starved.forced_reset.fill_(1)
    starved.step()
    np.testing.assert_array_equal(starved.solver_limit_steps.numpy(), [0.0, 0.0])  # a new episode starts at 0
    share = make_env(scene_path, phase=1)
    for _ in range(5):
        share.step()
    stat = share.episode_stats["solver_iteration_limit"].numpy()
    assert np.all((stat >= 0.0) & (stat <= 1.0))
    np.testing.assert_allclose(stat, share.solver_limit_steps.numpy() / share.episode_step.numpy())


def _after_steps(scene_path, device: str, capture: bool, steps: int = 12) -> np.ndarray:
    """Critic observations and rewards after ``steps`` random-action steps, concatenated per robot."""
    env = make_env(scene_path, randomize=True, observation_noise=True, seed=11, device=device, capture_graph=capture)
    rng = np.random.default_rng(4)
    for _ in range(steps):
        env.actions.assign(random_actions(rng, env))
        env.step()
    assert (env.graph is not None) == capture  # captured on the second step
    return np.concatenate([env.observations["critic"].numpy(), env.reward.numpy()[..., None]], axis=-1)


def test_graph_matches_eager_within_run_to_run_spread(scene_path, device):
    """On every device present (cpu; cuda:0 with DECPLM_TEST_DEVICES=cuda): a captured step's critic observations
    and rewards are no further from an eager one's than two eager runs are from each other (plus 1e-5).

    On the CPU two eager runs agree bit for bit, so this is the exact comparison. On CUDA the contact solver sums
    with atomics, whose order varies from run to run, and 12 steps of a squeeze amplify that rounding to ~1e-5;
    the spread between two eager runs measures it, and the graph must stay within it."""
    eager_a = _after_steps(scene_path, device, capture=False)
    eager_b = _after_steps(scene_path, device, capture=False)
    graph = _after_steps(scene_path, device, capture=True)
    spread = float(np.max(np.abs(eager_a - eager_b)))
    gap = float(np.max(np.abs(graph - eager_a)))
    print(f"{device}: eager-eager spread {spread:.3e}, graph-eager gap {gap:.3e}")
    if device == "cpu":
        assert spread == 0.0
    assert gap <= 4.0 * spread + 1e-5


def test_the_friction_hold_force_follows_each_worlds_payload_mass_and_pad_friction(scene_path):
    """``reward_state.pad_hold_force`` (the ``pad_force_excess`` term's scale) is M g / (μ N) per world, with μ the
    pad-payload pair's (MuJoCo's larger coefficient), and follows a new payload mass."""
    env = make_env(scene_path, seed=3, randomize=True)
    mu = env.model.shape_material_mu.numpy()
    pair = np.maximum(mu[env.scene.pad_shape[:, 0]], mu[env.scene.payload_shapes].reshape(2, -1).min(axis=1))
    assert np.all(pair > mu[env.scene.payload_shapes].reshape(2, -1).min(axis=1))  # the pads' randomized μ decides
    mass = env.model.body_mass.numpy()[env.scene.payload_body]
    np.testing.assert_allclose(env.reward_state.pad_hold_force.numpy(), mass * 9.81 / (pair * 2), rtol=1e-5)
    env.set_payload_mass(np.array([4.0, 10.0]))
    np.testing.assert_allclose(env.reward_state.pad_hold_force.numpy(), np.array([4.0, 10.0]) * 9.81 / (pair * 2), rtol=1e-5)


def test_correlated_action_noise_reaches_the_step(scene_path):
    """With ``action_noise_correlation`` 0.9 the executed actions' noise changes little from one step to the next;
    drawn independently (the default) it changes by about σ √2."""
    from decplm.kernels.randomization import RandomizationConfig

    changes = {}
    for rho in (0.0, 0.9):
        env = make_env(scene_path, seed=4, randomize=True, randomization=RandomizationConfig(action_noise_correlation=rho))
        env.actions.zero_()
        env.step()
        first = env.actuation.noisy_actions.numpy().copy()
        env.step()
        changes[rho] = np.abs(env.actuation.noisy_actions.numpy() - first).mean() / env.randomization_config.action_noise_std
    assert changes[0.0] > 0.8 and changes[0.9] < 0.5, changes


def test_solver_statistics_count_every_worlds_iterations_and_the_worst_worlds(scene_path, monkeypatch):
    """With ``solver_statistics`` the env counts, on the device, what each substep's solve took: against the
    iterations read from the solver after every substep (host reference), graph-captured as in training."""
    env = make_env(scene_path, world_count=3, seed=2, solver_statistics=True)
    assert make_env(scene_path, seed=2).solver_iterations() is None  # off by default
    rng = np.random.default_rng(5)
    reference = []
    solver_step = type(env.solver).step

    def reading_step(solver, *args, **kwargs):
        result = solver_step(solver, *args, **kwargs)
        reference.append(solver.mjw_data.solver_niter.numpy().copy())
        return result

    env.reset_solver_iterations()
    monkeypatch.setattr(type(env.solver), "step", reading_step)
    for _ in range(4):
        env.actions.assign(random_actions(rng, env))
        env._step()  # eager, so the reference sees each substep
    niter = np.array(reference, dtype=float)
    counted = env.solver_iterations()
    assert counted["substeps"] == 4 * env.config.substeps == len(niter)
    assert counted["mean"] == pytest.approx(niter.mean()) and counted["worst"] == pytest.approx(niter.max(axis=1).mean())
    assert counted["worst"] > counted["mean"] >= 1.0 or niter.min() == niter.max()
    env.reset_solver_iterations()
    assert env.solver_iterations() == {"mean": 0.0, "worst": 0.0, "substeps": 0}
    monkeypatch.undo()
    env.actions.assign(random_actions(rng, env))
    env.step()  # the captured step counts too
    assert env.solver_iterations()["substeps"] == env.config.substeps and env.solver_iterations()["mean"] >= 1.0


def test_robot_pair_tables_match_a_loop_over_the_sensor():
    """The robot contact sensor's tables, built with arrays, against the per-entry rule: a column is "other" when it is
    a body of another robot of the row's world, and padding (past a row's counterparts) is 0."""
    from decplm.sim.plm_env import robot_pair_tables

    rng = np.random.default_rng(0)
    world_count, robot_count, links = 3, 4, 2
    # Body indices with gaps (a payload and ground bodies in between), not in world-robot order.
    bodies = rng.permutation(np.arange(100))[: world_count * robot_count * links].reshape(world_count, robot_count, links)
    owner = {int(b): (w, r) for (w, r, _), b in np.ndenumerate(bodies)}
    sensing = rng.permutation(bodies.reshape(-1))
    width = robot_count * links + 1
    counterparts = []
    for b in sensing:  # the row's world's robot bodies in random order, one row short, one with an unknown body
        w = owner[int(b)][0]
        row = list(rng.permutation(bodies[w].reshape(-1)))
        counterparts.append(row[: rng.integers(robot_count * links - 1, robot_count * links + 1)] + ([99] if b == sensing[0] else []))
    other, row_world, row_robot, column_robot = robot_pair_tables(bodies, sensing, counterparts, width)
    for i, b in enumerate(sensing):
        w, r = owner[int(b)]
        assert (row_world[i], row_robot[i]) == (w, r)
        for j in range(width):
            c = int(counterparts[i][j]) if j < len(counterparts[i]) else None
            assert other[i, j] == (1 if c in owner and owner[c][1] != r else 0)
            assert column_robot[i, j] == (owner[c][1] if c in owner else 0)
    assert other.dtype == row_world.dtype == column_robot.dtype == np.int32
    with pytest.raises(DecplmError, match="no robot's body"):
        robot_pair_tables(bodies, [int(sensing[0]), 1000], counterparts[:2], width)
