"""Environment benchmark: pinch-lift-move control steps per second against world count.

For each robot count (2, 4) and world count it builds the environment on one device and times, after a warm-up,
with the device synchronized before each clock stops:

* ``physics``: the solver's 4 substeps alone (the baseline), graph-captured;
* ``full_graph``: the whole control step (actions, low-level controller, physics, contact sensing, rewards,
  terminations, resets, observations), graph-captured;
* ``full_eager``: the same step launched eagerly;
* ``kernels``: the whole step with the solver switched off (everything that is not physics), graph-captured;
* ``low_level``: the frozen low-level policy alone (locomotion observations, the 3×128 ELU MLP in Warp, leg
  targets), graph-captured: the policy-inference share of the step;
* ``low_level_mlp``: its network alone, graph-captured (the rest of ``low_level`` is assembling its observation
  and writing the leg targets);
* ``actor``: the high-level actor (2×128 ELU MLP in torch) over every robot's observation, as the trainer calls
  it between steps (outside the env step), in a CUDA graph on the GPU and eagerly on the CPU.

The low-level policy has random weights of the trained policy's shape: its cost does not depend on the values.

The solver's cost depends on what it solves: joint targets that jump every step (the action noise of domain
randomization, 0.02 per action) take it about twice the iterations of steady targets. The physics baseline holds
the targets fixed, so ``full_graph`` is timed with the action noise off (the same solver work, so the difference
is the step's own overhead), after ``SETTLE_STEPS`` noiseless steps have let the solver settle from the noisy
ones; ``full_graph_noisy`` is the training condition, noise on.

So every row holds the settled step (``full_graph_ms``) and the training-condition step (``full_graph_noisy_ms``)
of the same env, and their ratio ``training_over_settled`` (the target: ≤ 1.3 at 8,192 × 2). Beside each, the
solver's iterations per substep over the steps timed (``solver_iterations_settled`` / ``_training``: every world's
mean; ``solver_iterations_worst_*``: the worst world's, which a batched GPU solve waits for), counted on the device
(:attr:`~decplm.sim.plm_env.PLMEnvConfig.solver_statistics`). A trainer's own rollouts, where the policy walks and
squeezes, cost more than either: ``decplm bench train`` reports their iterations too.

Robot control steps per second = world_count x robot_count / step time. The overhead is full_graph / physics − 1.
What the steps above solve is two robots standing at the payload, which rests on the ground: the arms' targets are
fixed random offsets, so the pads barely touch it (about 3 N on average, CPU), and the solver converges in about one
iteration a substep once settled. A team that holds the payload costs far more: the ``carry_*`` columns time the
same step while the team carries. The IK reference's zero action (``decplm eval plm --policy reference``) on the
shipped low level pinches, lifts (3-5 s) and moves the payload under the protocol's commands (heights U(0.1, 0.3) m,
velocities U(±0.4)), on a scene of its own. From ``CARRY_START_S`` into the episode ``CARRY_STEPS`` steps are timed
with the action noise on (``carry_noisy_ms``, the training condition) and, after ``CARRY_SETTLE_STEPS`` more with it
off, ``CARRY_STEPS`` without it (``carry_ms``); ``carry_training_over_settled`` is their ratio. What shows that the
team holds the payload: ``carry_lifted_share`` (worlds whose payload ends 5 cm or more above its height 1 s into the
episode), ``carry_pad_contact_share`` (pads pressing it) and ``carry_pad_force_mean`` [N]; and that no world started
over inside the windows: ``carry_episode_time_min_s`` (the youngest episode at the end).

``decplm bench env --device cuda --worlds 256,1024,4096,8192,16384 --json OUT.json`` (Markdown beside it).
"""

from __future__ import annotations

import functools
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import warp as wp

from decplm.benchmark_results import markdown_table, results_writer

DEFAULT_GPU_WORLDS = [256, 1024, 4096, 8192, 16384]
DEFAULT_CPU_WORLDS = [2, 8]
SETTLE_STEPS = 60  # noiseless control steps before the full step is timed (see run)
CARRY_START_S = 6.0  # episode time [s] the carry's timing starts: lifted (3-5 s) and moving (from 5 s)
CARRY_STEPS = 50  # control steps per timed carry window (1 s of episode time)
CARRY_SETTLE_STEPS = 25  # noiseless steps between the carry's noisy and settled windows
LIFTED_HEIGHT = 0.05  # [m] above its height at rest: the payload counts as lifted
REST_TIME_S = 1.0  # episode time [s] the payload's height at rest is read (the pinch lasts until 3 s)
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


def _time_steps(fn, device, steps: int) -> float:
    """Seconds per call of ``fn`` over exactly ``steps`` calls (the carry's windows must end inside the episode)."""
    wp.synchronize_device(device)
    start = time.perf_counter()
    for _ in range(steps):
        fn()
    wp.synchronize_device(device)
    return (time.perf_counter() - start) / steps


def _carry(loaded, world_count: int, robot_count: int, device, solver_config, action_noise_correlation: float) -> dict:
    """The ``carry_*`` columns: the step timed while the IK reference's team carries the payload (module docstring)."""
    from decplm.kernels.commands import CommandSampling
    from decplm.sim.low_level import FrozenLocomotionController
    from decplm.sim.plm_env import ARM_REFERENCE_FIELDS, PLMEnv, PLMEnvConfig
    from decplm.sim.policy_sources import evaluation_context
    from decplm.sim.sweep import low_level_file_label

    context = evaluation_context("reference")
    if context["low_level_policy"]:
        low_level = FrozenLocomotionController.from_checkpoint(context["low_level_policy"], world_count, robot_count, device)
    else:  # a checkout without the shipped policies: the row says so
        low_level = _random_low_level(world_count, robot_count, device)
    env = PLMEnv(loaded, PLMEnvConfig(world_count=world_count, device=device, phase=3, capture_graph=False, solver=solver_config,
                                      sampling=CommandSampling.evaluation(), solver_statistics=True,
                                      **{name: context[name] for name in ARM_REFERENCE_FIELDS}),
                 low_level=low_level)
    env.randomization_config = replace(env.randomization_config, action_noise_correlation=action_noise_correlation)
    env.randomize_model()  # the pads' friction and the payload's mass of a first draw, as an evaluation round starts
    env.actions.zero_()  # the IK reference: the arm on its IK solution, the base holding the contact frame
    step = _graph(env._step, device)  # its warm-up is a step; the capture runs none
    rest_steps = round(REST_TIME_S / env.config.control_dt)
    for _ in range(rest_steps - 1):
        step()
    rest_height = env.team.payload_poses.numpy()[:, 2].copy()  # squeezed, not yet lifted
    for _ in range(round(CARRY_START_S / env.config.control_dt) - rest_steps):
        step()
    path = context["low_level_policy"]
    row = {"carry_low_level": low_level_file_label(path) if path else "random weights"}  # another shipped file says so
    env.reset_solver_iterations()
    row["carry_noisy_ms"] = 1e3 * _time_steps(step, device, CARRY_STEPS)
    counted = env.solver_iterations()
    row["solver_iterations_carry_training"], row["solver_iterations_worst_carry_training"] = counted["mean"], counted["worst"]
    env.randomization_config = replace(env.randomization_config, action_noise_std=0.0)
    step = _graph(env._step, device)
    for _ in range(CARRY_SETTLE_STEPS - 1):  # after the capture's warm-up step
        step()
    env.reset_solver_iterations()
    row["carry_ms"] = 1e3 * _time_steps(step, device, CARRY_STEPS)
    counted = env.solver_iterations()
    row["solver_iterations_carry"], row["solver_iterations_worst_carry"] = counted["mean"], counted["worst"]
    row["carry_training_over_settled"] = row["carry_noisy_ms"] / row["carry_ms"]
    row["robot_steps_per_s_carry"] = world_count * robot_count / (row["carry_ms"] / 1e3)
    row["carry_lifted_share"] = float(np.mean(env.team.payload_poses.numpy()[:, 2] >= rest_height + LIFTED_HEIGHT))
    row["carry_pad_contact_share"] = float(np.mean(env.sensed.in_contact.numpy() > 0))
    row["carry_pad_force_mean"] = float(np.mean(env.sensed.pad_normal_force.numpy()))
    row["carry_episode_time_min_s"] = float(env.episode.episode_time.numpy().min())
    return row


def _random_low_level(world_count: int, robot_count: int, device):
    """A frozen locomotion controller with random weights of the trained policy's shape (54 → 3×128 → 12)."""
    from decplm.kernels import locomotion
    from decplm.sim.low_level import FrozenLocomotionController
    from decplm.sim.policy_weights import MLPWeights

    rng = np.random.default_rng(1)
    sizes = [locomotion.OBSERVATION_SIZE, 128, 128, 128, 12]
    weights = tuple((rng.standard_normal((o, i)) * 0.3 / np.sqrt(i)).astype(np.float32) for i, o in zip(sizes, sizes[1:]))
    biases = tuple(np.zeros(o, dtype=np.float32) for o in sizes[1:])
    mlp = MLPWeights(weights, biases, np.zeros(sizes[0], np.float32), np.ones(sizes[0], np.float32))
    return FrozenLocomotionController(mlp, world_count, robot_count, device)


def _time_actor(observations: wp.array, device: str, seconds: float) -> float:
    """Seconds per forward pass of the high-level actor (2×128 ELU) over every robot's observation."""
    import torch

    x = wp.to_torch(observations).reshape(-1, observations.shape[-1])
    actor = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 128), torch.nn.ELU(), torch.nn.Linear(128, 128),
                                torch.nn.ELU(), torch.nn.Linear(128, 9)).to(x.device)
    out = torch.empty((x.shape[0], 9), device=x.device)

    def forward():
        with torch.no_grad():
            out.copy_(actor(x))

    # The kernel benchmark's capture of a torch callable in a CUDA graph (benchmarks are loaded by path).
    import sys

    kernels = sys.modules.get("decplm_benchmarks_bench_kernels")
    if kernels is None:
        from decplm.cli import _load_benchmark

        kernels = _load_benchmark("bench_kernels")
    fn = kernels._torch_graph(forward) if x.is_cuda else forward
    fn()
    torch.cuda.synchronize() if x.is_cuda else None
    iterations, start = 0, time.perf_counter()
    while iterations < 5 or time.perf_counter() - start < seconds:
        fn()
        iterations += 1
    torch.cuda.synchronize() if x.is_cuda else None
    return (time.perf_counter() - start) / iterations


def _record_solver_iterations(row: dict, condition: str, env) -> None:
    """The solver's iterations per substep over the steps just timed: each world's mean and the worst world's."""
    counted = env.solver_iterations()
    row[f"solver_iterations_{condition}"] = counted["mean"]
    row[f"solver_iterations_worst_{condition}"] = counted["worst"]


def run(device: str, world_counts: list[int], robot_counts: list[int], seconds: float,
        on_row=None, solver: dict | None = None, action_noise_correlation: float = 0.0) -> list[dict]:
    """Time every configuration; ``on_row(rows)`` is called after each (so a cut-short run keeps its rows).

    ``solver`` changes fields of the scene's :class:`~decplm.sim.scene.SolverConfig` (for A/B runs of solver
    settings); the changes are recorded in each row. ``action_noise_correlation`` is the training condition's
    :attr:`~decplm.kernels.randomization.RandomizationConfig.action_noise_correlation` (recorded in each row)."""
    from decplm.sim.devices import device_name
    from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
    from decplm.sim.scene import SolverConfig, load_scene
    from decplm.usd.scene import SceneConfig, write_scene_usd

    solver_config = replace(SolverConfig(), **(solver or {}))

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for robot_count in robot_counts:
            path = write_scene_usd(Path(tmp) / f"scene{robot_count}.usda", SceneConfig(payload="box", robot_count=robot_count))
            for world_count in world_counts:
                row = {"device": device_name(device), "world_count": world_count, "robot_count": robot_count,
                       "action_noise_correlation": action_noise_correlation}
                if solver:
                    row["solver"] = dict(solver)
                loaded = load_scene(path, world_count, device, solver_config)
                rng = np.random.default_rng(0)
                actions = rng.uniform(-0.2, 0.2, size=(world_count, robot_count, 9)).astype(np.float32)
                env = PLMEnv(loaded, PLMEnvConfig(world_count=world_count, device=device, phase=3, capture_graph=False, solver=solver_config,
                                                  solver_statistics=True),
                             low_level=_random_low_level(world_count, robot_count, device))
                env.actions.assign(actions)
                env.randomization_config = replace(env.randomization_config, action_noise_correlation=action_noise_correlation)
                env.reset_solver_iterations()
                row["full_graph_noisy_ms"] = 1e3 * _time(_graph(env._step, device), device, seconds)
                _record_solver_iterations(row, "training", env)
                env.randomization_config = replace(env.randomization_config, action_noise_std=0.0)
                # The full step first: it writes the targets and brings the robots into contact, so the
                # physics-only baseline that follows solves the same kind of states (solver cost depends on them).
                # It is timed only once the jolt of the noise's end has settled: on the CPU (8 worlds) the solver's
                # iterations per substep fall from 4.1 to 1.2 over the first 40 noiseless steps, about what the
                # physics-only loop then needs (1.6), and timing it from the noisy state overstated the overhead.
                full_graph = _graph(env._step, device)
                for _ in range(SETTLE_STEPS):
                    full_graph()
                row["settle_steps"] = SETTLE_STEPS
                env.reset_solver_iterations()
                row["full_graph_ms"] = 1e3 * _time(full_graph, device, seconds)
                _record_solver_iterations(row, "settled", env)
                row["physics_ms"] = 1e3 * _time(_graph(env.step_physics_only, device), device, seconds)
                row["full_eager_ms"] = 1e3 * _time(env._step, device, seconds, min_iterations=3)
                kernels_env = PLMEnv(
                    loaded, PLMEnvConfig(world_count=world_count, device=device, phase=3, capture_graph=False, simulate_physics=False, solver=solver_config),
                    low_level=_random_low_level(world_count, robot_count, device),
                )
                kernels_env.actions.assign(actions)
                kernels_env.randomization_config = env.randomization_config
                row["kernels_ms"] = 1e3 * _time(_graph(kernels_env._step, device), device, seconds)
                row["low_level_ms"] = 1e3 * _time(_graph(functools.partial(env.low_level.compute, env), device), device, seconds)
                # Its network alone (the rest is the observation assembly and the leg targets).
                row["low_level_mlp_ms"] = 1e3 * _time(_graph(env.low_level.policy.evaluate, device), device, seconds)
                row["actor_ms"] = 1e3 * _time_actor(env.observations["policy"], device, seconds)
                finite = bool(np.all(np.isfinite(env.observations["critic"].numpy())))
                row["sane"] = finite and env.unstable_world_count < max(1, world_count // 100)
                robots = world_count * robot_count
                row["robot_steps_per_s_full_graph"] = robots / (row["full_graph_ms"] / 1e3)
                row["robot_steps_per_s_physics"] = robots / (row["physics_ms"] / 1e3)
                row["robot_steps_per_s_training"] = robots / (row["full_graph_noisy_ms"] / 1e3)
                row["training_over_settled"] = row["full_graph_noisy_ms"] / row["full_graph_ms"]
                row["overhead_vs_physics"] = row["full_graph_ms"] / row["physics_ms"] - 1.0
                row["graph_speedup"] = row["full_eager_ms"] / row["full_graph_ms"]
                row["unstable_worlds"] = env.unstable_world_count
                del env, kernels_env, loaded
                # A scene of its own: the envs above have stepped and randomized the model they share.
                row.update(_carry(load_scene(path, world_count, device, solver_config), world_count, robot_count, device,
                                  solver_config, action_noise_correlation))
                print({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()}, flush=True)
                rows.append(row)
                if on_row is not None:
                    on_row(rows)
    return rows


MARKDOWN_KEYS = ["device", "robot_count", "world_count", "solver", "action_noise_correlation", "physics_ms", "full_graph_ms", "full_graph_noisy_ms", "full_eager_ms",
                 "kernels_ms", "low_level_ms", "low_level_mlp_ms", "actor_ms", "robot_steps_per_s_full_graph", "training_over_settled",
                 "solver_iterations_settled", "solver_iterations_worst_settled", "solver_iterations_training", "solver_iterations_worst_training",
                 "overhead_vs_physics", "graph_speedup", "sane", "carry_ms", "carry_noisy_ms", "robot_steps_per_s_carry",
                 "carry_training_over_settled", "solver_iterations_carry", "solver_iterations_worst_carry",
                 "solver_iterations_carry_training", "solver_iterations_worst_carry_training", "carry_lifted_share",
                 "carry_pad_contact_share", "carry_pad_force_mean"]


def run_from_cli(device: str | None, world_counts: list[int] | None, json_path: str, robot_counts: list[int] | None = None,
                 solver: dict | None = None, action_noise_correlation: float = 0.0) -> None:
    """Entry point of ``decplm bench env``."""
    from decplm.sim.devices import resolve_device

    wp.config.quiet = True
    device = resolve_device(device)
    worlds = world_counts or (DEFAULT_GPU_WORLDS if device.startswith("cuda") else DEFAULT_CPU_WORLDS)
    write = results_writer(json_path, lambda rows: markdown_table(rows, MARKDOWN_KEYS), warp=wp.__version__)
    write(run(device, worlds, robot_counts or ROBOT_COUNTS, seconds=1.0 if device.startswith("cuda") else 0.5, on_row=write, solver=solver,
                    action_noise_correlation=action_noise_correlation))
    print(f"wrote {json_path} and its .md table")
