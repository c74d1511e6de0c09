"""What the base-constellation term costs a team in phase 3, with the target payload pose on its leash and without
(``CommandTimeline.target_lead_distance`` / ``target_lead_yaw``). CPU, ``docs/results/plm_target_leash.md``.

``python scripts/probe_target_leash.py [WORLDS]``: the training environment of ``scripts/gpu/configs/plm_gpu_phase2_ik.json``
(2 robots, the IK arm reference, the shipped low level, randomization and noise on) in phase 3, WORLDS worlds (default
16), one 14-s episode each with the zero action (the reference's team, which barely walks), once with the leash and
once with it off (``plm_gpu_phase2_ik_noleash.json``). Prints, per robot and control step over the move window (5-14 s), the weighted
``base_constellation`` term beside the tracking rewards, and, for a team still holding at 8 s, what the rest of its
episode's base-constellation cost comes to against the termination penalty a drop at 8 s pays."""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TERMS = ("base_constellation", "height_tracking", "linear_velocity_tracking", "yaw_rate_tracking")
CHECK_TIME = 8.0


def run(world_count: int, leash: bool) -> dict[str, float]:
    from decplm.kernels.rewards import TERM_NAMES
    from decplm.train.plm import PLMTrainingConfig
    from decplm.train.plm_task import make_plm_training_env

    name = "plm_gpu_phase2_ik.json" if leash else "plm_gpu_phase2_ik_noleash.json"
    overrides = json.loads((ROOT / "scripts" / "gpu" / "configs" / name).read_text())
    env_overrides = dict(overrides["env"], stagger_episodes=False)
    data = PLMTrainingConfig().to_dict()
    data.update(world_count=world_count, robot_count=2, low_level_policy=str(ROOT / "assets/policies/locomotion.pt"), env=env_overrides)
    data["curriculum"].update(start_phase=3, auto_advance=False)
    config = PLMTrainingConfig.from_dict(data)
    env = make_plm_training_env(config, "cpu", tempfile.mkdtemp()).env  # MAPPO's wrapper is the bridge: its PLMEnv
    env.reset()
    weights = env.term_weights.numpy()
    index = [TERM_NAMES.index(name) for name in TERMS]
    dt = env.config.control_dt
    steps = round(env.config.episode_length / dt)
    alive = np.ones(world_count, dtype=bool)
    sums = np.zeros((world_count, len(TERMS)))
    after_check = np.zeros(world_count)
    for step in range(steps):
        env.actions.zero_()
        env.step()
        t = (step + 1) * dt
        weighted = (env.reward_terms.numpy() * weights).mean(axis=1)  # (world, term), per robot
        if t > env.config.timeline.move_start_time:
            sums[alive] += weighted[alive][:, index]
        if t > CHECK_TIME:
            after_check[alive] += weighted[alive, index[0]]
        if step + 1 < steps:  # every world's episode ends at the last step
            alive &= ~(env.terminated.numpy().astype(bool) | env.truncated.numpy().astype(bool))
    move_steps = round((env.config.episode_length - env.config.timeline.move_start_time) / dt)
    result = {name: float(sums[:, k].mean() / move_steps) for k, name in enumerate(TERMS)}
    rate = env.config.rewards.termination_remaining_rate
    result["rest_of_episode_after_8s"] = float(after_check.mean())
    result["drop_penalty_at_8s"] = -env.config.rewards.termination.weight * (1.0 + rate * (env.config.episode_length - CHECK_TIME))
    result["worlds_ended_early"] = int((~alive).sum())
    return result


if __name__ == "__main__":
    worlds = int(sys.argv[1]) if len(sys.argv) > 1 else 16
    for leash in (True, False):
        numbers = run(worlds, leash)
        print(f"leash {'on ' if leash else 'off'}: " + ", ".join(f"{key} {value:.3f}" for key, value in numbers.items()), flush=True)
