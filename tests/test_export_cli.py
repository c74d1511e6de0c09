"""``decplm export``: the high-level actor (and a low-level policy) as ONNX, checked against torch."""

from __future__ import annotations

import json
from dataclasses import asdict
from importlib.metadata import version

import numpy as np
import pytest
import torch

from decplm.train.checkpoint import save_checkpoint
from decplm.train.export import DeployedActor, run_onnx
from decplm.train.models import ActorCritic, ModelConfig


def checkpoint_for(fields: dict, action_size: int, seed: int) -> tuple[dict, ActorCritic]:
    torch.manual_seed(seed)
    layout = {group: [[n, s] for n, s in terms] for group, terms in fields.items()}
    sizes = {group: sum(s for _, s in terms) for group, terms in fields.items()}
    config = ModelConfig(actor_hidden_sizes=(32, 16), critic_hidden_sizes=(8,), normalize_observations=True)
    model = ActorCritic(sizes["policy"], sizes["critic"], action_size, 1, config)
    model.update_normalizers(torch.randn(300, sizes["policy"]) * 2.0 + 1.0, torch.randn(300, sizes["critic"]))
    checkpoint = {
        "format_version": 1, "git_commit": "test", "iteration": 0, "global_step": 0,
        "config": {"model": {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()}},
        "observation_layout": layout, "action_size": action_size, "agent_count": 1, "model": model.state_dict(),
    }
    return checkpoint, model


@pytest.fixture
def run_cli(decplm_cli):
    return decplm_cli


def test_export_writes_checked_onnx_for_both_levels(tmp_path, run_cli):
    from decplm.kernels.observations import actor_observation_layout, critic_observation_layout
    from decplm.sim.locomotion_env import LocomotionEnv

    plm_fields = {"policy": [(f.name, f.size) for f in actor_observation_layout()],
                  "critic": [(f.name, f.size) for f in critic_observation_layout(1)]}
    high, high_model = checkpoint_for(plm_fields, 9, seed=0)
    low, low_model = checkpoint_for(dict(LocomotionEnv.observation_fields), LocomotionEnv.action_size, seed=1)
    save_checkpoint(tmp_path / "plm.pt", high)
    save_checkpoint(tmp_path / "loco.pt", low)
    out = tmp_path / "deploy" / "actor.onnx"
    result = run_cli("export", "--policy", str(tmp_path / "plm.pt"), "--onnx", str(out), "--low-level", str(tmp_path / "loco.pt"))
    assert result.returncode == 0, result.stderr
    low_path = out.with_name("actor.low_level.onnx")
    for path, model, kind in ((out, high_model, "high_level"), (low_path, low_model, "low_level")):
        sidecar = json.loads(path.with_suffix(".json").read_text())
        assert sidecar["kind"] == kind and sidecar["onnx_vs_torch_max_abs_difference"] < 1e-5
        assert sidecar["export_software"]["onnx"] == version("onnx") and sidecar["export_software"]["torch"] == torch.__version__
        size = sidecar["observation_size"]
        observations = torch.randn(5, size) * 2.0 + 1.0  # one row per robot, own observation only
        expected = DeployedActor(model)(observations).detach().numpy()
        np.testing.assert_allclose(run_onnx(path, observations.numpy()), expected, atol=1e-5, rtol=1e-5)
    assert json.loads(out.with_suffix(".json").read_text())["observation_size"] == 66
    assert json.loads(out.with_suffix(".json").read_text())["arm_lift_reference"] == 0.0


def test_an_exported_actor_keeps_the_arm_references_it_was_trained_with(tmp_path, run_cli):
    """The sidecar records the arm references (lift, squeeze) from the run's env overrides, and evaluating the ONNX file
    (``decplm eval plm --policy actor.onnx``) reads it back."""
    from decplm.cli import _evaluation_context
    from decplm.kernels.observations import actor_observation_layout, critic_observation_layout

    plm_fields = {"policy": [(f.name, f.size) for f in actor_observation_layout()],
                  "critic": [(f.name, f.size) for f in critic_observation_layout(1)]}
    high, _ = checkpoint_for(plm_fields, 9, seed=0)
    high["plm"] = {"variant": {"cf_init": True}, "annealing": {"contact_frame_hold": "odometry"},
                   "env": {"arm_lift_reference": 0.2, "arm_squeeze_reference": 0.03, "arm_reference_ik": True}}
    save_checkpoint(tmp_path / "plm.pt", high)
    out = tmp_path / "actor.onnx"
    result = run_cli("export", "--policy", str(tmp_path / "plm.pt"), "--onnx", str(out))
    assert result.returncode == 0, result.stderr
    sidecar = json.loads(out.with_suffix(".json").read_text())
    assert (sidecar["arm_lift_reference"], sidecar["arm_squeeze_reference"], sidecar["arm_squeeze_ramp"]) == (0.2, 0.03, 1.0)
    context = _evaluation_context(str(out))
    assert (context["arm_lift_reference"], context["arm_squeeze_reference"], context["arm_squeeze_ramp"]) == (0.2, 0.03, 1.0)
    assert sidecar["arm_reference_ik"] is True and context["arm_reference_ik"] is True
    # and how it was shown its contact frame: an exported cf_init actor is evaluated in the cf_init mode
    assert (sidecar["contact_frame_mode"], sidecar["contact_frame_hold"]) == ("cf_init", "odometry")
    assert (context["contact_frame_mode"], context["contact_frame_hold"]) == ("cf_init", "odometry")
    out.with_suffix(".json").unlink()
    assert _evaluation_context(str(out))["arm_lift_reference"] == 0.0
    assert _evaluation_context(str(out))["arm_squeeze_reference"] == 0.0


def test_export_writes_a_shipping_copy_of_the_checkpoint(tmp_path, run_cli):
    from decplm.sim.locomotion_env import LocomotionEnv
    from decplm.train.checkpoint import load_checkpoint

    low, _ = checkpoint_for(dict(LocomotionEnv.observation_fields), LocomotionEnv.action_size, seed=1)
    low["runner"] = {"episode_return": torch.zeros(4096, 1)}
    save_checkpoint(tmp_path / "loco.pt", low)
    result = run_cli("export", "--policy", str(tmp_path / "loco.pt"), "--onnx", str(tmp_path / "loco.onnx"),
                     "--checkpoint", str(tmp_path / "ship" / "loco.pt"))
    assert result.returncode == 0, result.stderr
    shipped = load_checkpoint(tmp_path / "ship" / "loco.pt")
    assert shipped["runner"] is None
    for name, value in low["model"].items():
        assert torch.equal(shipped["model"][name], value)


def test_export_writes_a_weights_only_copy_and_refuses_the_flag_alone(tmp_path, run_cli):
    from decplm.sim.locomotion_env import LocomotionEnv
    from decplm.train.checkpoint import load_checkpoint

    low, _ = checkpoint_for(dict(LocomotionEnv.observation_fields), LocomotionEnv.action_size, seed=1)
    low.update(algorithm={"optimizer": {"state": torch.zeros(1000)}}, rng={"torch": torch.zeros(8)}, runner=None)
    save_checkpoint(tmp_path / "loco.pt", low)
    result = run_cli("export", "--policy", str(tmp_path / "loco.pt"), "--onnx", str(tmp_path / "loco.onnx"),
                     "--checkpoint", str(tmp_path / "weights.pt"), "--weights-only")
    assert result.returncode == 0, result.stderr
    assert "weights only" in result.stdout
    shipped = load_checkpoint(tmp_path / "weights.pt")
    assert shipped["algorithm"] is None and shipped["rng"] is None and shipped["runner"] is None
    for name, value in low["model"].items():
        assert torch.equal(shipped["model"][name], value)
    result = run_cli("export", "--policy", str(tmp_path / "loco.pt"), "--onnx", str(tmp_path / "again.onnx"), "--weights-only")
    assert result.returncode == 2 and "--checkpoint" in result.stderr and result.stderr.strip().count("\n") == 0
    assert not (tmp_path / "again.onnx").exists()


def test_export_refuses_a_checkpoint_of_neither_layout(tmp_path, run_cli):
    odd, _ = checkpoint_for({"policy": [("something", 7)], "critic": [("else", 3)]}, 2, seed=2)
    save_checkpoint(tmp_path / "odd.pt", odd)
    result = run_cli("export", "--policy", str(tmp_path / "odd.pt"), "--onnx", str(tmp_path / "odd.onnx"))
    assert result.returncode == 2 and result.stderr.strip().count("\n") == 0
    assert "not a pinch-lift-move policy" in result.stderr and "nor is it a low-level locomotion policy" in result.stderr
    assert not (tmp_path / "odd.onnx").exists()


def test_export_takes_the_low_level_a_high_level_checkpoint_carries(tmp_path, run_cli):
    """A trained team's checkpoint bundles its low level (``decplm.sim.low_level.low_level_bundle``): exporting the
    checkpoint alone writes both ONNX files, the low level's matching the bundled networks."""
    from decplm.kernels.observations import actor_observation_layout, critic_observation_layout
    from decplm.sim.locomotion_env import LocomotionEnv
    from decplm.sim.low_level import low_level_bundle

    plm_fields = {"policy": [(f.name, f.size) for f in actor_observation_layout()],
                  "critic": [(f.name, f.size) for f in critic_observation_layout(1)]}
    high, _ = checkpoint_for(plm_fields, 9, seed=0)
    low, low_model = checkpoint_for(dict(LocomotionEnv.observation_fields), LocomotionEnv.action_size, seed=3)
    save_checkpoint(tmp_path / "loco.pt", low)
    save_checkpoint(tmp_path / "plm.pt", {**high, "low_level": low_level_bundle(tmp_path / "loco.pt")})
    (tmp_path / "loco.pt").unlink()  # the bundle alone must do
    out = tmp_path / "deploy" / "team.onnx"
    result = run_cli("export", "--policy", str(tmp_path / "plm.pt"), "--onnx", str(out))
    assert result.returncode == 0, result.stderr
    low_path = out.with_name("team.low_level.onnx")
    assert json.loads(low_path.with_suffix(".json").read_text())["kind"] == "low_level"
    observations = torch.randn(4, 54) * 2.0
    np.testing.assert_allclose(
        run_onnx(low_path, observations.numpy()), DeployedActor(low_model)(observations).detach().numpy(), atol=1e-5, rtol=1e-5
    )
