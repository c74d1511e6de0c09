"""The phase-2 success measures of the zero action (the arm reference alone, no policy) under a training config:
what a policy trained on that config starts from, measured exactly as training tallies it (contact at 4 s, lift
within 3 cm of the command at 6 s; ``docs/results/plm_phase2_cpu_probe.md``).

``python scripts/probe_zero_policy_success.py CONFIG.json LOW_LEVEL [WORLDS] [SECONDS] [MASS_LOW MASS_HIGH] [noise]``, e.g.
``... scripts/gpu/configs/plm_gpu_phase2_ik.json runs_carry/loco_stage2.pt 32 30``. CONFIG is a
``DECPLM_PLM_CONFIG`` file (its phase is ``curriculum.start_phase``); the payload masses are the config's final
range unless given (``- -`` keeps it); ``noise`` adds a fresh policy's exploration noise (``init_noise_std``) to the zero
action, as the first rollouts of a run from scratch see it."""

from __future__ import annotations

import dataclasses
import json
import sys
import tempfile
from pathlib import Path


def probe(
    config_path: str, low_level: str, world_count: int = 32, seconds: float = 30.0, masses: tuple[float, float] | None = None, noise: bool = False
) -> dict:
    import torch

    from decplm.cli import _merge
    from decplm.overrides import apply_overrides
    from decplm.sim.low_level import FrozenLocomotionController
    from decplm.train.plm import PLMTrainingConfig
    from decplm.train.plm_task import make_plm_training_env

    overrides = json.loads(Path(config_path).read_text())
    data = PLMTrainingConfig().to_dict()
    data["env"] = _merge(data.get("env") or {}, overrides.pop("env", {}))
    config = apply_overrides(PLMTrainingConfig.from_dict(data), overrides, config_path)
    config = dataclasses.replace(config, world_count=world_count, low_level_policy=str(Path(low_level).resolve()))
    controller = FrozenLocomotionController.from_checkpoint(low_level, world_count, config.robot_count, "cpu")
    env = make_plm_training_env(config, "cpu", Path(tempfile.mkdtemp()), low_level=controller)
    if masses is not None:
        env.set_lift_mass_warmup(masses, 0.0)
    env.prepare_rollout()
    env.reset()
    actions = torch.zeros(env.world_count, env.agent_count, env.action_size)
    steps = round(seconds / env.plm_env.config.control_dt)
    std = torch.tensor(config.runner.model.init_noise_std, dtype=torch.float32)
    generator = torch.Generator().manual_seed(config.seed)
    for _ in range(steps):
        if noise:  # a fresh policy's exploration: its mean is ~0 (actor_output_gain), its noise init_noise_std
            actions = std * torch.randn(actions.shape, generator=generator)
        env.step(actions)
    metrics = env.success_metrics()
    print(json.dumps({"config": config_path, "worlds": world_count, "seconds": seconds, "masses": masses, "noise": noise, **metrics}, indent=1))
    return metrics


if __name__ == "__main__":
    args = sys.argv[1:]
    if len(args) < 2:
        sys.exit(__doc__)
    masses = (float(args[4]), float(args[5])) if len(args) > 5 and args[4] != "-" else None
    probe(args[0], args[1], int(args[2]) if len(args) > 2 else 32, float(args[3]) if len(args) > 3 else 30.0, masses, "noise" in args[6:])
