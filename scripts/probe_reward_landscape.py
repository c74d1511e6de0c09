"""Phase-2 episode returns, term by term, of scripted behaviours: does the reward rank lifting above holding?
(CPU, `docs/results/plm_phase2_reward_landscape.md`.)

``python scripts/probe_reward_landscape.py BEHAVIOURS [LIFT_RATE] [HEIGHT]``, e.g.
``... lift_fast,lift_slow,lift_part,pinch_only,zero 0.15 0.15``: one 14 s phase-2 episode per behaviour on the
training scene (2 worlds, no randomization or observation noise, every world commanded HEIGHT m), the scripted
controller (:mod:`decplm.sim.scripted`) pinching from 0-2 s and lifting from the 3 s lift start; LIFT_RATE is
``CommandTimeline.lift_rate`` (0: the target height steps to the command). Prints world 0's return per robot, how
its episode ended and the largest weighted terms."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

BEHAVIOURS = {
    "lift_fast": dict(lift_time=1.0, lift_height=None),  # the commanded height in 1 s
    "lift_slow": dict(lift_time=3.0, lift_height=None),  # the commanded height in 3 s
    "lift_part": dict(lift_time=0.4, lift_height=0.06),  # 6 cm in 0.4 s, then held
    "pinch_only": dict(lift_time=1.0, lift_height=0.0),  # squeeze, never lift
    "zero": None,  # zero actions: the arms stay at their contact pose
}


def episode(behaviour: str, lift_rate: float, height: float) -> None:
    from decplm.kernels.commands import CommandSampling, CommandTimeline
    from decplm.kernels.rewards import TERM_NAMES
    from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
    from decplm.sim.scripted import ScriptedPinchConfig, ScriptedPinchLift
    from decplm.train.plm_task import training_scene_config
    from decplm.usd.scene import write_scene_usd

    path = write_scene_usd(Path(tempfile.mkdtemp()) / "scene.usda", training_scene_config(2))
    config = PLMEnvConfig(
        world_count=2, device="cpu", phase=2, seed=5, randomize=False, observation_noise=False,
        sampling=CommandSampling(height_range=(height, height), zero_probability=0.0), timeline=CommandTimeline(lift_rate=lift_rate),
    )
    env = PLMEnv(path, config)
    env.reset()
    spec = BEHAVIOURS[behaviour]
    controller = None
    if spec is not None:
        lift = height if spec["lift_height"] is None else spec["lift_height"]
        controller = ScriptedPinchLift(env, ScriptedPinchConfig(lift_start=config.timeline.lift_start_time, lift_time=spec["lift_time"], lift_height=lift))
    weights = env.term_weights.numpy()
    terms, total, ended = np.zeros(len(TERM_NAMES)), 0.0, None
    for step in range(round(config.episode_length / config.control_dt)):
        if controller is not None:
            env.actions.assign(controller.actions())
        else:
            env.actions.zero_()
        env.step()
        if ended is None:  # world 0's first episode only (a world restarts when it ends)
            terms += (env.reward_terms.numpy()[0] * weights).mean(0)
            total += float(env.reward.numpy()[0].mean())
            if env.terminated.numpy()[0] or env.truncated.numpy()[0]:
                ended = f"{'terminated' if env.terminated.numpy()[0] else 'truncated'} at {(step + 1) * config.control_dt:.2f} s"
    largest = sorted(zip(TERM_NAMES, terms), key=lambda x: -abs(x[1]))[:6]
    print(f"lift_rate {lift_rate:g}, {behaviour}: return {total:.1f} per robot, {ended}; " + ", ".join(f"{n} {v:.1f}" for n, v in largest), flush=True)


if __name__ == "__main__":
    names = sys.argv[1].split(",") if len(sys.argv) > 1 else list(BEHAVIOURS)
    rate = float(sys.argv[2]) if len(sys.argv) > 2 else 0.15
    target = float(sys.argv[3]) if len(sys.argv) > 3 else 0.15
    for name in names:
        episode(name, rate, target)
