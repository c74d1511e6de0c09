"""The PLM evaluation protocol on the CPU: a tiny run gives well-formed SPEC 7 JSON, a payload USD written with
plain pxr is evaluated, robot-robot contacts are seen, the ONNX decentralized runner matches the batched Warp
policy, and bad input fails with a clear message."""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from importlib.metadata import version

import numpy as np
import pytest
import torch

from decplm import __version__ as decplm_version
from decplm.errors import CheckpointMismatchError, DecplmError, UsdFormatError
from decplm.kernels.observations import ACTOR_OBSERVATION_SIZE, actor_observation_layout, critic_observation_layout
from decplm.sim.evaluation import (
    REFERENCE_SQUEEZE,
    EvaluationConfig,
    MLPPolicy,
    ReferencePolicy,
    WorldBlock,
    check_actor_layout,
    evaluate_plm,
    evaluate_plm_together,
    make_evaluation_env,
    report,
    resolve_scene,
)
from decplm.usd.scene import SceneConfig, read_scene, write_scene_usd

SPEC_KEYS = {
    "lin_vel_error": float, "ang_vel_error": float, "height_error": float, "drop_rate": float, "fall_rate": float,
    "normal_force_per_robot": list, "episodes": int, "robots": int, "payload": str, "mass": float, "policy": str,
    "seed": int, "device": str, "commit": str,
}


def untrained_checkpoint(robot_count: int = 2, seed: int = 0) -> dict:
    """A checkpoint dict of an untrained PLM actor (normalizer on, non-trivial statistics)."""
    from decplm.train.models import ActorCritic, ModelConfig

    torch.manual_seed(seed)
    layout = {
        "policy": [[f.name, f.size] for f in actor_observation_layout()],
        "critic": [[f.name, f.size] for f in critic_observation_layout(robot_count)],
    }
    config = ModelConfig(actor_hidden_sizes=(32, 32), critic_hidden_sizes=(8,), normalize_observations=True)
    model = ActorCritic(ACTOR_OBSERVATION_SIZE, sum(s for _, s in layout["critic"]), 9, robot_count, config)
    model.update_normalizers(torch.randn(256, ACTOR_OBSERVATION_SIZE) * 0.5, torch.randn(256, sum(s for _, s in layout["critic"])))
    with torch.no_grad():
        model.actor.mean_net[-1].weight.mul_(0.2)  # gentle actions: the robots should stay up for a short run
    return {
        "format_version": 1, "git_commit": "test", "iteration": 0, "global_step": 0,
        "config": {"model": {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()}},
        "observation_layout": layout, "action_size": 9, "agent_count": robot_count, "model": model.state_dict(),
    }


@pytest.fixture(scope="module")
def box_scene(tmp_path_factory):
    return write_scene_usd(tmp_path_factory.mktemp("eval") / "box2.usda", SceneConfig(payload="box", robot_count=2))


def short(payload, **overrides) -> EvaluationConfig:
    return EvaluationConfig(**{"payload": str(payload), "robot_count": None, "episodes": 2, "world_count": 2, "device": "cpu",
                               "episode_length": 1.0, **overrides})


def test_tiny_evaluation_gives_well_formed_json(box_scene):
    steps = []
    result = evaluate_plm(short(box_scene, episodes=3), MLPPolicy.from_checkpoint(untrained_checkpoint(), "untrained"), progress=steps.append)
    data = json.loads(json.dumps(report(result, "abc123")))
    for key, kind in SPEC_KEYS.items():
        assert isinstance(data[key], kind), (key, data[key])
    assert data["episodes"] == 3 and data["robots"] == 2 and data["payload"] == "box2.usda" and data["policy"] == "untrained"
    assert data["mass"] == pytest.approx(2.0) and len(data["normal_force_per_robot"]) == 2
    assert data["contact_heights"] == pytest.approx([0.35, 0.35], abs=1e-3)  # each pad above the ground: the box's mid-height
    assert data["commit"] == "abc123" and data["software"]["decplm"] == decplm_version
    assert data["software"]["newton"] == version("newton") and data["software"]["torch"] == version("torch")
    assert 0.0 <= data["drop_rate"] <= 100.0 and 0.0 <= data["fall_rate"] <= 100.0
    # 3 episodes in 2 worlds: two rounds of 50 steps, the second with one episode kept.
    assert sum(steps) == 100 and result.traces.episode_count == 3
    assert result.traces.alive[:, :10].all()  # nothing ends in the first 0.2 s
    # The protocol's commands: h in [0.1, 0.3] from 3 s, never zero (here only the pinch phase ran).
    assert np.all(result.traces.command == 0.0)


def test_configurations_evaluated_together_are_each_their_own(box_scene):
    """``evaluate_plm_together``: one env, a block of worlds a configuration; the first block is the evaluation of
    that configuration alone (the worlds do not interact and every draw is keyed by world: the same episodes, to
    float rounding), the others carry their own mass or robot loss."""
    policy = MLPPolicy.from_checkpoint(untrained_checkpoint(), "untrained")
    config = short(box_scene, episodes=3)  # 2 worlds a block: two rounds, the second keeping one episode a block
    alone = evaluate_plm(config, policy)
    steps = []
    blocks = [WorldBlock(), WorldBlock(mass=12.0), WorldBlock(robot_loss_time=0.4)]
    together = evaluate_plm_together(config, blocks, policy, progress=steps.append)
    env = together[0].env
    assert env.world_count == 6 and all(r.env is env for r in together) and sum(steps) == 100
    payload = env.model.body_mass.numpy()[env.scene.payload_body]
    np.testing.assert_allclose(payload, [2.0, 2.0, 12.0, 12.0, 2.0, 2.0], rtol=1e-6)  # the last round's, block by block
    np.testing.assert_allclose(env.robot_loss_times.numpy(), [-1.0] * 4 + [0.4] * 2)
    assert [r.summary["mass"] for r in together] == [pytest.approx(2.0), 12.0, pytest.approx(2.0)]
    assert [r.summary["episodes"] for r in together] == [3, 3, 3] and together[0].summary["world_count"] == 2
    assert ["robot_loss" in r.summary for r in together] == [False, False, True]
    loss = together[2].summary["robot_loss"]
    assert loss["time"] == 0.4 and loss["lost_episodes"] == 3 and min(loss["lost_robot"]) >= 0  # every episode lost one
    np.testing.assert_array_equal(together[0].traces.command, alone.traces.command)
    np.testing.assert_array_equal(together[0].traces.alive, alone.traces.alive)
    np.testing.assert_allclose(together[0].traces.payload_position, alone.traces.payload_position, atol=1e-5)
    np.testing.assert_allclose(together[0].traces.payload_linear_velocity, alone.traces.payload_linear_velocity, atol=1e-4)
    np.testing.assert_allclose(together[0].traces.normal_force, alone.traces.normal_force, atol=0.05)  # N, of ~50
    lost = np.array(loss["lost_robot"])  # the lost robot's pad lets go; the other keeps pressing
    after = together[2].traces.time > 0.5
    pads = together[2].traces.normal_force[:, after]
    assert np.all(pads[np.arange(3), :, lost] < 1.0) and np.all(pads[np.arange(3), :, 1 - lost].max(axis=1) > 5.0)
    # the payload's own mass named as a number is the same configuration: one block of worlds, one result for both
    same = evaluate_plm_together(replace(config, episodes=1), [WorldBlock(), WorldBlock(2.0)], policy)
    assert same[0].env.world_count == 1 and same[0].summary == same[1].summary and same[0].summary is not same[1].summary
    with pytest.raises(DecplmError, match="positive number of kilograms"):
        evaluate_plm_together(config, [WorldBlock(2.0), WorldBlock(float("nan"))], policy)
    with pytest.raises(DecplmError, match="robot loss time"):
        evaluate_plm_together(config, [WorldBlock(robot_loss_time=1.5)], policy)
    with pytest.raises(DecplmError, match="at least one configuration"):
        evaluate_plm_together(config, [], policy)


def test_payload_usd_written_with_plain_pxr_is_evaluated(tmp_path):
    from pxr import Gf, Usd, UsdGeom, UsdPhysics

    path = tmp_path / "crate.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    body = UsdGeom.Xform.Define(stage, "/Crate")
    UsdPhysics.RigidBodyAPI.Apply(body.GetPrim())
    UsdPhysics.MassAPI.Apply(body.GetPrim()).CreateMassAttr(3.0)
    cube = UsdGeom.Cube.Define(stage, "/Crate/shell")
    cube.CreateSizeAttr(1.0)
    cube.AddScaleOp().Set(Gf.Vec3f(0.6, 0.45, 0.6))
    UsdPhysics.CollisionAPI.Apply(cube.GetPrim())
    stage.SetDefaultPrim(body.GetPrim())
    stage.GetRootLayer().Save()

    config = EvaluationConfig(payload=str(path), robot_count=2, episodes=1, world_count=1, device="cpu", episode_length=0.4)
    result = evaluate_plm(config, MLPPolicy.from_checkpoint(untrained_checkpoint(), "untrained"), work_dir=tmp_path)
    assert result.summary["payload"] == "crate.usda" and result.summary["mass"] == pytest.approx(3.0)
    assert result.summary["episodes"] == 1 and result.summary["robots"] == 2
    # The crate rests where the authored scene put it: its root at half its height (0.3 m) above the ground.
    np.testing.assert_allclose(result.traces.payload_position[0, 0, 2], 0.3, atol=0.01)


def test_the_reference_policy_runs_the_ik_reference_with_zero_actions(box_scene):
    """``--policy reference``: the command line's context turns the IK reference on with phase 2's squeeze, the
    policy writes zero actions, so the arm targets are the IK solution's; without the reference it refuses."""
    from types import SimpleNamespace

    from decplm.cli import SHIPPED_POLICIES, _evaluation_context, _make_plm_policy

    context = _evaluation_context("reference")
    assert context["arm_reference_ik"] is True and context["arm_squeeze_reference"] == REFERENCE_SQUEEZE
    assert context["low_level_policy"] == str(SHIPPED_POLICIES / "locomotion.pt")  # its base holds walk
    assert isinstance(_make_plm_policy("reference"), ReferencePolicy)
    config = short(box_scene, episodes=1, world_count=1, episode_length=0.4, randomize=False,  # (no action noise)
                   arm_reference_ik=True, arm_squeeze_reference=REFERENCE_SQUEEZE)
    result = evaluate_plm(config, ReferencePolicy())
    env = result.env
    assert result.summary["policy"] == "reference" and env.config.arm_reference_ik
    env.actions.fill_(1.0)
    ReferencePolicy().act(env)
    assert not env.actions.numpy().any()
    env.step()  # (the evaluation's last step reset the world: its targets are the new episode's)
    limits = env.joint_lower.numpy()[..., 12:], env.joint_upper.numpy()[..., 12:]
    np.testing.assert_allclose(env.joint_targets.numpy()[..., 12:], np.clip(env.arm_ik_solution.numpy(), *limits), atol=1e-6)
    with pytest.raises(DecplmError, match="arm_reference_ik"):
        ReferencePolicy().bind(SimpleNamespace(config=SimpleNamespace(arm_reference_ik=False)))


def test_evaluation_counts_robot_robot_collisions_as_failures(box_scene):
    scene = resolve_scene(short(box_scene))
    env = make_evaluation_env(scene, short(box_scene))
    assert env.robot_sensor is not None  # the protocol senses robot-robot contact forces
    env.actions.zero_()
    env.step()
    assert not env.robot_collision.numpy().any()  # standing at their frames, robots are far apart
    q = env.state_0.joint_q.numpy()
    r0, r1 = env.scene.root_q_index[1]
    q[r1 : r1 + 7] = q[r0 : r0 + 7]  # world 1: robot 1 onto robot 0
    q[r1 + 2] += 0.05
    env.state_0.joint_q.assign(q)
    env.step()
    assert env.robot_collision.numpy().tolist() == [0, 1]


def test_evaluation_records_when_robots_first_touch(box_scene):
    """An episode's ``robot_contact_time`` is the step its robots first touched (here world 1's robot 1 is put onto
    robot 0 before the 10th step); NaN in an episode whose robots never did."""

    class Collider:
        name = "collider"

        def bind(self, env):
            self.steps = 0

        def reset(self, env):
            pass

        def act(self, env):
            env.actions.zero_()
            self.steps += 1
            if self.steps == 10:
                q = env.state_0.joint_q.numpy()
                r0, r1 = env.scene.root_q_index[1]
                q[r1 : r1 + 7] = q[r0 : r0 + 7]
                q[r1 + 2] += 0.05
                env.state_0.joint_q.assign(q)

    result = evaluate_plm(short(box_scene, episode_length=0.4, randomize=False), Collider())
    touched = result.traces.robot_contact_time
    assert np.isnan(touched[0]) and touched[1] == pytest.approx(10 * 0.02)
    assert result.traces.robot_contact.tolist() == [[False, False], [True, True]]
    assert result.traces.robot_contact_pair.tolist() == [[-1, -1], [0, 1]]  # which robots met, where any did
    # the least distance between the two robots' legs: the standing pair's (far apart) and the pile's (about none)
    gaps = result.traces.least_robot_gap
    assert gaps[0] > 0.5 and gaps[1] < 0.05
    assert result.summary["least_robot_gap"] == pytest.approx(np.median(gaps))


def test_decentralized_onnx_runner_gives_the_batched_metrics(box_scene, tmp_path):
    from decplm.sim.decentralized import DecentralizedOnnxPolicy
    from decplm.train.checkpoint import actor_critic_from_checkpoint
    from decplm.train.export import export_actor_onnx

    checkpoint = untrained_checkpoint(seed=3)
    onnx_path = export_actor_onnx(actor_critic_from_checkpoint(checkpoint), tmp_path / "actor.onnx")
    config = short(box_scene, episode_length=6.0)  # through lift (3 s) into the move window (5 s)
    batched = evaluate_plm(config, MLPPolicy.from_checkpoint(checkpoint, "batched"))
    decentralized_policy = DecentralizedOnnxPolicy(onnx_path)
    decentralized = evaluate_plm(config, decentralized_policy)
    steps = int(round(6.0 / 0.02))
    assert decentralized_policy.calls == 2 * 2 * steps  # every robot of every world, every step, alone
    # Float32 rounding differs between onnxruntime and the Warp kernels; contact makes it grow, but only a little.
    np.testing.assert_allclose(decentralized.traces.payload_position, batched.traces.payload_position, atol=5e-3)
    for key in ("drop_rate", "fall_rate", "episodes"):
        assert decentralized.summary[key] == batched.summary[key]
    for key in ("lin_vel_error", "ang_vel_error", "height_error"):
        assert np.isfinite(batched.summary[key])
        assert decentralized.summary[key] == pytest.approx(batched.summary[key], rel=0.05, abs=2e-3), key
    np.testing.assert_allclose(decentralized.summary["normal_force_per_robot"], batched.summary["normal_force_per_robot"], rtol=0.05, atol=0.5)


def test_warp_actor_matches_torch_on_the_env_observations(box_scene):
    from decplm.train.checkpoint import actor_critic_from_checkpoint
    from decplm.train.export import DeployedActor

    checkpoint = untrained_checkpoint(seed=5)
    config = short(box_scene)
    env = make_evaluation_env(resolve_scene(config), config)
    policy = MLPPolicy.from_checkpoint(checkpoint)
    policy.bind(env)
    policy.act(env)
    observations = torch.from_numpy(env.observations["policy"].numpy())
    expected = DeployedActor(actor_critic_from_checkpoint(checkpoint))(observations).detach().numpy()
    np.testing.assert_allclose(env.actions.numpy(), expected, atol=1e-4, rtol=1e-4)


def test_a_policy_for_another_observation_layout_is_refused():
    checkpoint = untrained_checkpoint()
    checkpoint["observation_layout"]["policy"][6] = ["contact_frame_pose", 3]
    with pytest.raises(CheckpointMismatchError, match="policy term 6: checkpoint has 'contact_frame_pose' \\(3\\)"):
        check_actor_layout(checkpoint, "other.pt")
    locomotion_like = untrained_checkpoint()
    locomotion_like["action_size"] = 12
    with pytest.raises(CheckpointMismatchError, match="action size: checkpoint has 12"):
        MLPPolicy.from_checkpoint(locomotion_like)


@pytest.mark.parametrize("robots", [0, 1, 11])
def test_team_sizes_outside_2_to_10_are_refused(robots):
    with pytest.raises(DecplmError, match="team size must be between 2 and 10 robots"):
        EvaluationConfig(robot_count=robots)


def test_unreadable_usd_is_refused(tmp_path):
    bad = tmp_path / "broken.usda"
    bad.write_text("#usda 1.0\n( this is not usd\n")
    with pytest.raises(UsdFormatError, match="cannot read .*broken.usda as USD"):
        resolve_scene(EvaluationConfig(payload=str(bad), robot_count=2))
    with pytest.raises(UsdFormatError, match="does not exist"):
        resolve_scene(EvaluationConfig(payload=str(tmp_path / "missing.usda"), robot_count=2))
    with pytest.raises(DecplmError, match="unknown payload 'piano'"):
        resolve_scene(EvaluationConfig(payload="piano", robot_count=2))


def test_scene_with_another_team_size_is_refused(box_scene):
    with pytest.raises(DecplmError, match="has 2 robots, 3 were asked for"):
        resolve_scene(EvaluationConfig(payload=str(box_scene), robot_count=3))
    with pytest.raises(DecplmError, match="brings its own contact frames; a contact height applies to a payload only"):
        resolve_scene(EvaluationConfig(payload=str(box_scene), robot_count=2, contact_height=0.44))


def test_the_contact_height_reaches_the_evaluated_scene(tmp_path):
    scene = resolve_scene(EvaluationConfig(payload="box", robot_count=2, contact_height=0.42), tmp_path)
    description = read_scene(scene.path)
    np.testing.assert_allclose(description.pl_T_cf[:, 2, 3] + description.payload_rest_height, 0.42, atol=1e-6)


def test_cli_bad_input_is_one_line_and_non_zero(tmp_path, box_scene, decplm_cli):
    run_cli = decplm_cli
    from decplm.train.checkpoint import save_checkpoint

    wrong = untrained_checkpoint()
    wrong["observation_layout"]["policy"] = wrong["observation_layout"]["policy"][:-1]
    save_checkpoint(tmp_path / "wrong.pt", wrong)
    result = run_cli("eval", "plm", "--policy", str(tmp_path / "wrong.pt"), "--payload", "box", "--robots", "2", "--json", str(tmp_path / "x.json"))
    assert result.returncode == 2 and result.stderr.strip().count("\n") == 0
    assert "is not a pinch-lift-move policy" in result.stderr and "previous_action" in result.stderr
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    result = run_cli("eval", "plm", "--policy", str(tmp_path / "junk.pt"), "--payload", "box", "--robots", "2", "--json", str(tmp_path / "x.json"))
    assert result.returncode == 2 and "junk.pt is not a readable decplm checkpoint" in result.stderr
    assert result.stderr.strip().count("\n") == 0
    result = run_cli("eval", "plm", "--policy", "scripted", "--payload", str(box_scene), "--robots", "4", "--json", str(tmp_path / "x.json"))
    assert result.returncode == 2 and "has 2 robots, 4 were asked for" in result.stderr
    result = run_cli("eval", "plm", "--policy", "scripted", "--payload", "box", "--robots", "0", "--json", str(tmp_path / "x.json"))
    assert result.returncode == 2 and "--robots" in result.stderr
    assert not (tmp_path / "x.json").exists()


def test_an_evaluation_runs_on_the_solver_settings_it_is_given_and_reports_them(box_scene):
    """``EvaluationConfig.solver`` (``eval plm --solver``) changes the env's solver for an A/B on a trained team; the
    report names the fields that differ from the defaults, and an evaluation on the defaults names none."""
    from decplm.sim.evaluation import ScriptedPolicy, solver_changes

    config = short(box_scene, episodes=2, solver={"impratio": 100.0})
    env = make_evaluation_env(resolve_scene(config), config)
    assert env.config.solver.impratio == 100.0 and solver_changes(env.config.solver) == {"impratio": 100.0}
    result = evaluate_plm(config, ScriptedPolicy(), env=env, scene=resolve_scene(config))
    assert result.summary["solver"] == {"impratio": 100.0} and report(result, "abc")["solver"] == {"impratio": 100.0}
    default = make_evaluation_env(resolve_scene(short(box_scene)), short(box_scene))
    assert solver_changes(default.config.solver) == {}
