"""The zero action with the IK arm reference (``PLMEnvConfig.arm_reference_ik``) in phase 2: pad force, payload
height against the target, every half second, and why worlds end (CPU, ``docs/results/plm_phase2_cpu_probe.md``).

``python scripts/probe_ik_reference.py LOW_LEVEL [RANDOMIZE 0|1] [SQUEEZE m] [MASS kg] [WORLDS] [SECONDS]``, e.g.
``... runs_carry/loco_stage2.pt 0 0.03 2 8 7``."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np


def probe(low_level: str, randomize: bool = False, squeeze: float = 0.03, mass: float = 2.0, world_count: int = 8, seconds: float = 7.0) -> None:
    from decplm.kernels.randomization import RandomizationConfig
    from decplm.sim.low_level import FrozenLocomotionController
    from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
    from decplm.train.plm_task import training_scene_config
    from decplm.usd.scene import write_scene_usd

    path = write_scene_usd(Path(tempfile.mkdtemp()) / "scene.usda", training_scene_config(2))
    config = PLMEnvConfig(
        world_count=world_count, device="cpu", phase=2, seed=3, randomize=randomize,
        randomization=RandomizationConfig(payload_mass_range=(mass, mass)), arm_reference_ik=True, arm_squeeze_reference=squeeze,
    )
    env = PLMEnv(path, config, low_level=FrozenLocomotionController.from_checkpoint(low_level, world_count, 2, "cpu"))
    env.reset()
    rest = env.payload_rest_height.numpy()
    for step in range(1, round(seconds / config.control_dt) + 1):
        env.actions.zero_()
        env.step()
        ended = env.terminated.numpy() | env.truncated.numpy()
        if ended.any():
            print(f"  {step * config.control_dt:.2f} s: worlds {np.flatnonzero(ended).tolist()} ended (dropped "
                  f"{env.payload_dropped.numpy()[ended].tolist()}, unstable {env.unstable.numpy()[ended].tolist()})")
        if step % round(0.5 / config.control_dt) == 0:
            print(f"{step * config.control_dt:.1f} s: pad force [N] {[round(float(v)) for v in env.pad_normal_force.numpy().mean(1)]}, raised [m] "
                  f"{[round(float(v), 3) for v in env.payload_poses.numpy()[:, 2] - rest]}, target {(env.target_payload_poses.numpy()[:, 2] - rest).max():.3f}")


if __name__ == "__main__":
    args = sys.argv[1:]
    if not args:
        sys.exit(__doc__)
    probe(args[0], len(args) > 1 and args[1] == "1", float(args[2]) if len(args) > 2 else 0.03, float(args[3]) if len(args) > 3 else 2.0,
          int(args[4]) if len(args) > 4 else 8, float(args[5]) if len(args) > 5 else 7.0)
