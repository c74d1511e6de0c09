"""The shipped low-level policies, loaded from ``assets/policies/`` and run on the CPU, walk when told to.

``locomotion.pt`` (CPU-trained, the default low level of the high-level task), ``locomotion_gpu.pt`` (trained on
GPUs, issue 5's policy) and ``locomotion_pinch.pt`` (``locomotion.pt`` fine-tuned under a pinch's steady load)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
POLICIES = [ROOT / "assets" / "policies" / name for name in ("locomotion.pt", "locomotion_gpu.pt", "locomotion_pinch.pt")]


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


def test_shipped_phase1_policy_pinches_the_100kg_box():
    """``plm_phase1_cpu.pt`` (the high level after curriculum phase 1, weights only, its low level bundled) still
    pinches in this environment: deterministic, 4 phase-1 worlds, pads on the immovable box at 3 s."""
    import tempfile

    from decplm.sim.evaluation import MLPPolicy
    from decplm.sim.low_level import FrozenLocomotionController
    from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
    from decplm.train.checkpoint import load_checkpoint
    from decplm.train.plm_task import training_scene_config
    from decplm.usd.scene import write_scene_usd

    path = ROOT / "assets" / "policies" / "plm_phase1_cpu.pt"
    checkpoint = load_checkpoint(path)
    assert checkpoint["algorithm"] is None and checkpoint["curriculum"]["switches"][0][1:] == [1, 2]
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
