"""Environment benchmark: pinch-lift-move control steps per second against world count.

For each robot count (2, 4) and world count it builds the environment on one device and times, after a warm-up,
with the device synchronized before each clock stops:

* ``physics``: the solver's 4 substeps alone (the baseline), graph-captured;
* ``full_graph``: the whole control step (actions, low-level controller, physics, contact sensing, rewards,
  terminations, resets, observations), graph-captured;
* ``full_eager``: the same step launched eagerly;
* ``kernels``: the whole step with the solver switched off (everything that is not physics), graph-captured.

Robot control steps per second = world_count x robot_count / step time. The overhead is full_graph / physics − 1.
``decplm bench env --device cuda --worlds 256,1024,4096,8192,16384 --json OUT.json`` (Markdown beside it).
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np
import warp as wp

DEFAULT_GPU_WORLDS = [256, 1024, 4096, 8192, 16384]
DEFAULT_CPU_WORLDS = [2, 8]
ROBOT_COUNTS = [2, 4]


def _time(fn, device, min_seconds: float, min_iterations: int = 5) -> float:
    fn()
    wp.synchronize_device(device)
    iterations, start = 0, time.perf_counter()
    while True:
        fn()
        iterations += 1
        if iterations >= min_iterations and time.perf_counter() - start > min_seconds:
            break
    wp.synchronize_device(device)
    return (time.perf_counter() - start) / iterations


def _graph(fn, device):
    fn()  # warm-up: compiles kernels, allocates nothing afterwards
    with wp.ScopedCapture(device=device) as capture:
        fn()
    return lambda: wp.capture_launch(capture.graph)


def run(device: str, world_counts: list[int], robot_counts: list[int], seconds: float) -> list[dict]:
    from decplm.sim.devices import device_name
    from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
    from decplm.sim.scene import load_scene
    from decplm.usd.scene import SceneConfig, write_scene_usd

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for robot_count in robot_counts:
            path = write_scene_usd(Path(tmp) / f"scene{robot_count}.usda", SceneConfig(payload="box", robot_count=robot_count))
            for world_count in world_counts:
                row = {"device": device_name(device), "world_count": world_count, "robot_count": robot_count}
                loaded = load_scene(path, world_count, device)
                rng = np.random.default_rng(0)
                actions = rng.uniform(-0.2, 0.2, size=(world_count, robot_count, 9)).astype(np.float32)
                env = PLMEnv(loaded, PLMEnvConfig(world_count=world_count, device=device, phase=3, capture_graph=False))
                env.actions.assign(actions)
                # The full step first: it writes the targets and brings the robots into contact, so the
                # physics-only baseline that follows solves the same kind of states (solver cost depends on them).
                row["full_graph_ms"] = 1e3 * _time(_graph(env._step, device), device, seconds)
                row["physics_ms"] = 1e3 * _time(_graph(env.step_physics_only, device), device, seconds)
                row["full_eager_ms"] = 1e3 * _time(env._step, device, seconds, min_iterations=3)
                kernels_env = PLMEnv(
                    loaded, PLMEnvConfig(world_count=world_count, device=device, phase=3, capture_graph=False, simulate_physics=False)
                )
                kernels_env.actions.assign(actions)
                row["kernels_ms"] = 1e3 * _time(_graph(kernels_env._step, device), device, seconds)
                finite = bool(np.all(np.isfinite(env.observations["critic"].numpy())))
                row["sane"] = finite and env.unstable_world_count < max(1, world_count // 100)
                robots = world_count * robot_count
                row["robot_steps_per_s_full_graph"] = robots / (row["full_graph_ms"] / 1e3)
                row["robot_steps_per_s_physics"] = robots / (row["physics_ms"] / 1e3)
                row["overhead_vs_physics"] = row["full_graph_ms"] / row["physics_ms"] - 1.0
                row["graph_speedup"] = row["full_eager_ms"] / row["full_graph_ms"]
                row["unstable_worlds"] = env.unstable_world_count
                print({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()}, flush=True)
                rows.append(row)
                del env, kernels_env, loaded
    return rows


def write_markdown(rows: list[dict], path: Path) -> None:
    keys = ["device", "robot_count", "world_count", "physics_ms", "full_graph_ms", "full_eager_ms", "kernels_ms",
            "robot_steps_per_s_full_graph", "overhead_vs_physics", "graph_speedup", "sane"]
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for row in rows:
        cells = []
        for k in keys:
            v = row[k]
            cells.append(f"{v:,.0f}" if k.startswith("robot_steps") else f"{v:.3f}" if isinstance(v, float) else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    path.write_text("\n".join(lines) + "\n")


def run_from_cli(device: str | None, world_counts: list[int] | None, json_path: str) -> None:
    """Entry point of ``decplm bench env``."""
    from decplm.sim.devices import resolve_device

    wp.config.quiet = True
    device = resolve_device(device)
    worlds = world_counts or (DEFAULT_GPU_WORLDS if device.startswith("cuda") else DEFAULT_CPU_WORLDS)
    rows = run(device, worlds, ROBOT_COUNTS, seconds=1.0 if device.startswith("cuda") else 0.5)
    out = Path(json_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"rows": rows, "warp": wp.__version__}, indent=2) + "\n")
    write_markdown(rows, out.with_suffix(".md"))
    print(f"wrote {out} and {out.with_suffix('.md')}")
