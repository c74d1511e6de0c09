"""``configs/high_level/paper.json``, the paper's recipe: it loads the way ``DECPLM_PLM_CONFIG`` loads it, and each
field it sets holds the paper's value (quoted beside the check), so changing the file to decplm's own values fails
here. What the paper leaves open is ``configs/high_level/train.json``'s (the shipped team's recipe) where that file
sets it, else decplm's default, so the A/B of the two files differs only where decplm departs from the paper
(docs/training.md, "The paper's recipe and ours")."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from decplm.kernels.observations import ObservationConfig
from decplm.kernels.rewards import RewardConfig
from decplm.overrides import apply_overrides
from decplm.sim.plm_env import PHASE_EPISODE_LENGTH, PLMEnvConfig
from decplm.train.distributed import DistributedContext
from decplm.train.plm import PLMTrainingConfig
from decplm.train.plm_task import start_plm_run

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "high_level" / "paper.json"

SHARED_WITH_TRAIN_JSON = {
    "curriculum.min_phase_iterations", "curriculum.max_phase_iterations",
    "runner.save_interval", "runner.model.init_noise_std", "env.rewards.payload_acceleration.weight",
}
"""Fields the paper gives no value for that train.json sets: the paper's file takes train.json's values."""
CHECKED = SHARED_WITH_TRAIN_JSON | {
    "contact_set_max_pad_force",
    "curriculum.lift_mass_warmup", "curriculum.phase3_init_noise_std", "curriculum.phase3_max_noise_std",
    "annealing.rates",
    "runner.model.actor_hidden_sizes", "runner.model.max_noise_std", "runner.model.critic_per_agent",
    "env.critic_payload_state", "env.arm_reference_ik", "env.arm_squeeze_reference", "env.arm_lift_reference",
    "env.timeline.lift_rate", "env.timeline.target_lead_distance", "env.timeline.target_lead_yaw", "env.timeline.t_sync_clip",
    "env.rewards.pad_force.weight", "env.rewards.pad_force_excess.weight", "env.rewards.termination_remaining_rate",
    "env.rewards.leg_motion.start_time", "env.rewards.leg_motion.end_time", "env.rewards.leg_motion.phases",
    "env.rewards.constellation.contact_point_count", "env.rewards.constellation.contact_span",
    "env.rewards.constellation.base_cube_edge",
    "env.randomization.payload_mass_range", "env.randomization.pinch_payload_mass",
}
"""Every field the file sets, each checked below against the paper or train.json."""


def leaves_with_values(data: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        out.update(leaves_with_values(value, f"{name}.") if isinstance(value, dict) else {name: value})
    return out


@pytest.fixture(scope="module")
def paper(tmp_path_factory) -> tuple[PLMTrainingConfig, PLMEnvConfig]:
    """The training config ``DECPLM_PLM_CONFIG=configs/high_level/paper.json decplm train plm --variant const+,cf+``
    settles on (the CLI's own loader), and the environment config its training env is built with."""
    mp = pytest.MonkeyPatch()
    mp.setenv("DECPLM_PLM_CONFIG", str(PAPER))
    try:
        run = start_plm_run(
            device="cpu", variant="const+,cf+", robot_count=2, baseline="mappo", seed=0, phase=None, low_level=None,
            worlds=2048, iterations=None, resume=None, init=None, init_noise="checkpoint",
            out=str(tmp_path_factory.mktemp("paper") / "run"), context=DistributedContext(),
        )
    finally:
        mp.undo()
    # As make_plm_training_env builds it (without building the environment itself).
    env = apply_overrides(PLMEnvConfig(rewards=RewardConfig(use_constellation=run.config.variant.constellation)), run.config.env, "env")
    return run.config, env


def test_the_paper_file_sets_only_fields_checked_against_the_paper():
    assert set(leaves_with_values(json.loads(PAPER.read_text()))) == CHECKED


def test_the_paper_file_holds_the_paper_s_training_recipe(paper):
    config, env = paper
    # "contact frames randomly sampled on its surface subject to force-closure feasibility": no holding-force cap.
    assert config.contact_set_max_pad_force is None
    # Phase 2: "The box mass is randomized from 0.1 to 2 kg" (no heavier warm-up); phase 3 trains under the same
    # exploration settings as the phases before it.
    assert config.curriculum.lift_mass_warmup is None
    assert config.curriculum.phase3_init_noise_std is None and config.curriculum.phase3_max_noise_std is None
    # "begin with full 50 Hz updates and progressively anneal the update rate (25 Hz -> 5 Hz -> 0.25 Hz -> 0 Hz)".
    assert config.annealing.rates == (50.0, 25.0, 5.0, 0.25, 0.0)
    # "The policy pi_h is implemented as a 2-layer 128x128 MLP"; "each robot maintains its own critic network"; RSL-RL's
    # Gaussian policy has no ceiling on its noise.
    assert config.runner.model.actor_hidden_sizes == (128, 128)
    assert config.runner.model.critic_per_agent
    assert config.runner.model.max_noise_std is None
    # "each robot maintains its own critic network that observes both local inputs available to the actor and the
    # local inputs of all other robots": no payload state.
    assert env.critic_payload_state is False
    # The policy "produces arm joint targets": no arm reference that reaches, squeezes or lifts by itself.
    assert not env.arm_reference_ik and env.arm_squeeze_reference == 0.0 and env.arm_lift_reference == 0.0
    # P_rigid: "the positions that the points in P_base should be given the current payload target command": the
    # target pose follows the command (the height steps to h, no ramp) with no leash; t_sync in [0, 5].
    assert env.timeline.lift_rate == 0.0
    assert math.isinf(env.timeline.target_lead_distance) and math.isinf(env.timeline.target_lead_yaw)
    assert env.timeline.t_sync_clip == 5.0
    # No pad-force reward, no termination penalty growing with the time left (a fixed one, as Isaac Lab's is_terminated).
    assert [env.rewards.pad_force.weight_in_phase(p) for p in (1, 2, 3)] == [0.0, 0.0, 0.0]
    assert [env.rewards.pad_force_excess.weight_in_phase(p) for p in (1, 2, 3)] == [0.0, 0.0, 0.0]
    assert env.rewards.termination_remaining_rate == 0.0
    # "leg motion penalties during contact formation (seconds 0-4)", phase 1 "leg movement is heavily penalized",
    # phase 3 "leg movement penalties are removed".
    leg = env.rewards.leg_motion
    assert (leg.start_time, leg.end_time) == (0.0, 4.0)
    assert leg.weight_in_phase(1) > leg.weight_in_phase(2) > 0.0 == leg.weight_in_phase(3)
    # "five colinear points spanning 50cm", "adjacent corners of a cube of size (10 x 10 x 10) cm".
    geometry = env.rewards.constellation
    assert (geometry.contact_point_count, geometry.contact_span, geometry.base_cube_edge) == (5, 0.5, 0.1)
    # "payload mass (0.1-2 kg)"; phase 1 "the box mass is set to a very large value (100 kg)".
    assert env.randomization.payload_mass_range == (0.1, 2.0)
    assert env.randomization.for_phase(1).payload_mass_range == (100.0, 100.0)


def test_the_paper_s_values_that_are_no_field_of_the_file_hold_by_default(paper):
    config, env = paper
    # "2048 parallel environments" (the CLI's default on a GPU; the A/B gives --worlds to both runs); trained with 2 robots.
    assert PLMTrainingConfig().world_count == 2048 and config.robot_count == 2
    # "we limit the episode length to 7 seconds" (phase 1), "extended to 14 seconds" (phases 2 and 3).
    assert PHASE_EPISODE_LENGTH == {1: 7.0, 2: 14.0, 3: 14.0}
    # cf_init: "pose information is only given for the first 2 s" (the training config owns env.observation).
    assert ObservationConfig().cf_init_visible_time == 2.0
    # Both run at 50 Hz with 4 substeps of physics (SPEC 3).
    assert env.control_dt == pytest.approx(0.02) and env.substeps == 4


def test_what_the_paper_leaves_open_is_the_shipped_team_s_recipe(paper):
    """The A/B holds equal what the paper gives no value for (phase lengths, exploration noise, a reward weight)."""
    paper_file = leaves_with_values(json.loads(PAPER.read_text()))
    ours = leaves_with_values(json.loads((ROOT / "configs" / "high_level" / "train.json").read_text()))
    assert {name: paper_file[name] for name in SHARED_WITH_TRAIN_JSON} == {name: ours[name] for name in SHARED_WITH_TRAIN_JSON}


def test_the_paper_file_departs_from_the_shipped_team_s_recipe_where_decplm_adds_to_the_paper(paper):
    """The two files the A/B trains differ where the shipped team's recipe adds to the paper's."""
    config, env = paper
    ours = json.loads((ROOT / "configs" / "high_level" / "train.json").read_text())
    assert ours["runner"]["model"]["max_noise_std"] is not None and config.runner.model.max_noise_std is None
    assert ours["env"]["arm_reference_ik"] and not env.arm_reference_ik
    assert ours["env"]["arm_squeeze_reference"] > 0.0 == env.arm_squeeze_reference
    default = PLMTrainingConfig()
    assert default.contact_set_max_pad_force is not None and default.runner.model.max_noise_std is not None
    default_env = PLMEnvConfig()
    assert default_env.critic_payload_state and default_env.timeline.lift_rate > 0.0
    assert default_env.rewards.termination_remaining_rate > 0.0


def test_the_merged_paper_config_survives_the_run_directory_s_json(paper):
    """A resumed run reads plm_config.json back (its infinite leash written as JSON's Infinity)."""
    config, _ = paper
    assert PLMTrainingConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config


def test_the_paper_s_training_env_builds_and_steps(paper, tmp_path):
    """The paper's env on 2 worlds: its critic group has no payload state and a few zero-action steps stay finite
    (the target's infinite leash and unramped height included)."""
    import dataclasses

    import torch

    from decplm.train.plm_task import make_plm_training_env

    config, _ = paper
    small = dataclasses.replace(config, world_count=2, contact_set_count=2)
    env = make_plm_training_env(small, "cpu", tmp_path, bank_cache_dir=tmp_path / "banks")
    assert env.observation_layout.size("critic") == 2 * env.observation_layout.size("policy")
    env.reset()
    for _ in range(3):
        observations, reward, *_ = env.step(torch.zeros(2, 2, env.action_size))
    assert torch.isfinite(reward).all() and torch.isfinite(observations["critic"]).all()


def test_the_command_line_s_team_size_and_phase_stand_under_the_paper_file(tmp_path, monkeypatch):
    """The file sets no field the command line sets (``--robots``, ``--phase``, ``--seed``, ``--worlds``), so
    ``decPLM_3r`` (``--robots 3``) or one phase alone trains under the paper's recipe too."""
    monkeypatch.setenv("DECPLM_PLM_CONFIG", str(PAPER))
    run = start_plm_run(
        device="cpu", variant="const+,cf_init", robot_count=3, baseline="mappo", seed=4, phase=2, low_level=None,
        worlds=8, iterations=None, resume=None, init=None, init_noise="checkpoint", out=str(tmp_path / "run"),
        context=DistributedContext(),
    )
    config = run.config
    assert (config.robot_count, config.seed, config.world_count) == (3, 4, 8)
    assert (config.curriculum.start_phase, config.curriculum.auto_advance) == (2, False)
    assert config.variant.cf_init and config.contact_set_max_pad_force is None
