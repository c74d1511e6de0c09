"""Milliseconds per captured PLM environment step in the training condition on this machine's CPU.

``python scripts/probe_step_time.py WORLDS PHASE LOW_LEVEL``, e.g. ``... 32 1 runs_carry/loco_stage2.pt``: the
training scene (2 robots), domain randomization on, zero high-level actions (the arms rest at their contact pose,
the pads on the box), 3 warm-up steps then 24 timed (`benchmarks/results/README.md`, `env_cpu`)."""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path


def main(world_count: int, phase: int, low_level: str) -> None:
    from decplm.sim.low_level import FrozenLocomotionController
    from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
    from decplm.train.plm_task import training_scene_config
    from decplm.usd.scene import write_scene_usd

    path = write_scene_usd(Path(tempfile.mkdtemp()) / "scene.usda", training_scene_config(2))
    controller = FrozenLocomotionController.from_checkpoint(low_level, world_count, 2, "cpu")
    env = PLMEnv(path, PLMEnvConfig(world_count=world_count, device="cpu", phase=phase), low_level=controller)
    env.reset()
    env.actions.zero_()
    for _ in range(3):
        env.step()
    steps = 24
    start = time.perf_counter()
    for _ in range(steps):
        env.step()
    milliseconds = 1e3 * (time.perf_counter() - start) / steps
    print(f"{world_count} worlds, phase {phase}: {milliseconds:.1f} ms a step ({milliseconds / world_count:.1f} per world), graph {env.graph is not None}")


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]), sys.argv[3])
