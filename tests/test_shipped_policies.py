"""The shipped policies in ``assets/policies/``, loaded and run on the CPU.

``locomotion.pt`` (the low level) walks and stands when told to; ``high_level.pt`` (the shipped team, weights only,
its low level bundled) pinches the phase-1 box; each ``.onnx`` is the export of its checkpoint."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "assets" / "policies"
POLICIES = [SHIPPED / "locomotion.pt"]


def _check_walk():
    from decplm.sim import locomotion_env

    return locomotion_env  # forward_distance, behind decplm eval locomotion --walk-check


@pytest.mark.parametrize("policy", POLICIES, ids=lambda p: p.name)
def test_shipped_locomotion_policy_walks_forward_without_falling(policy):
    distance, fell, height, _ = _check_walk().forward_distance(policy, speed=0.3, seconds=3.0, world_count=4, seed=3)
    assert not fell.any(), f"fell: {fell}"
    assert np.all(distance >= 0.5), f"covered {distance} m in 3 s at 0.3 m/s"
    # Upright, not crouched: the high level's arm geometry assumes the base near its 0.29 m stance (a policy
    # trained without the base-height term walked at 0.16 m).
    assert np.all(height >= 0.25), f"walked with its base at {height} m"


@pytest.mark.parametrize("policy", POLICIES, ids=lambda p: p.name)
def test_shipped_locomotion_policy_stands_when_told_to(policy):
    distance, fell, _, hips = _check_walk().forward_distance(policy, speed=0.0, seconds=3.0, world_count=4, seed=3)
    assert not fell.any() and np.all(np.abs(distance) < 0.25), distance
    # Feet under the hips, not splayed: ten robots stand 0.5 m apart around the box, and a stance with the hips
    # 0.35 rad off nominal (the four-stage CPU policy before the hip term) put neighbours' feet on each other.
    assert np.all(hips < 0.15), f"hips {hips} rad off nominal on average"


def test_shipped_team_went_through_the_curriculum_and_pinches_the_100kg_box():
    """``high_level.pt`` (weights only, its low level bundled) comes from a run that switched phases 1 -> 2 -> 3 by
    the success rule, fine-tuned in phase 3 (its lineage says so: the 3 cm squeeze on the box, the box and the log
    together, then those two and an upright cylinder, the config's own file), and still pinches in this environment:
    deterministic, 4 phase-1 worlds, pads on the immovable box at 3 s."""
    import tempfile

    from decplm.sim.evaluation import MLPPolicy
    from decplm.sim.low_level import FrozenLocomotionController
    from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
    from decplm.train.checkpoint import load_checkpoint
    from decplm.train.plm import lineage
    from decplm.train.plm_task import training_scene_config
    from decplm.usd.scene import write_scene_usd

    path = SHIPPED / "high_level.pt"
    checkpoint = load_checkpoint(path)
    assert checkpoint["algorithm"] is None
    base, *fine_tunes = lineage(checkpoint)
    assert [switch[1:] for switch in base["switches"]] == [[1, 2], [2, 3]] and base["sha256"]
    assert len(fine_tunes) == 3 and all(run["sha256"] for run in fine_tunes[:2])
    assert all(run["phase"] == 3 and run["switches"] == [] and run["iteration"] > 0 for run in fine_tunes)
    *built_in, cylinder = checkpoint["plm"]["training_payload"]
    assert built_in == ["box", "log"] and (Path(__file__).parents[1] / cylinder).is_file(), cylinder
    with tempfile.TemporaryDirectory() as tmp:
        scene = write_scene_usd(Path(tmp) / "scene.usda", training_scene_config(2))
        env = PLMEnv(scene, PLMEnvConfig(world_count=4, device="cpu", phase=1, seed=3),
                     low_level=FrozenLocomotionController.from_checkpoint(str(path), 4, 2, "cpu"))
        policy = MLPPolicy.from_checkpoint(checkpoint, str(path))
        policy.bind(env)
        env.reset()
        start = env.payload_poses.numpy().copy()
        for _ in range(150):
            policy.act(env)
            env.step()
        touching = env.in_contact.numpy().mean()
        moved = np.linalg.norm(env.payload_poses.numpy()[:, :3] - start[:, :3], axis=1)
    assert touching >= 0.75, f"pads touching at 3 s: {touching}"
    assert np.all(moved < 0.01), moved


def test_shipped_team_bundles_the_low_level_it_trained_on_and_its_metrics_name_it():
    """The team walks on the low level it was trained on, bundled in ``high_level.pt`` (``high_level.low_level.onnx``
    is its export), and the metrics JSONs measured the team on exactly those legs and today's solver settings. ``locomotion.pt`` is a newer, steadier
    low level that the team was not trained on (``assets/policies/README.md``)."""
    import json

    from decplm.sim.scene import SolverConfig
    from decplm.train.checkpoint import load_checkpoint

    bundled = load_checkpoint(SHIPPED / "high_level.pt")["low_level"]["sha256"]
    for payload in ("log", "box"):
        metrics = json.loads((SHIPPED / f"high_level_eval_{payload}2.json").read_text())
        assert metrics["payload"] == payload and metrics["robots"] == 2 and metrics["episodes"] == 500
        assert metrics["low_level"]["sha256"] == bundled
        # measured on today's physics: any solver field the run changed is today's default (remeasure on a change)
        assert all(getattr(SolverConfig(), key) == value for key, value in metrics.get("solver", {}).items())


def test_shipped_low_level_metrics_name_each_condition():
    """``locomotion_eval.json`` is ``decplm eval locomotion``'s report of ``locomotion.pt``: every condition by name,
    500 episodes each, on a GPU."""
    import json

    report = json.loads((SHIPPED / "locomotion_eval.json").read_text())
    assert report["conditions"] == ["undisturbed", "disturbed", "pinch_load"] and report["episodes"] == 500
    for condition in report["conditions"]:
        assert report[condition]["episodes"] == 500 and 0.0 <= report[condition]["fall_rate"] <= 100.0
    assert report["lin_vel_error"] == report["undisturbed"]["lin_vel_error"]


def test_the_team_s_low_level_onnx_is_the_export_of_its_bundled_legs():
    import torch

    from decplm.train.checkpoint import actor_critic_from_checkpoint, load_checkpoint
    from decplm.train.export import DeployedActor, run_onnx

    legs = load_checkpoint(SHIPPED / "high_level.pt")["low_level"]  # the low level's checkpoint, bundled
    deployed = DeployedActor(actor_critic_from_checkpoint(legs)).eval()
    observations = torch.randn(64, deployed.actor.mean_net[0].in_features, generator=torch.Generator().manual_seed(0))
    expected = deployed(observations).detach().numpy()
    assert np.abs(run_onnx(SHIPPED / "high_level.low_level.onnx", observations.numpy()) - expected).max() < 1e-4


@pytest.mark.parametrize("name", ["high_level", "locomotion"])
def test_shipped_onnx_is_the_export_of_the_shipped_checkpoint(name):
    import json

    import torch

    from decplm.train.checkpoint import actor_critic_from_checkpoint, load_checkpoint
    from decplm.train.export import DeployedActor, run_onnx

    checkpoint = load_checkpoint(SHIPPED / f"{name}.pt")
    deployed = DeployedActor(actor_critic_from_checkpoint(checkpoint)).eval()
    sidecar = json.loads((SHIPPED / f"{name}.json").read_text())
    assert sidecar["observation_size"] == deployed.actor.mean_net[0].in_features
    assert sidecar["action_size"] == checkpoint["action_size"]
    observations = torch.randn(64, sidecar["observation_size"], generator=torch.Generator().manual_seed(0)) * 2.0
    expected = deployed(observations).detach().numpy()
    assert np.abs(run_onnx(SHIPPED / f"{name}.onnx", observations.numpy()) - expected).max() < 1e-4
