"""The solver's iterations per substep in the environment benchmark's loops, in the order it times them.

``python scripts/probe_solver_iterations.py WORLDS STEPS [DEVICE]`` (e.g. ``8 40 cpu``): the benchmark's scene (2
robots, the box, phase 3) and its random low level and actions; ``STEPS`` control steps each of the full step with
the action noise on, the full step with it off, the physics-only loop, and the full step again; prints the mean of
MuJoCo-Warp's ``solver_niter`` (the last substep of each step, all worlds) over each loop, its first and last 5
steps. Says whether the benchmark's full step and its physics-only baseline solve comparable states
(``benchmarks/bench_env.py``, ``SETTLE_STEPS``)."""

from __future__ import annotations

import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np


def main(world_count: int, steps: int, device: str = "cpu") -> None:
    import warp as wp

    wp.config.quiet = True
    from decplm.cli import _load_benchmark
    from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
    from decplm.sim.scene import SolverConfig, load_scene
    from decplm.usd.scene import SceneConfig, write_scene_usd

    bench_env = _load_benchmark("bench_env")
    with tempfile.TemporaryDirectory() as tmp:
        path = write_scene_usd(Path(tmp) / "scene.usda", SceneConfig(payload="box", robot_count=2))
        loaded = load_scene(path, world_count, device, SolverConfig())
        env = PLMEnv(loaded, PLMEnvConfig(world_count=world_count, device=device, phase=3, capture_graph=False),
                     low_level=bench_env._random_low_level(world_count, 2, device))
        env.actions.assign(np.random.default_rng(0).uniform(-0.2, 0.2, size=(world_count, 2, 9)).astype(np.float32))

        def iterations(step) -> np.ndarray:
            counts = []
            for _ in range(steps):
                step()
                counts.append(env.solver.mjw_data.solver_niter.numpy().copy())
            return np.array(counts)

        loops = [("full step, noise on", iterations(env._step))]
        env.randomization_config = replace(env.randomization_config, action_noise_std=0.0)
        loops.append(("full step, noise off", iterations(env._step)))
        loops.append(("physics only", iterations(env.step_physics_only)))
        loops.append(("full step again", iterations(env._step)))
        for name, counts in loops:
            print(f"{name:21s} iterations per substep: mean {counts.mean():5.2f}, first 5 steps {counts[:5].mean():5.2f}, "
                  f"last 5 {counts[-5:].mean():5.2f}")


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]), *sys.argv[3:4])
