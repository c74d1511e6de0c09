"""PLM training: every variant and baseline trains and checkpoints, critic inputs per team size, a 2-robot actor
on 6 robots, the curriculum rule and annealing, the noise ceiling (the command line: ``test_plm_training_cli.py``)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from grouped_state_checks import assert_same_tensors
from test_kernels_reference import transform_inverse, transform_multiply

from decplm.errors import CheckpointMismatchError, DecplmError
from decplm.kernels import rewards
from decplm.kernels.observations import ACTOR_OBSERVATION_SIZE, critic_observation_size
from decplm.kernels.rewards import RewardConfig
from decplm.train.checkpoint import load_checkpoint
from decplm.train.plm import (
    AnnealingConfig,
    CurriculumConfig,
    CurriculumState,
    PLMRunner,
    PLMTrainingConfig,
    SuccessConfig,
    Variant,
    advance_curriculum,
    contact_frame_observation,
    default_plm_runner_config,
    load_plm_actor,
    train_plm,
)
from decplm.train.ppo import PPOConfig


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    # Two shared cores: torch's second intra-op thread only fights the Warp kernels for them.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def bank_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("contact_banks")


def small_config(**overrides) -> PLMTrainingConfig:
    runner = replace(
        default_plm_runner_config(),
        steps_per_env=4,
        max_iterations=2,
        save_interval=1,
        progress_bar=False,
        ppo=PPOConfig(epoch_count=2, minibatch_count=2),
    )
    base = dict(world_count=2, contact_set_count=2, runner=runner)
    return PLMTrainingConfig(**{**base, **overrides})


def make_env(config: PLMTrainingConfig, work_dir: Path, bank_cache: Path):
    from decplm.train.plm_task import make_plm_training_env

    return make_plm_training_env(config, "cpu", work_dir, bank_cache_dir=bank_cache)


# ------------------------------------------------------------------------------------------------------
# pure-python parts: variants, curriculum rule, annealing
# ------------------------------------------------------------------------------------------------------


def test_a_training_team_has_2_to_10_robots():
    for count in (2, 10):
        assert small_config(robot_count=count).robot_count == count
    for count in (0, 1, 11):
        with pytest.raises(DecplmError, match=f"a pinch-lift-move team has 2 to 10 robots, got {count}"):
            small_config(robot_count=count)


def test_variant_names_parse_both_ways():
    assert Variant.parse("const+,cf+") == Variant(True, False)
    assert Variant.parse("cf_init, const−") == Variant(False, True)
    assert Variant.parse("const-,cf_init").name == "const-,cf_init"
    for bad in ("const+", "const+,cf+,cf_init", "constellation,cf+"):
        with pytest.raises(DecplmError):
            Variant.parse(bad)


def test_phase_advances_on_success_only_after_the_minimum_and_on_time_out():
    config = small_config(curriculum=CurriculumConfig(min_phase_iterations=3, max_phase_iterations=(10, 6), success_window=2))
    state = CurriculumState(phase=1)
    assert not advance_curriculum(state, {"pinch_contact_share": 0.95}, config, 1)
    assert not advance_curriculum(state, {"pinch_contact_share": math.nan}, config, 2)  # nothing measured: not counted
    assert state.recent_success == [0.95]
    assert advance_curriculum(state, {"pinch_contact_share": 0.93}, config, 3)
    assert state.phase == 2 and state.phase_iterations == 0 and state.switches == [[3, 1, 2]]
    # Phase 2 below its threshold: stays until its time-out of 6 iterations.
    for iteration in range(4, 9):
        assert not advance_curriculum(state, {"lift_success_share": 0.5}, config, iteration)
    assert advance_curriculum(state, {"lift_success_share": 0.5}, config, 9)
    assert state.phase == 3
    assert not advance_curriculum(state, {}, config, 10)  # the last phase
    fixed = small_config(curriculum=CurriculumConfig(start_phase=2, auto_advance=False, max_phase_iterations=(1, 1)))
    state = CurriculumState(phase=2)
    assert not any(advance_curriculum(state, {"lift_success_share": 1.0}, fixed, i) for i in range(5))


def test_the_success_window_weighs_each_iteration_by_what_it_measured():
    # The GPU run's phase 1 (2,048 worlds): most iterations measure no robot at 4 s, one in ~15 measures all 4,096,
    # and a world whose episode ended early measures its 2 robots alone, a share of 0.5 or 1.0.
    config = small_config(curriculum=CurriculumConfig(min_phase_iterations=1, max_phase_iterations=(100, 100), success_window=3))
    state = CurriculumState(phase=1)
    assert not advance_curriculum(state, {"pinch_contact_share": 0.5, "pinch_contact_count": 2.0}, config, 1)
    assert not advance_curriculum(state, {"pinch_contact_share": 0.0, "pinch_contact_count": 0.0}, config, 2)  # none
    assert state.recent_counts == [2.0]
    # An unweighted mean of the window would be 0.7, under 0.9; weighted it is (0.5 * 2 + 0.95 * 4096) / 4098.
    assert advance_curriculum(state, {"pinch_contact_share": 0.95, "pinch_contact_count": 4096.0}, config, 3)
    # Two small measures of 1.0 after a wide one of 0.8: an unweighted mean (0.93) would switch, the weighted does not.
    state = CurriculumState(phase=1)
    for iteration, share in enumerate((0.8, 1.0, 1.0), start=1):
        count = 4096.0 if iteration == 1 else 2.0
        assert not advance_curriculum(state, {"pinch_contact_share": share, "pinch_contact_count": count}, config, iteration)
    assert state.windowed_success() == pytest.approx((0.8 * 4096 + 4.0) / 4100)
    # A checkpoint from before the counts were kept: its values weigh 1 each.
    old = CurriculumState.from_dict({"phase": 1, "phase_iterations": 5, "anneal_stage": 0, "stage_iterations": 5,
                                     "recent_success": [0.8, 1.0], "switches": []})
    assert old.recent_counts == [1.0, 1.0] and old.windowed_success() == pytest.approx(0.9)


def test_phase_two_warms_its_payload_masses_up_from_heavier_ones():
    from decplm.train.plm import lift_mass_warmup

    config = small_config(curriculum=CurriculumConfig(lift_mass_warmup=(2.0, 8.0), lift_mass_warmup_iterations=100))
    assert lift_mass_warmup(config, CurriculumState(phase=1, phase_iterations=50)) == (None, 1.0)
    assert lift_mass_warmup(config, CurriculumState(phase=2, phase_iterations=0)) == ((2.0, 8.0), 0.0)
    assert lift_mass_warmup(config, CurriculumState(phase=2, phase_iterations=25)) == ((2.0, 8.0), 0.25)
    assert lift_mass_warmup(config, CurriculumState(phase=2, phase_iterations=400))[1] == 1.0
    assert lift_mass_warmup(config, CurriculumState(phase=3))[0] is None
    off = small_config(curriculum=CurriculumConfig(lift_mass_warmup=None))
    assert lift_mass_warmup(off, CurriculumState(phase=2)) == (None, 1.0)
    with pytest.raises(DecplmError, match="lift_mass_warmup"):
        CurriculumConfig(lift_mass_warmup=(3.0, 1.0))
    with pytest.raises(DecplmError, match="lift_mass_warmup_iterations"):
        CurriculumConfig(lift_mass_warmup_iterations=-1)


def test_cf_init_anneals_the_update_rate_then_masks_and_cf_plus_never_does():
    annealing = AnnealingConfig(stage_iterations=2)
    cf_init = small_config(variant=Variant.parse("const+,cf_init"), annealing=annealing)
    state = CurriculumState(phase=1)
    seen = [contact_frame_observation(cf_init, state)]
    for iteration in range(1, 12):
        advance_curriculum(state, {}, cf_init, iteration)
        seen.append(contact_frame_observation(cf_init, state))
    rates = [rate for rate, _, _ in seen]
    assert rates[0] == 50.0 and rates[2] == 25.0 and rates[4] == 5.0 and rates[6] == 0.25 and rates[8:] == [0.0] * 4
    assert [masked for _, masked, _ in seen] == [False] * 8 + [True] * 4
    assert {share for _, _, share in seen} == {1.0}
    cf_plus = small_config(annealing=annealing)
    state = CurriculumState(phase=1)
    for iteration in range(1, 12):
        advance_curriculum(state, {}, cf_plus, iteration)
    assert contact_frame_observation(cf_plus, state) == (50.0, False, 1.0)


def test_the_mask_ramp_masks_more_worlds_by_tenths_at_the_stage_befores_rate():
    with pytest.raises(DecplmError, match="mask_ramp_iterations must be >= 0"):
        AnnealingConfig(mask_ramp_iterations=-1)
    with pytest.raises(DecplmError, match="needs a stage before the last"):
        AnnealingConfig(rates=(0.0,), mask_ramp_iterations=5)
    config = small_config(variant=Variant.parse("const+,cf_init"),
                          annealing=AnnealingConfig(rates=(5.0, 0.0), stage_iterations=2, mask_ramp_iterations=20))
    state = CurriculumState(phase=3)
    seen = [contact_frame_observation(config, state)]
    for iteration in range(1, 26):
        advance_curriculum(state, {}, config, iteration)
        seen.append(contact_frame_observation(config, state))
    assert seen[:2] == [(5.0, False, 1.0)] * 2
    ramp = seen[2:22]  # the last stage's first 20 iterations: 0.1, 0.1, 0.2, 0.2, ... 1.0, 1.0
    assert [share for _, _, share in ramp] == [pytest.approx(k / 10) for k in range(1, 11) for _ in range(2)]
    assert all(rate == 5.0 and masked for rate, masked, _ in ramp)
    assert seen[22:] == [(0.0, True, 1.0)] * 4


def test_bank_sets_lie_on_the_box_sides_are_cached_and_start_robots_at_reach(tmp_path, bank_cache):
    from decplm.sim.contact_bank import sample_box_bank
    from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
    from decplm.usd.payload import SMALL_BOX_SIZE, make_payload
    from decplm.usd.scene import READY_RETRACT, SceneConfig, write_scene_usd

    box = make_payload("box", size=SMALL_BOX_SIZE)
    bank = sample_box_bank(box, 2, 3, seed=5, cache_dir=tmp_path)
    again = sample_box_bank(box, 2, 3, seed=5, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("*.npz"))) == 1
    np.testing.assert_array_equal(bank.arm_contact_pose, again.arm_contact_pose)
    positions, inward = bank.pl_T_cf[..., :3, 3], bank.pl_T_cf[..., :3, 0]
    half = np.array(SMALL_BOX_SIZE) / 2
    on_side = np.isclose(np.abs(positions[..., 0]), half[0]) | np.isclose(np.abs(positions[..., 1]), half[1])
    assert on_side.all() and np.allclose(inward[..., 2], 0.0)
    assert np.all(np.einsum("srk,srk->sr", inward[..., :2], positions[..., :2]) < 0)  # +x points into the box
    assert not np.allclose(bank.pl_T_cf[0], bank.pl_T_cf[1])
    # Every set holds the box's weight with at most TRAINING_MAX_PAD_FORCE a pad on the lowest friction drawn.
    from decplm.sim.contact_bank import TRAINING_MAX_PAD_FORCE, training_force_closure
    from decplm.usd.contacts import check_force_closure

    for frames in bank.pl_T_cf:
        result = check_force_closure(frames[:, :3, 3], frames[:, :3, 0], box.mass, config=training_force_closure())
        assert result.feasible and result.normal_forces.max() <= TRAINING_MAX_PAD_FORCE
    # Every world starts with its robots' pads READY_RETRACT short of their (bank) contact frames.
    scene = write_scene_usd(tmp_path / "box2.usda", SceneConfig(payload="box", robot_count=2))
    env = PLMEnv(scene, PLMEnvConfig(world_count=3, device="cpu", phase=1, randomize=False, observation_noise=False), bank)
    pads = env.pad_poses.numpy()[..., :3]
    frames = env.payload_poses.numpy()[:, None, :3] + env.payload_T_contact_frame.numpy()[..., :3]  # payload unrotated
    np.testing.assert_allclose(np.linalg.norm(pads - frames, axis=-1), READY_RETRACT, atol=0.01)
    with pytest.raises(DecplmError):
        sample_box_bank(make_payload("barrel"), 2, 1)


def test_contact_set_max_pad_force_caps_the_bank_or_keeps_every_force_closure_set(tmp_path, monkeypatch):
    from decplm.sim import contact_bank
    from decplm.train import plm_task
    from decplm.usd.contacts import check_force_closure
    from decplm.usd.payload import SMALL_BOX_SIZE, make_payload

    box = make_payload("box", size=SMALL_BOX_SIZE)

    def holding_forces(bank):
        results = [check_force_closure(f[:, :3, 3], f[:, :3, 0], box.mass, config=contact_bank.training_force_closure()) for f in bank.pl_T_cf]
        assert all(r.feasible for r in results)
        return np.array([r.normal_forces.max() for r in results])

    capped = contact_bank.sample_box_bank(box, 2, 6, seed=3, cache_dir=tmp_path)
    free = contact_bank.sample_box_bank(box, 2, 6, seed=3, cache_dir=tmp_path, max_pad_force=None)
    assert np.all(holding_forces(capped) <= contact_bank.TRAINING_MAX_PAD_FORCE)
    assert np.any(holding_forces(free) > contact_bank.TRAINING_MAX_PAD_FORCE)  # the paper's rule keeps harder sets
    assert len(list(tmp_path.glob("*.npz"))) == 2  # the cap is part of the cache key
    with pytest.raises(DecplmError, match="max_pad_force"):
        contact_bank.sample_box_bank(box, 2, 1, max_pad_force=0.0)
    # The training config's field is what the training env's bank is sampled with.
    assert PLMTrainingConfig().contact_set_max_pad_force == contact_bank.TRAINING_MAX_PAD_FORCE
    asked = []

    class Sampled(Exception):
        pass

    def record(*args, **kwargs):
        asked.append(kwargs["max_pad_force"])
        raise Sampled

    monkeypatch.setattr(plm_task, "sample_box_bank", record)
    for cap in (None, 12.5):
        with pytest.raises(Sampled):
            plm_task.make_plm_training_env(small_config(contact_set_max_pad_force=cap), "cpu", tmp_path / "run", bank_cache_dir=None)
    assert asked == [None, 12.5]
    with pytest.raises(DecplmError, match="contact_set_max_pad_force"):
        small_config(contact_set_max_pad_force=-1.0)


# ------------------------------------------------------------------------------------------------------
# training runs
# ------------------------------------------------------------------------------------------------------

RUNS = {
    "mappo-const+,cf+": ("mappo", "const+,cf+"),
    "mappo-const-,cf+": ("mappo", "const-,cf+"),
    "mappo-const+,cf_init": ("mappo", "const+,cf_init"),
    "mappo-const-,cf_init": ("mappo", "const-,cf_init"),
    "ippo": ("ippo", "const+,cf+"),
    "centralized": ("centralized", "const+,cf+"),
}
EXPECTED_SIZES = {  # (agents, policy input, critic input, action) for 2 robots
    "mappo": (2, ACTOR_OBSERVATION_SIZE, critic_observation_size(2), 9),
    "ippo": (2, ACTOR_OBSERVATION_SIZE, ACTOR_OBSERVATION_SIZE, 9),
    "centralized": (1, 2 * ACTOR_OBSERVATION_SIZE, critic_observation_size(2), 18),
}


@pytest.fixture(scope="module")
def trained_runs(tmp_path_factory, bank_cache):
    """Two iterations of every variant and baseline (shared by the tests below)."""
    runs = {}
    for name, (baseline, variant) in RUNS.items():
        run_dir = tmp_path_factory.mktemp(name.replace(",", "_"))
        config = small_config(baseline=baseline, variant=Variant.parse(variant))
        env = make_env(config, run_dir, bank_cache)
        torch.manual_seed(config.seed)  # as train_plm seeds before it builds the networks: the same initial actor
        initial = [p.detach().clone() for p in PLMRunner(env, config, run_dir / "unused").actor_critic.actor.parameters()]
        runner = train_plm(env, config, run_dir)
        runs[name] = (runner, run_dir, initial)
    return runs


@pytest.mark.parametrize("name", list(RUNS))
def test_every_variant_and_baseline_trains_and_writes_checkpoints(trained_runs, name):
    runner, run_dir, initial = trained_runs[name]
    baseline, variant = RUNS[name]
    assert runner.iteration == 2
    checkpoint = load_checkpoint(run_dir / "checkpoints" / "last.pt")
    assert (run_dir / "checkpoints" / "iteration_000001.pt").exists()
    assert checkpoint["iteration"] == 2 and len(checkpoint["git_commit"]) >= 7
    assert checkpoint["plm"]["baseline"] == baseline and Variant(**checkpoint["plm"]["variant"]) == Variant.parse(variant)
    assert checkpoint["curriculum"]["phase"] == 1
    agents, policy_size, critic_size, action_size = EXPECTED_SIZES[baseline]
    layout = runner.env.observation_layout
    assert (runner.env.agent_count, layout.size("policy"), layout.size("critic"), runner.env.action_size) == (
        agents, policy_size, critic_size, action_size
    )
    first_critic_layer = runner.actor_critic.critic.net.layers[0].weight
    assert tuple(first_critic_layer.shape[::2]) == (agents, critic_size)  # (agent, out, in): one critic per robot
    assert runner.actor_critic.actor.mean_net[0].in_features == policy_size
    trained = list(runner.actor_critic.actor.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(initial, trained)), "the actor did not change in two updates"
    plm_env = runner.env.plm_env
    assert plm_env.config.rewards.use_constellation == variant.startswith("const+")
    assert plm_env.config.observation.contact_frame_update_rate == 50.0 and not plm_env.config.observation.cf_init
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run_dir))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"curriculum/phase", "reward/contact_constellation", "reward/lost_contact", "losses/value_loss"} <= tags
    assert sum(tag.startswith("reward/") for tag in tags) == len(plm_env.reward_term_names)


def test_a_resumed_run_continues_its_episodes_as_if_never_stopped_and_an_old_checkpoint_starts_fresh_ones(
    trained_runs, tmp_path, bank_cache, capsys
):
    """A run stopped after its first iteration and resumed by a new process (the env built anew) continues the
    episodes it had in progress (``checkpoints/last_env.pt``, matched to ``last.pt``): its second iteration is the
    uninterrupted run's, bit for bit (weights, the runner's episode counters, every number of the env's state). A
    checkpoint without them (one from before they were kept; one whose file went missing) resumes as before, with
    fresh episodes."""
    from decplm.train.checkpoint import save_checkpoint

    _, reference_dir, _ = trained_runs["mappo-const+,cf+"]
    config = small_config(baseline="mappo", variant=Variant.parse("const+,cf+"))
    train_plm(make_env(config, tmp_path, bank_cache), replace(config, runner=replace(config.runner, max_iterations=1)), tmp_path)
    checkpoints = tmp_path / "checkpoints"
    stopped = load_checkpoint(checkpoints / "last.pt")
    assert stopped["runner"] is None and stopped["env"] is None and stopped["pending_episodes"]["file"] == "last_env.pt"
    pending = load_checkpoint(checkpoints / "last_env.pt")
    assert pending["token"] == stopped["pending_episodes"]["token"] and pending["iteration"] == 1
    assert pending["env"]["episode"]["episode_step"].tolist() == [4, 4]  # one rollout of 4 steps into the episodes

    env = make_env(config, tmp_path, bank_cache)
    resumed = train_plm(env, config, tmp_path, resume=True)
    assert "fresh episodes" not in capsys.readouterr().out
    assert env.plm_env.episode_step.numpy().tolist() == [8, 8] and resumed.episode_length.tolist() == [8.0, 8.0]
    reference = load_checkpoint(reference_dir / "checkpoints" / "last.pt")
    assert_same_tensors(load_checkpoint(checkpoints / "last.pt")["model"], reference["model"], "model")
    assert_same_tensors(load_checkpoint(checkpoints / "last_env.pt"), load_checkpoint(reference_dir / "checkpoints" / "last_env.pt"))

    # A checkpoint from before: the runner's counters inside it, no state of the env's (a PLMEnv had none).
    old = {key: value for key, value in stopped.items() if key not in ("pending_episodes", "curriculum_applied")}
    old.update(env={}, runner={key: pending[key] for key in ("episode_return", "episode_length")})
    old["runner"]["observations"] = env.observe()
    save_checkpoint(tmp_path / "old" / "checkpoints" / "last.pt", old)
    save_checkpoint(tmp_path / "lost" / "checkpoints" / "last.pt", stopped)  # its last_env.pt left behind
    for name, said in (("old", None), ("lost", "last_env.pt does not exist")):
        runner = PLMRunner(env, config, tmp_path / name)
        runner.load(tmp_path / name / "checkpoints" / "last.pt")
        out = capsys.readouterr().out
        assert runner.observations is None and runner._applied is None
        assert (said in out and "starting fresh episodes" in out) if said else "fresh episodes" not in out, out
    runner.learn()  # iteration 2 from fresh episodes
    assert env.plm_env.episode_step.numpy().tolist() == [4, 4] and runner.episode_length.tolist() == [4.0, 4.0]


def test_critic_inputs_grow_with_three_robots(tmp_path, bank_cache):
    config = small_config(robot_count=3)
    env = make_env(config, tmp_path, bank_cache)
    runner = PLMRunner(env, config, tmp_path)
    runner.apply_curriculum()
    runner.collect()
    assert runner.storage.critic_observations.shape[-2:] == (3, critic_observation_size(3))
    assert runner.actor_critic.critic.net.layers[0].weight.shape == (3, 256, critic_observation_size(3))
    values = runner.actor_critic.value(runner.storage.critic_observations[0])
    assert values.shape == (2, 3) and torch.isfinite(values).all()


def test_a_warm_start_on_another_team_size_takes_the_actor_and_starts_the_critics_afresh(trained_runs, tmp_path, bank_cache):
    """``--init`` from a 2-robot run into a 3-robot one: each robot's actor (and its observation normalizer) is the
    checkpoint's, the critics (whose inputs grow with the team) are this run's fresh ones. A centralized checkpoint
    (one policy acting for two robots) fits no team's robots."""
    _, run_dir, _ = trained_runs["mappo-const+,cf+"]
    saved = load_checkpoint(run_dir / "checkpoints" / "last.pt")["model"]
    config = small_config(robot_count=3)
    runner = PLMRunner(make_env(config, tmp_path, bank_cache), config, tmp_path / "run")
    fresh = {k: v.clone() for k, v in runner.actor_critic.state_dict().items()}
    runner.initialize_from(run_dir / "checkpoints" / "last.pt")
    state = runner.actor_critic.state_dict()
    actor_keys = [k for k in saved if k.startswith(("actor.", "policy_normalizer."))]
    assert actor_keys and all(torch.equal(state[k], saved[k]) for k in actor_keys)
    assert any(not torch.equal(fresh[k], saved[k]) for k in actor_keys)  # the load changed something
    critic_keys = [k for k in fresh if not k.startswith(("actor.", "policy_normalizer."))]
    assert critic_keys and all(torch.equal(state[k], fresh[k]) for k in critic_keys)
    _, centralized_dir, _ = trained_runs["centralized"]
    with pytest.raises(CheckpointMismatchError, match="action size"):
        runner.initialize_from(centralized_dir / "checkpoints" / "last.pt")


def test_a_centralized_checkpoint_is_evaluated_as_one_network_for_its_team(trained_runs, tmp_path):
    """``make_plm_policy`` gives a centralized run's checkpoint as one network over the team's joint observation
    (robot 0's first), whose joint action is each robot's, as the trained torch network computes; on another team
    size it is refused."""
    import warp as wp

    from decplm.sim.evaluation import CentralizedPolicy
    from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
    from decplm.sim.policy_sources import make_plm_policy
    from decplm.train.checkpoint import actor_critic_from_checkpoint
    from decplm.usd.scene import SceneConfig, write_scene_usd

    _, run_dir, _ = trained_runs["centralized"]
    path = run_dir / "checkpoints" / "last.pt"
    policy = make_plm_policy(str(path))
    assert isinstance(policy, CentralizedPolicy) and policy.team_size == 2
    env = PLMEnv(write_scene_usd(tmp_path / "box2.usda", SceneConfig(payload="box", robot_count=2)),
                 PLMEnvConfig(world_count=3, device="cpu", phase=2))
    policy.bind(env)
    policy.act(env)
    network = actor_critic_from_checkpoint(load_checkpoint(path))
    with torch.no_grad():
        joint = network.policy_normalizer(wp.to_torch(env.observations["policy"]).reshape(3, 1, -1))
        expected = network.actor.mean_net(joint).reshape(3, 2, 9)
    np.testing.assert_allclose(env.actions.numpy(), expected.numpy(), atol=1e-5)
    env3 = PLMEnv(write_scene_usd(tmp_path / "box3.usda", SceneConfig(payload="box", robot_count=3)),
                  PLMEnvConfig(world_count=1, device="cpu", phase=2))
    with pytest.raises(DecplmError, match="centralized policy for 2 robots; this scene has 3"):
        policy.bind(env3)


def test_a_sweep_runs_a_centralized_policy_on_its_own_team_size_only(trained_runs):
    """The paper's out-of-distribution table has the centralized baseline on the 2-robot log only: a sweep keeps a
    centralized policy's jobs of its team size, says which it skipped, and leaves a shared actor's alone."""
    from decplm.sim.sweep import SweepConfig, skipped_jobs, sweep_jobs

    central = str(trained_runs["centralized"][1] / "checkpoints" / "last.pt")
    shared = str(trained_runs["mappo-const+,cf+"][1] / "checkpoints" / "last.pt")
    config = SweepConfig(policies=(("central", central), ("team", shared)), parts=("team", "ood"), team_sizes=(2, 3))
    jobs = [(j["policy"], j["payload"], j["robots"]) for j in sweep_jobs(config)]
    assert jobs == [("central", "box", 2), ("central", "log", 2),
                    ("team", "box", 2), ("team", "box", 3), ("team", "log", 2), ("team", "barrel", 3), ("team", "couch", 5)]
    assert skipped_jobs(config) == ["central acts for a team of 2 only (centralized): its jobs with 3, 5 robots are skipped"]


def test_two_robot_actor_runs_on_six_robots(trained_runs, tmp_path):
    from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
    from decplm.usd.scene import SceneConfig, write_scene_usd

    _, run_dir, _ = trained_runs["mappo-const+,cf+"]
    scene = write_scene_usd(tmp_path / "box6.usda", SceneConfig(payload="box", robot_count=6))
    env = PLMEnv(scene, PLMEnvConfig(world_count=1, device="cpu", phase=2))
    actor = load_plm_actor(run_dir / "checkpoints" / "last.pt", tuple_terms(env), env.action_size)
    import warp as wp

    observations = wp.to_torch(env.observations["policy"])
    for _ in range(3):
        with torch.no_grad():
            actions = actor(observations)
        assert actions.shape == (1, 6, 9) and torch.isfinite(actions).all()
        wp.to_torch(env.actions).copy_(actions)
        env.step()
    assert np.isfinite(env.reward.numpy()).all()
    # Robots with the same observation get the same action: one shared actor, no robot index inside.
    same = observations[:, :1].expand(1, 6, -1)
    with torch.no_grad():
        out = actor(same)
    assert torch.allclose(out, out[:, :1].expand_as(out))
    _, centralized_dir, _ = trained_runs["centralized"]
    with pytest.raises(CheckpointMismatchError):
        load_plm_actor(centralized_dir / "checkpoints" / "last.pt", tuple_terms(env), env.action_size)


def test_init_takes_the_networks_and_annealing_stage_but_not_the_counters(trained_runs, tmp_path):
    from decplm.train.checkpoint import weights_copy

    runner, run_dir, _ = trained_runs["mappo-const+,cf_init"]
    checkpoint = load_checkpoint(run_dir / "checkpoints" / "last.pt")
    checkpoint["curriculum"]["anneal_stage"] = 2  # as if the first run had annealed to 5 Hz
    # A weights-only copy (decplm export --weights-only) is enough to start from, not to resume.
    torch.save(weights_copy(checkpoint), tmp_path / "init.pt")
    config = small_config(variant=Variant.parse("const+,cf_init"), curriculum=CurriculumConfig(start_phase=2, auto_advance=False))
    warm = PLMRunner(runner.env, config, tmp_path / "warm")
    with pytest.raises(CheckpointMismatchError, match="weights only.*--init"):
        warm.load(tmp_path / "init.pt")
    warm.initialize_from(tmp_path / "init.pt")
    assert warm.iteration == 0 and warm.curriculum.phase == 2 and warm.curriculum.anneal_stage == 2
    for name, value in warm.actor_critic.state_dict().items():
        assert torch.equal(value, checkpoint["model"][name]), name
    warm.apply_curriculum()
    observation = runner.env.plm_env.config.observation
    assert runner.env.plm_env.phase == 2 and observation.contact_frame_update_rate == 5.0 and not observation.cf_init

    # From a cf+ checkpoint (it never annealed; its counter only counts iterations) the schedule starts at its first rate.
    _, plus_dir, _ = trained_runs["mappo-const+,cf+"]
    plus = load_checkpoint(plus_dir / "checkpoints" / "last.pt")
    plus["curriculum"]["stage_iterations"] = 1579
    torch.save(weights_copy(plus), tmp_path / "plus.pt")
    from_plus = PLMRunner(runner.env, config, tmp_path / "from_plus")
    from_plus.initialize_from(tmp_path / "plus.pt")
    assert from_plus.curriculum.anneal_stage == 0 and from_plus.curriculum.stage_iterations == 0
    from_plus.apply_curriculum()
    assert runner.env.plm_env.config.observation.contact_frame_update_rate == config.annealing.rates[0]


def test_the_annealing_keeps_the_contact_frame_hold_the_config_chose(tmp_path, bank_cache):
    """``annealing.contact_frame_hold`` reaches the env, a stage switch changes the rate and the mask only, and with
    ``odometry`` the shown frame is the last refreshed world frame in today's base frame."""
    with pytest.raises(DecplmError, match="annealing.contact_frame_hold must be one of base, odometry, lift"):
        AnnealingConfig(contact_frame_hold="world")
    config = small_config(variant=Variant.parse("const+,cf_init"), annealing=AnnealingConfig(contact_frame_hold="odometry"))
    env = make_env(config, tmp_path, bank_cache)
    assert env.plm_env.config.observation.contact_frame_hold == "odometry"
    env.set_contact_frame_observation(0.25, False)
    plm_env = env.plm_env
    observation = plm_env.config.observation
    assert (observation.contact_frame_hold, observation.contact_frame_update_rate, observation.cf_init) == ("odometry", 0.25, False)
    plm_env.reset()
    for _ in range(3):
        plm_env.step()
    world = plm_env.task.held_world_contact_frames.numpy()
    shown = plm_env.task.held_contact_frames.numpy()
    expected = transform_multiply(transform_inverse(plm_env.team.base_poses.numpy()), world)
    np.testing.assert_allclose(shown[..., :3], expected[..., :3], atol=1e-4)
    # A step of the mask's ramp: the first worlds go to cf_init, the rest keep the rate
    env.set_contact_frame_observation(0.25, True, 0.5)
    observation = plm_env.config.observation
    assert (observation.cf_init, observation.cf_init_world_share, observation.contact_frame_update_rate) == (True, 0.5, 0.25)
    assert observation.masked_world_count(plm_env.world_count) == math.ceil(plm_env.world_count / 2)


def test_a_warm_started_run_records_its_lineage_through_saves_resumes_and_further_warm_starts(trained_runs, tmp_path):
    """``--init`` records what it started from (file, hash, iteration, phases), a checkpoint saved and resumed keeps
    it, and a warm start from that checkpoint nests it: :func:`lineage` lists the runs oldest first."""
    from decplm.checkpoints import file_sha256
    from decplm.train.plm import lineage

    runner, run_dir, _ = trained_runs["mappo-const+,cf+"]
    first = run_dir / "checkpoints" / "last.pt"
    parent = load_checkpoint(first)
    assert lineage(parent)[0]["source"] is None and len(lineage(parent)) == 1  # a fresh policy: no warm start
    config = small_config(curriculum=CurriculumConfig(start_phase=3, auto_advance=False))
    warm = PLMRunner(runner.env, config, tmp_path / "warm")
    warm.initialize_from(first)
    torch.save(warm.state_dict(), tmp_path / "warm.pt")
    resumed = PLMRunner(runner.env, config, tmp_path / "resumed")
    resumed.load(tmp_path / "warm.pt")
    assert resumed.warm_start == warm.warm_start
    again = PLMRunner(runner.env, config, tmp_path / "again")
    again.initialize_from(tmp_path / "warm.pt")
    runs = lineage(again.state_dict())
    assert [run["source"] for run in runs] == [str(first), str(tmp_path / "warm.pt"), None]
    assert runs[0]["sha256"] == file_sha256(first) and runs[1]["sha256"] == file_sha256(tmp_path / "warm.pt")
    assert runs[0]["iteration"] == parent["iteration"] and runs[0]["switches"] == [list(s) for s in parent["curriculum"]["switches"]]
    assert runs[1]["iteration"] == 0 and runs[1]["phase"] == 3 and runs[2]["iteration"] == 0


def test_init_noise_config_restarts_the_exploration_noise_and_keeps_the_weights(trained_runs, tmp_path):
    runner, run_dir, _ = trained_runs["mappo-const+,cf+"]
    checkpoint = load_checkpoint(run_dir / "checkpoints" / "last.pt")
    checkpoint["model"]["actor.log_std"] = torch.full_like(checkpoint["model"]["actor.log_std"], math.log(0.3))
    torch.save(checkpoint, tmp_path / "noisy.pt")
    noise = (0.03,) * 6 + (0.02,) * 3
    config = small_config()
    model = replace(config.runner.model, init_noise_std=noise, max_noise_std=(0.05,) * 9)
    config = replace(config, runner=replace(config.runner, model=model))
    kept = PLMRunner(runner.env, config, tmp_path / "kept")
    kept.initialize_from(tmp_path / "noisy.pt")
    # The checkpoint's 0.3 is kept, under this config's ceiling.
    assert torch.allclose(kept.actor_critic.actor.log_std.exp(), torch.full((9,), 0.05))
    fresh = PLMRunner(runner.env, config, tmp_path / "fresh")
    fresh.initialize_from(tmp_path / "noisy.pt", noise="config")
    assert torch.allclose(fresh.actor_critic.actor.log_std.exp(), torch.tensor(noise))
    for name, value in fresh.actor_critic.state_dict().items():
        if name != "actor.log_std":
            assert torch.equal(value, checkpoint["model"][name]), name
    with pytest.raises(DecplmError, match="init noise"):
        fresh.initialize_from(tmp_path / "noisy.pt", noise="fresh")


def tuple_terms(env):
    from decplm.train.env import ObservationTerm

    return tuple(ObservationTerm(name, size) for name, size in env.observation_fields["policy"])


def test_phase_switch_by_measured_success_is_logged_and_switches_the_env(tmp_path, bank_cache):
    # The contact check moved to 0.08 s (4 steps) so that a 4-step rollout measures it; threshold 0 so the
    # switch depends only on a measurement arriving through the env's device-side tallies.
    config = small_config(
        success=SuccessConfig(contact_check_time=0.08),
        curriculum=CurriculumConfig(min_phase_iterations=1, max_phase_iterations=(100, 100), pinch_success_threshold=0.0),
    )
    env = make_env(config, tmp_path, bank_cache)
    runner = train_plm(env, config, tmp_path)
    assert runner.curriculum.switches == [[1, 1, 2]]
    plm_env = runner.env.plm_env
    assert plm_env.phase == 2 and plm_env.termination_config.episode_length == 14.0
    # Phase 2 starts its payloads in the warm-up's U(2, 8) kg (one iteration in: 1/200 of the way to U(0.1, 2)).
    masses = plm_env.payload_masses
    assert np.all((masses >= 2.0 - 0.01 * 1.9) & (masses <= 8.0)), masses
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tmp_path))
    events.Reload()
    assert [e.value for e in events.Scalars("curriculum/phase")] == [1.0, 2.0]
    # Logged for the iteration it describes: phase 2's first rollout ran at the warm-up's start.
    assert [e.value for e in events.Scalars("curriculum/lift_mass_warmup_fraction")] == [0.0]
    share = events.Scalars("curriculum/phase1/pinch_contact_share")
    assert len(share) == 1 and 0.0 <= share[0].value <= 1.0
    # With how many checks it was measured (the switch rule weighs each iteration by that count).
    count = events.Scalars("curriculum/phase1/pinch_contact_count")
    assert len(count) == 1 and count[0].value >= 1.0
    # The policy phase 1 ended with is kept beside the periodic checkpoints, already in phase 2.
    kept = torch.load(tmp_path / "checkpoints" / "phase1_end.pt", weights_only=False)
    assert kept["iteration"] == 1 and kept["curriculum"]["phase"] == 2
    assert kept["model"].keys() == runner.actor_critic.state_dict().keys() and runner.iteration > 1


def test_logged_reward_terms_are_contributions_that_sum_to_the_reward(tmp_path, bank_cache):
    from decplm.train.runner import Runner

    config = small_config(curriculum=CurriculumConfig(start_phase=1))
    env = make_env(config, tmp_path, bank_cache)
    runner = Runner(env, config.runner, tmp_path / "run")
    runner.reset_env()
    sums = runner.collect()
    terms = {name: value.item() for name, value in sums.items() if name.startswith("reward/")}
    assert len(terms) == rewards.TERM_COUNT == 23  # every term is logged, the ones weighted 0 too
    # Weighted: the phase-1 leg-motion penalty carries its 10x phase scale, and the terms add up to the reward.
    assert sum(terms.values()) == pytest.approx(runner.storage.rewards.mean().item(), rel=1e-4, abs=1e-6)
    assert terms["reward/leg_motion"] <= 0.0 and terms["reward/height_tracking"] == 0.0


def test_env_overrides_reach_the_training_environment_and_bad_ones_name_the_field(tmp_path, bank_cache):
    """``PLMTrainingConfig.env`` tunes the environment (reward weights, terminations) without code edits."""
    overrides = {"rewards": {"termination": {"weight": 55.0}}, "terminations": {"height_check_time": 100.0}}
    config = small_config(env=overrides)
    assert PLMTrainingConfig.from_dict(json.loads(json.dumps(config.to_dict()))).env == overrides
    env = make_env(config, tmp_path, bank_cache)
    plm_env = env.plm_env if hasattr(env, "plm_env") else env.env.plm_env
    assert plm_env.config.rewards.termination.weight == 55.0
    assert plm_env.config.rewards.contact_constellation.weight == RewardConfig().contact_constellation.weight
    assert plm_env.config.terminations.height_check_time == 100.0
    with pytest.raises(DecplmError, match=r"env\.rewards\.terminaton: RewardConfig has no such field"):
        make_env(small_config(env={"rewards": {"terminaton": {"weight": 1.0}}}), tmp_path / "bad", bank_cache)
    with pytest.raises(DecplmError, match="env.world_count is set by the training config"):
        make_env(small_config(env={"world_count": 8}), tmp_path / "bad2", bank_cache)


def test_a_misspelt_plm_override_is_an_error_that_names_it(tmp_path, monkeypatch, capsys):
    """Every part of DECPLM_PLM_CONFIG is checked before any environment is built (the non-env parts used to fail
    with a bare TypeError, or a nested one not at all)."""
    from decplm.cli import main

    overrides = tmp_path / "overrides.json"
    for bad, named in [
        ({"runner": {"ppo": {"epochs": 1}}}, "DECPLM_PLM_CONFIG.runner.ppo.epochs: PPOConfig has no such field"),
        ({"curriculum": {"start": 2}}, "DECPLM_PLM_CONFIG.curriculum.start: CurriculumConfig has no such field"),
        ({"contact_sets": 2}, "DECPLM_PLM_CONFIG.contact_sets: PLMTrainingConfig has no such field"),
        ([1, 2], "expected a dict of PLMTrainingConfig fields"),
    ]:
        overrides.write_text(json.dumps(bad))
        monkeypatch.setenv("DECPLM_PLM_CONFIG", str(overrides))
        assert main(["train", "plm", "--device", "cpu", "--worlds", "2", "--out", str(tmp_path / "run")]) != 0
        err = capsys.readouterr().err
        assert named in err, err
        assert not (tmp_path / "run").exists()


def test_success_tallies_count_lifts_at_the_check_time_with_their_heights(tmp_path, bank_cache):
    env = make_env(small_config(curriculum=CurriculumConfig(start_phase=2, auto_advance=False)), tmp_path, bank_cache)
    training = env if hasattr(env, "plm_env") else env.env
    training.success_metrics()  # clear what the first reset tallied
    check = training.success.lift_check_time
    training._episode_time[:] = check
    training._height_command[:] = torch.tensor([0.2, 0.0])  # world 1 is not commanded to lift: not counted
    training._payload_height[:] = training._rest_height + torch.tensor([0.19, 0.05])
    training._terminated.zero_()
    training._truncated.zero_()
    training._tally(*not_ended_before(training))
    metrics = training.success_metrics()
    assert metrics["lift_success_count"] == 1 and metrics["lift_success_share"] == 1.0  # 1 cm off, within 3 cm
    assert metrics["lift_raised_height"] == pytest.approx(0.19, abs=1e-5)
    assert metrics["lift_commanded_height"] == pytest.approx(0.2, abs=1e-6)
    assert math.isnan(metrics["pinch_contact_share"]) and metrics["pinch_contact_count"] == 0  # 6 s is not the 4 s check
    training._episode_time[:] = check
    training._payload_height[:] = training._rest_height + torch.tensor([0.12, 0.0])
    training._tally(*not_ended_before(training))
    metrics = training.success_metrics()
    assert metrics["lift_success_share"] == 0.0 and metrics["lift_raised_height"] == pytest.approx(0.12, abs=1e-5)
    assert math.isnan(training.success_metrics()["lift_raised_height"])  # the tallies were reset


def not_ended_before(training):
    """The ``before`` arguments of ``PLMTrainingEnv._tally`` for worlds that did not end in the step."""
    return training._episode_time - training.plm_env.config.control_dt, training._height_command.clone(), training._payload_height - training._rest_height


def test_an_episode_that_ends_before_a_check_counts_as_failing_it(tmp_path, bank_cache):
    env = make_env(small_config(curriculum=CurriculumConfig(start_phase=2, auto_advance=False)), tmp_path, bank_cache)
    training = env if hasattr(env, "plm_env") else env.env
    training.success_metrics()
    # Both worlds ended in this step and were reset (clock 0, no command): world 0 at 3 s, commanded 0.2 m and
    # raised 0.05 m; world 1 at 5 s with no lift command.
    training._episode_time[:] = 0.0
    training._height_command[:] = 0.0
    training._terminated[:] = 1
    dt = training.plm_env.config.control_dt
    training._tally(torch.tensor([3.0, 5.0]) - dt, torch.tensor([0.2, 0.0]), torch.tensor([0.05, 0.0]))
    metrics = training.success_metrics()
    assert metrics["pinch_contact_count"] == 1 and metrics["pinch_contact_share"] == 0.0  # world 0 missed the 4 s check
    assert metrics["lift_success_count"] == 1 and metrics["lift_success_share"] == 0.0  # world 1 was not lifting
    assert metrics["lift_raised_height"] == pytest.approx(0.05) and metrics["lift_commanded_height"] == pytest.approx(0.2)
    # An episode that ends on the step its clock reaches the check (the lift-lag end) fails it; one that ends after
    # the check was counted there.
    training._terminated[:] = 1
    training._tally(torch.tensor([6.0 - dt, 6.0]), torch.tensor([0.2, 0.2]), torch.tensor([0.05, 0.05]))
    metrics = training.success_metrics()
    assert metrics["lift_success_count"] == 1 and metrics["lift_success_share"] == 0.0
    # A time-out before the checks (a first episode cut short by stagger_episodes) is not counted at all.
    training._terminated[:] = 0
    training._truncated[:] = 1
    training._tally(torch.tensor([3.0, 5.0]) - dt, torch.tensor([0.2, 0.2]), torch.tensor([0.05, 0.05]))
    metrics = training.success_metrics()
    assert metrics["pinch_contact_count"] == 0 and metrics["lift_success_count"] == 0


def test_the_noise_ceiling_holds_through_updates_and_is_checked():
    from decplm.train.models import ActorCritic, GaussianActor, ModelConfig
    from decplm.train.ppo import PPO
    from decplm.train.storage import RolloutStorage

    ceiling = (0.1, 0.1, 0.05)
    config = ModelConfig(actor_hidden_sizes=(8,), critic_hidden_sizes=(8,), init_noise_std=(0.1, 0.05, 0.05), max_noise_std=ceiling)
    model = ActorCritic(4, 6, 3, 2, config)
    # Zero advantages: the surrogate says nothing about the spread and the entropy bonus alone widens it.
    storage = RolloutStorage(4, 8, 2, 4, 6, 3, torch.device("cpu"))
    generator = torch.Generator().manual_seed(0)
    for name in ("policy_observations", "critic_observations", "actions", "action_means", "values", "returns"):
        buffer = getattr(storage, name)
        buffer.copy_(torch.randn(buffer.shape, generator=generator))
    storage.action_stds.fill_(0.1)
    storage.advantages.zero_()
    storage.step = 4
    ppo = PPO(model, PPOConfig(entropy_coef=0.01, learning_rate=0.05, schedule="fixed", normalize_advantages=False))
    for _ in range(5):
        ppo.update(storage)
    assert torch.allclose(model.actor.log_std.exp(), torch.tensor(ceiling))
    unbounded = ActorCritic(4, 6, 3, 2, replace(config, max_noise_std=None))
    PPO(unbounded, PPOConfig(entropy_coef=0.01, learning_rate=0.05, schedule="fixed", normalize_advantages=False)).update(storage)
    assert bool(torch.all(unbounded.actor.log_std.exp() > torch.tensor(ceiling)))  # what the ceiling stops
    with pytest.raises(DecplmError, match="below init_noise_std"):
        GaussianActor(4, 3, (8,), "elu", 0.2, max_noise_std=0.1)
    with pytest.raises(DecplmError, match="max_noise_std has 2 values for 3 actions"):
        GaussianActor(4, 3, (8,), "elu", 0.1, max_noise_std=(0.1, 0.2))


def test_a_run_trains_on_another_payload_with_its_planned_contact_set_and_resumes_on_the_box(tmp_path, bank_cache, capsys):
    """``training_payload``: the log's scene and its one planned set; a resume may go back to the box's bank (with
    fresh episodes: the log's do not fit the box's env)."""
    with pytest.raises(DecplmError, match="training_payload must be one of box, log"):
        small_config(training_payload="lgo")
    config = small_config(training_payload="log", runner=replace(small_config().runner, max_iterations=1))
    assert PLMTrainingConfig.from_dict(json.loads(json.dumps(config.to_dict()))).training_payload == "log"
    assert PLMTrainingConfig.from_dict({k: v for k, v in small_config().to_dict().items() if k != "training_payload"}).training_payload == "box"  # older runs
    env = make_env(config, tmp_path, bank_cache)
    plm_env = env.plm_env
    assert plm_env.bank.pl_T_cf.shape[:2] == (1, 2)  # one planned set, two robots
    assert np.any(plm_env.payload_roll_axis)  # a log: the drop check lets it roll about its length
    assert "log" in (tmp_path / "training_scene_2r.usda").read_text().lower()
    runner = train_plm(env, config, tmp_path)
    assert runner.iteration == 1
    box = replace(config, training_payload="box", runner=replace(config.runner, max_iterations=2))
    box_env = make_env(box, tmp_path, bank_cache)
    assert box_env.plm_env.bank.pl_T_cf.shape[:2] == (box.contact_set_count, 2) and not np.any(box_env.plm_env.payload_roll_axis)
    capsys.readouterr()
    resumed = train_plm(box_env, box, tmp_path, resume=True)
    assert resumed.iteration == 2
    out = capsys.readouterr().out
    assert "do not fit this env" in out and "payload: saved 'log', this env has 'box'" in out and "starting fresh episodes" in out, out


def test_phase_three_starts_its_own_exploration_noise_at_the_switch_and_keeps_its_ceiling_on_resume(trained_runs, tmp_path):
    """``phase3_init_noise_std`` / ``phase3_max_noise_std``: the pinch's narrow noise in phases 1-2, phase 3's wider
    base-command noise from the switch on, and a resume in phase 3 keeps its noise under phase 3's ceiling."""
    from decplm.train.plm import PHASE3_INIT_NOISE_STD, PHASE3_MAX_NOISE_STD

    with pytest.raises(DecplmError, match="given together"):
        CurriculumConfig(phase3_max_noise_std=None)
    with pytest.raises(DecplmError, match="below phase3_init_noise_std"):
        CurriculumConfig(phase3_init_noise_std=(0.2,), phase3_max_noise_std=(0.1,))
    saved = small_config().to_dict()  # a run saved before the fields: phase 3 under the runner's noise
    for name in ("phase3_init_noise_std", "phase3_max_noise_std"):
        del saved["curriculum"][name]
    assert PLMTrainingConfig.from_dict(saved).curriculum.phase3_max_noise_std is None

    runner_init, runner_max = default_plm_runner_config().model.init_noise_std, default_plm_runner_config().model.max_noise_std
    assert max(runner_max[6:]) < min(PHASE3_INIT_NOISE_STD[6:])  # the switch must widen the base noise to pass below
    env = trained_runs["mappo-const+,cf+"][0].env
    # Phase 2 ends on time after one iteration; the second runs in phase 3.
    config = small_config(curriculum=CurriculumConfig(start_phase=2, min_phase_iterations=1, max_phase_iterations=(100, 1)))
    runner = PLMRunner(env, config, tmp_path)
    actor = runner.actor_critic.actor
    assert torch.allclose(actor.log_std.exp(), torch.tensor(runner_init)) and torch.allclose(actor.max_log_std.exp(), torch.tensor(runner_max))
    runner.learn()
    assert runner.curriculum.switches == [[1, 2, 3]] and runner.iteration == 2
    assert torch.allclose(actor.max_log_std.exp(), torch.tensor(PHASE3_MAX_NOISE_STD))
    std = actor.log_std.exp().detach()
    assert bool(torch.all(std[6:] > 0.1)) and bool(torch.all(std <= torch.tensor(PHASE3_MAX_NOISE_STD) + 1e-6)), std
    ended = load_checkpoint(tmp_path / "checkpoints" / "phase2_end.pt")["model"]["actor.log_std"].exp()
    assert bool(torch.all(ended <= torch.tensor(runner_max) + 1e-6))  # phase 2's policy keeps phase 2's noise

    resumed = PLMRunner(env, config, tmp_path / "resumed")  # built in phase 2, then restored into phase 3
    resumed.load(tmp_path / "checkpoints" / "last.pt")
    assert resumed.curriculum.phase == 3
    assert torch.allclose(resumed.actor_critic.actor.log_std.exp(), std)  # the run's noise, not a restart
    assert torch.allclose(resumed.actor_critic.actor.max_log_std.exp(), torch.tensor(PHASE3_MAX_NOISE_STD))
    # A new run that starts in phase 3 starts at its noise; without the fields phase 3 keeps the runner's.
    started = PLMRunner(env, small_config(curriculum=CurriculumConfig(start_phase=3)), tmp_path / "p3")
    assert torch.allclose(started.actor_critic.actor.log_std.exp(), torch.tensor(PHASE3_INIT_NOISE_STD))
    plain = CurriculumConfig(start_phase=3, phase3_init_noise_std=None, phase3_max_noise_std=None)
    unchanged = PLMRunner(env, small_config(curriculum=plain), tmp_path / "plain")
    assert torch.allclose(unchanged.actor_critic.actor.max_log_std.exp(), torch.tensor(runner_max))


@pytest.mark.parametrize("robots", range(2, 11))
def test_the_shipped_training_banks_are_the_planners_and_spare_a_fresh_cache_the_planning(tmp_path, monkeypatch, robots):
    """The package ships the default run's contact-set bank for every team size under the cache's own name (a hash of
    every input): its first sets are what the planner plans from those inputs today, and a run with an empty cache
    reads it instead of planning (about a minute a bank on a CPU core)."""
    from decplm.sim import contact_bank
    from decplm.sim.plm_env import PLMEnvConfig
    from decplm.train.plm_task import training_bank_arguments

    args = training_bank_arguments(PLMTrainingConfig(robot_count=robots), PLMEnvConfig())
    name = contact_bank.bank_file_name(args["payload"], args["robot_count"], args["set_count"], args["seed"], "sim",
                                       args["force_closure"], args["max_pad_force"])
    shipped = contact_bank.SHIPPED_BANKS / name
    assert shipped.exists(), f"the default training bank {name} is not shipped: the planner's inputs changed, plan it anew"
    planned = contact_bank.sample_box_bank(**{**args, "set_count": 2})  # the same random draws, the first 2 sets
    with np.load(shipped) as data:
        assert data["pl_T_cf"].shape == (128, robots, 4, 4)
        for key, value in (("pl_T_cf", planned.pl_T_cf), ("cf_T_base", planned.cf_T_base),
                           ("arm_contact_pose", planned.arm_contact_pose), ("arm_ready_pose", planned.arm_ready_pose)):
            np.testing.assert_array_equal(data[key][:2], value)

    def no_planning(*args, **kwargs):
        raise AssertionError("planned a bank that ships")

    monkeypatch.setattr(contact_bank, "sample_box_contact_sets", no_planning)
    bank = contact_bank.sample_box_bank(**args, cache_dir=tmp_path)
    assert bank.pl_T_cf.shape == (128, robots, 4, 4) and not any(tmp_path.iterdir())


def test_several_training_payloads_split_the_worlds_and_train_side_by_side(tmp_path, bank_cache):
    """``training_payload`` as a list: the worlds split by share, one scene and seed each (the box with its bank, the
    log with its planned set), one batch for the trainer, success pooled over the payloads by count."""
    from decplm.sim.torch_bridge import MixedPLMTrainingEnv

    assert PLMTrainingConfig(training_payload=["box", "log"], world_count=5).training_world_counts() == (3, 2)
    assert PLMTrainingConfig(training_payload=("box", "log", "barrel"), training_payload_shares=(1, 1, 2), world_count=8).training_world_counts() == (2, 2, 4)
    assert PLMTrainingConfig(training_payload=("box", "log"), training_payload_shares=(1000, 1), world_count=3).training_world_counts() == (2, 1)
    # Shares of the robots: each part's robot rows follow its share (2 x 1000 = 10 x 200), its worlds its share / team size.
    pooled = replace(PLMTrainingConfig().runner, model=replace(PLMTrainingConfig().runner.model, critic_kind="pooled"))
    by_robots = PLMTrainingConfig(training_payload=("box:2", "box:10"), world_count=1200, runner=pooled,
                                  training_payload_share_unit="robots")
    assert by_robots.training_world_counts() == (1000, 200)
    assert replace(by_robots, training_payload_shares=(1, 3), world_count=8).training_world_counts() == (5, 3)
    assert replace(by_robots, training_payload_share_unit="worlds").training_world_counts() == (600, 600)
    for bad, match in (({"training_payload": ["box", "box"]}, "names a payload twice"), ({"training_payload": []}, "names no payload"),
                       ({"training_payload": ["box", "lgo"]}, "must be one of"), ({"training_payload": ["box", "log"], "training_payload_shares": (1,)}, "one positive share"),
                       ({"training_payload": ["box", "log", "couch"], "world_count": 2}, "at least one world each"),
                       ({"training_payload": ["box", "log"], "training_payload_share_unit": "rows"}, "share_unit must be one of")):
        with pytest.raises(DecplmError, match=match):
            small_config(**bad)
    config = small_config(training_payload=["box", "log"], world_count=3, runner=replace(small_config().runner, max_iterations=1))
    assert PLMTrainingConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    env = make_env(config, tmp_path, bank_cache)
    assert isinstance(env, MixedPLMTrainingEnv) and env.names == ("box", "log") and env.world_counts == (2, 1)
    box, log = (part.plm_env for part in env.parts)
    assert box.bank.pl_T_cf.shape[:2] == (config.contact_set_count, 2) and not np.any(box.payload_roll_axis)
    assert log.bank.pl_T_cf.shape[:2] == (1, 2) and np.any(log.payload_roll_axis)
    assert (box.config.seed, log.config.seed) == (config.seed, config.seed + 1)
    assert "log" in (tmp_path / "training_scene_2r_1.usda").read_text().lower()
    observations = env.reset()
    assert observations["policy"].shape == (3, 2, ACTOR_OBSERVATION_SIZE)
    # The pooled measures against each part's, weighed by hand.
    for part in env.parts:
        for name, value in {"pinch_sum": 1.5, "pinch_count": 2.0, "lift_sum": 0.0, "lift_count": 0.0}.items():
            part._tallies[name].fill_(value)
    env.parts[1]._tallies["pinch_sum"].fill_(0.0)
    env.parts[1]._tallies["pinch_count"].fill_(6.0)
    metrics = env.success_metrics()
    assert metrics["pinch_contact_share"] == pytest.approx(1.5 / 8.0) and metrics["pinch_contact_count"] == 8.0
    assert metrics["box/pinch_contact_share"] == 0.75 and metrics["log/pinch_contact_share"] == 0.0
    assert math.isnan(metrics["lift_success_share"]) and metrics["lift_success_count"] == 0.0
    runner = train_plm(env, config, tmp_path)
    assert runner.iteration == 1
    from decplm.train.curves import read_scalars

    logged = read_scalars(tmp_path)
    assert {"curriculum/phase1/box/pinch_contact_count", "curriculum/phase1/log/pinch_contact_count", "curriculum/phase1/pinch_contact_count"} <= set(logged)
    # Team sizes together: one row per robot under the pooled critic, warm-started from the 2-robot run's actor.
    with pytest.raises(DecplmError, match="needs the team-size-agnostic critic"):
        small_config(training_payload=["box:2", "box:3"])
    runner_config = replace(config.runner, model=replace(config.runner.model, critic_kind="pooled"))
    with pytest.raises(DecplmError, match="is MAPPO's critic"):
        small_config(baseline="ippo", runner=runner_config)
    teams = small_config(training_payload=["box:2", "box:3"], world_count=2, runner=runner_config)
    assert teams.training_groups() == (("box", 2), ("box", 3))
    team_env = make_env(teams, tmp_path / "teams", bank_cache)
    assert team_env.names == ("box2", "box3") and team_env.world_count == 1 * 2 + 1 * 3 and team_env.agent_count == 1
    assert [part.team_size for part in team_env.parts] == [2, 3]
    # Each team size trains on the bank a run of that size alone would (the run's seed, not the part's seed + 1).
    from decplm.sim import contact_bank
    from decplm.sim.plm_env import PLMEnvConfig
    from decplm.train.plm_task import training_bank_arguments

    alone = training_bank_arguments(replace(teams, training_payload="box", training_payload_shares=None, robot_count=3), PLMEnvConfig())
    assert alone["seed"] == teams.seed
    name = contact_bank.bank_file_name(alone["payload"], 3, alone["set_count"], alone["seed"], "sim", alone["force_closure"], alone["max_pad_force"])
    with np.load(bank_cache / name) as data:
        np.testing.assert_array_equal(data["pl_T_cf"], team_env.parts[1].env.plm_env.bank.pl_T_cf)
    critic = team_env.reset()["critic"]
    present = critic[:, 0, -9:]
    assert present.sum(-1).tolist() == [1.0, 1.0, 2.0, 2.0, 2.0]  # each row's other robots, of 9 slots
    team_runner = train_plm(team_env, teams, tmp_path / "teams", init=tmp_path / "checkpoints" / "last.pt")
    assert team_runner.iteration == 1
    trained = load_checkpoint(tmp_path / "teams" / "checkpoints" / "last.pt")
    assert trained["agent_count"] == 1 and trained["warm_start"]["source"] == str(tmp_path / "checkpoints" / "last.pt")
    started = load_checkpoint(tmp_path / "checkpoints" / "last.pt")["model"]
    assert not torch.equal(trained["model"]["actor.log_std"], torch.zeros(9)) and set(started) & set(trained["model"])
    actor = load_plm_actor(tmp_path / "teams" / "checkpoints" / "last.pt", env.observation_layout.groups["policy"], env.action_size)
    assert actor(torch.zeros(4, 2, ACTOR_OBSERVATION_SIZE)).shape == (4, 2, 9)  # the actor runs any team
    # Both runs' episodes resume, through the payloads' parts and the pooled critic's rows (observed again).
    for run, run_env, run_config, run_dir in ((runner, env, config, tmp_path), (team_runner, team_env, teams, tmp_path / "teams")):
        resumed = PLMRunner(run_env, run_config, run_dir)
        resumed.load(run_dir / "checkpoints" / "last.pt")
        assert resumed._applied is not None and torch.equal(resumed.episode_length, run.episode_length)
        for group in ("policy", "critic"):
            assert torch.equal(resumed.observations[group], run.observations[group]), group


@pytest.mark.parametrize("payloads", [["box", "log"], ["box:2", "box:3"], ["box"]])
def test_overlapped_payload_steps_give_the_same_steps_as_one_part_after_the_other(tmp_path, bank_cache, payloads):
    """``overlap_payload_steps``: every part's torch side, then every simulation, then every part's torch side after
    it; from the third step the simulations replay as one recorded graph (on CUDA a branch a part), recorded again
    after a phase switch has each part record its own anew. The steps are those of one part after the other, bit for
    bit (observations, rewards, ends, the success tallies), and the call order is the overlapped one. Two payloads,
    two team sizes under the pooled critic (its parts one robot a row), and one payload in two parts
    (``payload_parts``)."""
    runner = small_config().runner
    if payloads[-1] == "box:3":
        runner = replace(runner, model=replace(runner.model, critic_kind="pooled"))
    config = small_config(training_payload=payloads, world_count=3, runner=runner, payload_parts=2 if payloads == ["box"] else 1)
    envs = [make_env(replace(config, overlap_payload_steps=overlap), tmp_path / str(overlap), bank_cache) for overlap in (False, True)]
    assert [env.overlap_steps for env in envs] == [False, True]
    world_count, agent_count = envs[0].world_count, envs[0].agent_count
    calls = []
    for index, part in enumerate(envs[1].parts):
        for name in ("begin_step", "simulate", "end_step"):
            method = getattr(part, name)
            setattr(part, name, lambda *args, _method=method, _call=(name, index): (calls.append(_call), _method(*args))[1])
    for env in envs:
        env.set_phase(3)
        env.reset()
    rng = np.random.default_rng(0)
    joint = []  # the joint graph each step ran after
    for step in range(12):
        if step == 6:  # new reward tables and episode length: every part records its step anew, then the joint graph
            for env in envs:
                env.set_phase(2)
        actions = torch.as_tensor(rng.uniform(-1.0, 1.0, (world_count, agent_count, envs[0].action_size)), dtype=torch.float32)
        (obs_a, reward_a, term_a, trunc_a, _), (obs_b, reward_b, term_b, trunc_b, _) = (env.step(actions) for env in envs)
        for group in obs_a:
            torch.testing.assert_close(obs_b[group], obs_a[group], rtol=0, atol=0, msg=f"{group} at step {step}")
        torch.testing.assert_close(reward_b, reward_a, rtol=0, atol=0)
        assert torch.equal(term_b, term_a) and torch.equal(trunc_b, trunc_a)
        joint.append(envs[1]._joint_graph)
    assert envs[1].success_metrics() == pytest.approx(envs[0].success_metrics(), nan_ok=True)
    assert calls[:6] == [("begin_step", 0), ("begin_step", 1), ("simulate", 0), ("simulate", 1), ("end_step", 0), ("end_step", 1)]
    # Eager, then each part's own graph (the joint one recorded beside them), then the joint one replayed; after the
    # switch the parts record theirs again and a new joint graph replays from the step after.
    assert joint[0] is None and joint[1] is not None and len({id(graph) for graph in joint[1:6]}) == 1
    assert joint[6] is not None and joint[6] is not joint[5] and len({id(graph) for graph in joint[6:]}) == 1
    assert [name for name, _ in calls].count("simulate") == 3 * len(envs[1].parts)  # the parts' own steps: 3 each


def test_a_joint_graph_that_cannot_be_recorded_leaves_the_parts_stepping_their_own(tmp_path, bank_cache):
    """Should the parts' steps fail to record as one graph, that is warned of once and each part goes on with its
    own graph: the same steps as without the overlap."""
    config = small_config(training_payload=["box", "log"], world_count=2)
    envs = [make_env(replace(config, overlap_payload_steps=overlap), tmp_path / str(overlap), bank_cache) for overlap in (False, True)]

    def unrecordable():
        raise RuntimeError("a host read inside the step")

    envs[1]._sims[1].step_uncaptured = unrecordable
    for env in envs:
        env.set_phase(3)
        env.reset()
    actions = torch.full((envs[0].world_count, envs[0].agent_count, envs[0].action_size), 0.3)

    def steps():  # each step's policy observations and rewards, both envs (copies: the env's tensors are views)
        return [[(obs["policy"].clone(), reward.clone()) for obs, reward, *_ in (env.step(actions) for env in envs)] for _ in range(5)]

    with pytest.warns(RuntimeWarning, match="could not be recorded as one graph .*a host read inside the step") as warned:
        stepped = steps()
    for (obs_a, reward_a), (obs_b, reward_b) in stepped:
        torch.testing.assert_close(obs_b, obs_a, rtol=0, atol=0)
        torch.testing.assert_close(reward_b, reward_a, rtol=0, atol=0)
    assert len([w for w in warned if "one graph" in str(w.message)]) == 1
    assert envs[1]._joint_failed and envs[1]._joint_graph is None and all(sim.graph is not None for sim in envs[1]._sims)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="the joint graph's branches are CUDA's (DECPLM_TEST_DEVICES=cuda shows the GPU)")
def test_overlapped_steps_on_cuda_are_read_after_every_part_has_simulated(tmp_path, bank_cache):
    """On a GPU, the parts' simulations as branches of one graph: from the same state the overlapped steps equal one
    part after the other but for the solver's atomics (1e-4 here). A read before a branch had finished would see the
    step before's values: its bodies centimetres off, its rewards whole terms off."""
    from decplm.train.plm_task import make_plm_training_env

    config = small_config(training_payload=["box", "log"], world_count=64, payload_parts=2)
    envs = [make_plm_training_env(replace(config, overlap_payload_steps=overlap), "cuda", tmp_path / str(overlap), bank_cache_dir=bank_cache)
            for overlap in (False, True)]
    for env in envs:
        env.set_phase(3)
        env.reset()
    generator = torch.Generator(device="cuda").manual_seed(0)
    for step in range(5):  # the first eager, the second each part's graph (the joint one recorded), then the joint one
        actions = torch.rand((64, 2, envs[0].action_size), device="cuda", generator=generator) * 2 - 1
        (obs_a, reward_a, *_), (obs_b, reward_b, *_) = (env.step(actions) for env in envs)
        torch.testing.assert_close(obs_b["policy"], obs_a["policy"], atol=1e-4, rtol=0, msg=f"step {step}")
        torch.testing.assert_close(reward_b, reward_a, atol=1e-4, rtol=0, msg=f"step {step}")


def test_a_payload_in_parts_is_one_group_with_its_worlds_split_and_its_own_seeds(tmp_path, bank_cache):
    """``payload_parts``: each payload's worlds as that many environments (5 = 3 + 2 worlds, 3 = 2 + 1), seeds
    counting on over all parts, one contact-set bank; the logs name the payloads, their parts pooled."""
    config = small_config(training_payload=["box", "log"], world_count=8, payload_parts=2)
    env = make_env(config, tmp_path, bank_cache)
    assert env.names == ("box", "box", "log", "log") and env.world_counts == (2, 2, 2, 2)
    assert [part.plm_env.config.seed for part in env.parts] == [config.seed + k for k in range(4)]
    np.testing.assert_array_equal(env.parts[0].plm_env.bank.pl_T_cf, env.parts[1].plm_env.bank.pl_T_cf)
    assert sorted(path.name for path in tmp_path.glob("training_scene_*")) == [f"training_scene_2r_{k}.usda" for k in range(4)]
    for part, (done, count) in zip(env.parts, ((1.0, 2.0), (0.0, 2.0), (2.0, 2.0), (0.0, 1.0))):
        for name, value in {"pinch_sum": done, "pinch_count": count, "lift_sum": 0.0, "lift_count": 0.0}.items():
            part._tallies[name].fill_(value)
    metrics = env.success_metrics()
    assert metrics["box/pinch_contact_share"] == pytest.approx(0.25) and metrics["box/pinch_contact_count"] == 4.0
    assert metrics["log/pinch_contact_share"] == pytest.approx(2 / 3) and metrics["pinch_contact_count"] == 7.0
    assert "box.1/pinch_contact_share" not in metrics
    assert make_env(small_config(world_count=5, payload_parts=2), tmp_path / "one", bank_cache).world_counts == (3, 2)
    for bad, match in (({"payload_parts": 0}, "payload_parts must be a whole number"),
                       ({"training_payload": ["box", "log"], "world_count": 3, "payload_parts": 2}, "at least one world a part"),
                       ({"training_payload": ["box", "log"], "training_payload_shares": [1000, 1], "world_count": 4, "payload_parts": 2},
                        r"the shares give \{'box': 3, 'log': 1\}: every payload needs at least 2 worlds")):
        with pytest.raises(DecplmError, match=match):
            small_config(**bad)


def test_success_is_pooled_over_processes_by_count_for_every_measure(monkeypatch):
    """Over processes (a multi-GPU run) each measure is count-weighted like over a mixed run's parts: the shares, and
    the lift's raised and commanded heights, which stand on the lift checks' count."""
    import torch

    from decplm.train import plm

    mine = {"pinch_contact_share": 0.5, "pinch_contact_count": 4.0, "lift_success_share": math.nan, "lift_success_count": 0.0,
            "lift_raised_height": math.nan, "lift_commanded_height": math.nan}
    other = {"pinch_contact_share": 1.0, "pinch_contact_count": 12.0, "lift_success_share": 0.25, "lift_success_count": 8.0,
             "lift_raised_height": 0.1, "lift_commanded_height": 0.2}
    names, counts = list(plm.success_weights(mine)), sorted(set(plm.success_weights(mine).values()))
    weighed = lambda m: [m[n] * m[plm.SUCCESS_WEIGHTS[n]] if m[plm.SUCCESS_WEIGHTS[n]] > 0 else 0.0 for n in names] + [m[c] for c in counts]
    monkeypatch.setattr(plm, "all_reduce_sum_", lambda values: values + torch.tensor(weighed(other), dtype=torch.float64))
    pooled = plm._success_over_processes(mine, torch.device("cpu"))
    expected = plm.pool_success_metrics([mine, other])
    assert pooled == pytest.approx(expected)
    assert pooled["pinch_contact_share"] == pytest.approx((0.5 * 4 + 1.0 * 12) / 16) and pooled["pinch_contact_count"] == 16.0
    assert pooled["lift_raised_height"] == pytest.approx(0.1) and pooled["lift_success_count"] == 8.0


def test_the_mask_ramp_switches_the_env_without_resetting_it_between_tenths(trained_runs, tmp_path):
    """The ramp's steps (its end included) change the masked share in place; entering the last stage resets."""
    runner, _, _ = trained_runs["mappo-const+,cf_init"]
    annealing = AnnealingConfig(rates=(5.0, 0.0), stage_iterations=1, mask_ramp_iterations=2)
    ramp = PLMRunner(runner.env, small_config(variant=Variant.parse("const+,cf_init"), annealing=annealing), tmp_path / "ramp")
    resets = []
    ramp.reset_env = lambda: resets.append(ramp.curriculum.stage_iterations)
    seen = []
    before = runner.env.plm_env.config.observation
    try:
        for iteration in range(1, 5):
            ramp.apply_curriculum()
            observation = runner.env.plm_env.config.observation
            seen.append((observation.contact_frame_update_rate, observation.cf_init, observation.cf_init_world_share))
            advance_curriculum(ramp.curriculum, {}, ramp.plm_config, iteration)
    finally:
        runner.env.plm_env.set_observation(before)  # the fixture's env is shared
    assert seen == [(5.0, False, 1.0), (5.0, True, 0.1), (5.0, True, 0.6), (0.0, True, 1.0)]
    assert len(resets) == 2  # the run's start and the last stage's start
