"""Phase 1 with the high level's zero action: do the pads reach and keep the payload by 4 s, with the shipped
low-level policy walking the base against the stance held? (CPU, `docs/results/plm_phase1_cpu_probe.md`.)

``python scripts/probe_zero_action.py [WORLDS] [SEED] [LOW_LEVEL_CHECKPOINT] [DEVICE]`` (defaults: 16, 1, the
shipped ``assets/policies/locomotion.pt``, cpu)"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def probe(
    world_count: int = 16, seed: int = 1, low_level_path: str | None = None, device: str = "cpu", seconds: float = 4.0
) -> None:
    from decplm.sim.low_level import FrozenLocomotionController
    from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
    from decplm.train.plm_task import training_scene_config
    from decplm.usd.scene import write_scene_usd

    robots = 2
    path = write_scene_usd(Path(tempfile.mkdtemp()) / "scene.usda", training_scene_config(robots))
    for label in ("stance held", "low level"):
        low_level = None
        if label == "low level":
            low_level = FrozenLocomotionController.from_checkpoint(
                low_level_path or str(ROOT / "assets" / "policies" / "locomotion.pt"), world_count, robots, device
            )
        env = PLMEnv(path, PLMEnvConfig(world_count=world_count, device=device, phase=1, seed=seed), low_level=low_level)
        env.reset()
        env.actions.zero_()
        start = env.base_poses.numpy().copy()
        contact, leg = [], []
        for _ in range(round(seconds / env.config.control_dt)):
            env.step()
            contact.append(env.in_contact.numpy().copy())
            leg.append((env.joint_velocities.numpy()[:, :, :12] ** 2).sum(-1))
        end = env.base_poses.numpy()
        contact, leg = np.array(contact), np.array(leg)
        print(
            f"{label:11s}: pads touching at {seconds:.0f} s {contact[-1].mean():.2f} (ever {contact.max(0).mean():.2f}); "
            f"leg sum qd^2 first second {leg[:50].mean():.1f}, after {leg[50:].mean():.1f}; base height "
            f"{start[..., 2].mean():.3f} -> {end[..., 2].mean():.3f} m; base moved "
            f"{np.linalg.norm(end[..., :2] - start[..., :2], axis=-1).mean():.3f} m"
        )


if __name__ == "__main__":
    args = sys.argv[1:]
    probe(*(int(a) for a in args[:2]), *args[2:4])
