"""A high-level checkpoint, deterministic, in the phase-2 training environment with the payload's mass pinned:
where does a pinch learned on phase 1's immovable 100 kg box start to push, tip or flip the payload?
(CPU, `docs/results/plm_phase2_cpu_probe.md`.)

``python scripts/probe_phase2_masses.py CHECKPOINT LOW_LEVEL [WORLDS] [SECONDS] [MASSES] [LIFT_REFERENCE] [SQUEEZE]``,
e.g. ``... runs/plm/checkpoints/last.pt runs_carry/loco_stage2.pt 16 4 100,20,5,1`` (``LIFT_REFERENCE`` [m]:
``PLMEnvConfig.arm_lift_reference``, 0 by default; the lines then show the target height too; ``SQUEEZE`` [m]:
``PLMEnvConfig.arm_squeeze_reference``, 0 by default). ``CHECKPOINT`` ``zero`` runs the zero action (the references
alone)."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np


def tilt_degrees(quaternions: np.ndarray) -> np.ndarray:
    """Angle [deg] between each body's +z and world +z, for ``(..., 4)`` xyzw quaternions."""
    x, y = quaternions[..., 0], quaternions[..., 1]
    return np.degrees(np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0)))


def probe(checkpoint: str, low_level: str, world_count: int = 16, seconds: float = 4.0, masses=(100.0, 20.0, 5.0, 1.0),
          lift_reference: float = 0.0, squeeze_reference: float = 0.0) -> None:
    from decplm.kernels.randomization import RandomizationConfig
    from decplm.sim.evaluation import MLPPolicy
    from decplm.sim.low_level import FrozenLocomotionController
    from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
    from decplm.train.checkpoint import load_checkpoint
    from decplm.train.plm_task import training_scene_config
    from decplm.usd.scene import write_scene_usd

    robots = 2
    path = write_scene_usd(Path(tempfile.mkdtemp()) / "scene.usda", training_scene_config(robots))
    for mass in masses:
        config = PLMEnvConfig(
            world_count=world_count, device="cpu", phase=2, seed=3, randomization=RandomizationConfig(payload_mass_range=(mass, mass)),
            arm_lift_reference=lift_reference, arm_squeeze_reference=squeeze_reference,
        )
        env = PLMEnv(path, config, low_level=FrozenLocomotionController.from_checkpoint(low_level, world_count, robots, "cpu"))
        policy = None if checkpoint == "zero" else MLPPolicy.from_checkpoint(load_checkpoint(checkpoint), checkpoint)
        if policy is not None:
            policy.bind(env)
        env.reset()
        start, rest = env.payload_poses.numpy().copy(), env.payload_rest_height.numpy().copy()
        running = np.ones(world_count, bool)  # worlds whose first episode has not ended (an ended world restarts)
        print(f"payload {mass:g} kg:")
        for step in range(1, round(seconds / config.control_dt) + 1):
            if policy is None:
                env.actions.zero_()
            else:
                policy.act(env)
            env.step()
            running &= env.terminated.numpy() == 0
            if step % round(1.0 / config.control_dt) == 0:
                pose = env.payload_poses.numpy()[running]
                moved = np.linalg.norm(pose[:, :2] - start[running, :2], axis=1)
                print(
                    f"  {step * config.control_dt:.0f} s: first episode still running in {running.mean():.2f} of worlds; there, "
                    f"pads touching {env.in_contact.numpy()[running].mean():.2f} ({env.pad_normal_force.numpy()[running].mean():.0f} N), payload moved {moved.mean():.3f} m, "
                    f"tilted {tilt_degrees(pose[:, 3:7]).mean():.1f} deg, raised {(pose[:, 2] - rest[running]).mean():+.3f} m"
                    + (f" (target {(env.target_payload_poses.numpy()[running, 2] - rest[running]).mean():+.3f} m)" if lift_reference else "")
                )


if __name__ == "__main__":
    args = sys.argv[1:]
    if len(args) < 2:
        sys.exit(__doc__)
    probe(
        args[0], args[1], int(args[2]) if len(args) > 2 else 16, float(args[3]) if len(args) > 3 else 4.0,
        tuple(float(m) for m in args[4].split(",")) if len(args) > 4 else (100.0, 20.0, 5.0, 1.0),
        float(args[5]) if len(args) > 5 else 0.0, float(args[6]) if len(args) > 6 else 0.0,
    )
