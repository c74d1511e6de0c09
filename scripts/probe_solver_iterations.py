"""The solver's work per substep in the environment benchmark's loops, in the order it times them.

``python scripts/probe_solver_iterations.py WORLDS STEPS [DEVICE] [SOLVER_JSON] [NOISE]`` (e.g. ``8 40 cpu``): the benchmark's
scene (2 robots, the box, phase 3) and its random low level and actions; ``STEPS`` control steps each of the full
step with the action noise on, the full step with it off, the physics-only loop, and the full step again. For each
loop it prints, from MuJoCo-Warp's ``Data`` after the last substep of each step: the mean of ``solver_niter`` over
all worlds (its first and last 5 steps too), the mean over steps of its largest world (a GPU step loops until its
last world converges, so that is what it pays), the constraint rows per world (``nefc``) and the contacts per world
(``nacon``), and the seconds per step, each loop's relative to the settled full step ("noise off"). Says whether
the benchmark's full step and its physics-only baseline solve comparable states (``benchmarks/bench_env.py``,
``SETTLE_STEPS``) and what grows in the training condition. ``SOLVER_JSON`` changes SolverConfig fields, as
``decplm bench env --solver`` does. ``NOISE`` (``env`` by default) puts the first loop's noise on the arm's entries
only (``arm``) or the base command's (``base``), drawn on the host at the env's std each step.

On the CPU (8 worlds, 2026-12-23) the training condition's contacts (21.8 per world) and constraint rows (37) were
those of the settled step; its solver iterations were 4.6 per substep against 1.2 (the worst world 9.2 against 2.0).
Noise on the arm alone gave them all (5.1-6.1 per substep, worst world 11), on the base command alone 1.3."""

from __future__ import annotations

import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def main(world_count: int, steps: int, device: str = "cpu", solver: str = "{}", noise: str = "env") -> None:
    import warp as wp

    wp.config.quiet = True
    from decplm.cli import _load_benchmark
    from decplm.sim.plm_env import ARM_ACTIONS, BASE_ACTIONS, PLMEnv, PLMEnvConfig
    from decplm.sim.scene import SolverConfig, load_scene
    from decplm.usd.scene import SceneConfig, write_scene_usd

    bench_env = _load_benchmark("bench_env")
    with tempfile.TemporaryDirectory() as tmp:
        path = write_scene_usd(Path(tmp) / "scene.usda", SceneConfig(payload="box", robot_count=2))
        solver_config = replace(SolverConfig(), **json.loads(solver))
        loaded = load_scene(path, world_count, device, solver_config)
        env = PLMEnv(loaded, PLMEnvConfig(world_count=world_count, device=device, phase=3, capture_graph=False, solver=solver_config),
                     low_level=bench_env._random_low_level(world_count, 2, device))
        actions = np.random.default_rng(0).uniform(-0.2, 0.2, size=(world_count, 2, 9)).astype(np.float32)
        env.actions.assign(actions)
        entries = {"arm": ARM_ACTIONS, "base": BASE_ACTIONS}.get(noise)
        if noise not in ("env", "arm", "base"):
            raise SystemExit(f"NOISE must be env, arm or base, got {noise!r}")
        noise_rng, noise_std = np.random.default_rng(1), env.randomization_config.action_noise_std

        def host_noise_step() -> None:
            noisy = actions.copy()
            noisy[..., entries] += noise_rng.normal(0.0, noise_std, size=noisy[..., entries].shape).astype(np.float32)
            env.actions.assign(noisy)
            env._step()

        data = env.solver.mjw_data

        def iterations(step) -> dict[str, np.ndarray]:
            counts, rows, contacts, seconds = [], [], [], []
            for _ in range(steps):
                wp.synchronize_device(device)
                start = time.perf_counter()
                step()
                wp.synchronize_device(device)
                seconds.append(time.perf_counter() - start)
                counts.append(data.solver_niter.numpy().copy())
                rows.append(data.nefc.numpy().copy())
                contacts.append(data.nacon.numpy()[0] / world_count)
            return {"niter": np.array(counts), "nefc": np.array(rows), "nacon": np.array(contacts), "s": np.array(seconds)}

        if entries is None:
            loops = [("full step, noise on", iterations(env._step))]
            env.randomization_config = replace(env.randomization_config, action_noise_std=0.0)
        else:
            env.randomization_config = replace(env.randomization_config, action_noise_std=0.0)
            loops = [(f"full step, {noise} noise", iterations(host_noise_step))]
            env.actions.assign(actions)
        loops.append(("full step, noise off", iterations(env._step)))
        loops.append(("physics only", iterations(env.step_physics_only)))
        loops.append(("full step again", iterations(env._step)))
        settled = loops[1][1]["s"][steps // 2:].mean()
        for name, loop in loops:
            counts = loop["niter"]
            print(f"{name:21s} iterations per substep: mean {counts.mean():5.2f}, first 5 steps {counts[:5].mean():5.2f}, "
                  f"last 5 {counts[-5:].mean():5.2f}, worst world {counts.max(axis=1).mean():5.2f}; rows per world "
                  f"{loop['nefc'].mean():6.1f}, contacts per world {loop['nacon'].mean():5.1f}; time per step (second half) "
                  f"{loop['s'][steps // 2:].mean() / settled:4.2f} x the settled step")


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]), *sys.argv[3:6])
