"""The phase-2 success measures of the zero action (the arm reference alone, no policy), or of a checkpoint's
deterministic policy, under a training config: what a policy trained on that config starts from (or has reached),
measured exactly as training tallies it (contact at 4 s, lift within 3 cm of the command at 6 s;
``docs/results/plm_phase2_cpu_probe.md``).

``python scripts/probe_zero_policy_success.py CONFIG.json LOW_LEVEL [--worlds 32] [--seconds 30] [--masses LOW HIGH]
[--noise] [--policy CHECKPOINT]``, e.g. ``... scripts/gpu/configs/plm_gpu_phase2_ik.json runs_carry/loco_stage2.pt``.
CONFIG is a ``DECPLM_PLM_CONFIG`` file (its phase is ``curriculum.start_phase``); the payload masses are the config's
final range unless given; ``--noise`` adds a fresh policy's exploration noise (``init_noise_std``) to the zero action,
as the first rollouts of a run from scratch see it; ``--policy`` acts with a checkpoint's mean action instead."""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
from pathlib import Path


def probe(
    config_path: str, low_level: str, world_count: int = 32, seconds: float = 30.0, masses: tuple[float, float] | None = None,
    noise: bool = False, policy: str | None = None,
) -> dict:
    import torch

    from decplm.cli import _merge
    from decplm.overrides import apply_overrides
    from decplm.sim.low_level import FrozenLocomotionController
    from decplm.train.checkpoint import actor_critic_from_checkpoint, load_checkpoint
    from decplm.train.plm import PLMTrainingConfig
    from decplm.train.plm_task import make_plm_training_env

    overrides = json.loads(Path(config_path).read_text())
    data = PLMTrainingConfig().to_dict()
    data["env"] = _merge(data.get("env") or {}, overrides.pop("env", {}))
    config = apply_overrides(PLMTrainingConfig.from_dict(data), overrides, config_path)
    config = dataclasses.replace(config, world_count=world_count, low_level_policy=str(Path(low_level).resolve()))
    controller = FrozenLocomotionController.from_checkpoint(low_level, world_count, config.robot_count, "cpu")
    env = make_plm_training_env(config, "cpu", Path(tempfile.mkdtemp()), low_level=controller)
    actor_critic = actor_critic_from_checkpoint(load_checkpoint(policy)).eval() if policy else None
    if masses is not None:
        env.set_lift_mass_warmup(masses, 0.0)
    env.prepare_rollout()
    observations = env.reset()
    actions = torch.zeros(env.world_count, env.agent_count, env.action_size)
    std = torch.tensor(config.runner.model.init_noise_std, dtype=torch.float32)
    generator = torch.Generator().manual_seed(config.seed)
    for _ in range(round(seconds / env.plm_env.config.control_dt)):
        if actor_critic is not None:
            with torch.no_grad():
                actions = actor_critic.actor(actor_critic.policy_normalizer(observations["policy"]))
        elif noise:  # a fresh policy's exploration: its mean is ~0 (actor_output_gain), its noise init_noise_std
            actions = std * torch.randn(actions.shape, generator=generator)
        observations = env.step(actions)[0]
    metrics = env.success_metrics()
    print(json.dumps({"config": config_path, "worlds": world_count, "seconds": seconds, "masses": masses, "noise": noise,
                      "policy": policy, **metrics}, indent=1))
    return metrics


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("config")
    parser.add_argument("low_level")
    parser.add_argument("--worlds", type=int, default=32)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--masses", type=float, nargs=2)
    parser.add_argument("--noise", action="store_true")
    parser.add_argument("--policy")
    args = parser.parse_args()
    probe(args.config, args.low_level, args.worlds, args.seconds, tuple(args.masses) if args.masses else None, args.noise, args.policy)
