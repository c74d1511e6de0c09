"""Training benchmark: how fast the two trainers learn, in environment steps per second including the updates.

For each task and world count it trains a fresh run for a few iterations in a temporary folder with the task's
own trainer and default configuration (``decplm train locomotion`` / ``decplm train plm`` as they run), drops
the first iterations (kernel compilation, graph capture, the first rollouts' memory), and reports the medians
of what the trainer itself measured per iteration (TensorBoard ``perf/``):

* ``collection_s``: one rollout of ``steps_per_env`` control steps in every world (environment, policy inference,
  storage);
* ``update_s``: the PPO / MAPPO update on that rollout;
* ``env_steps_per_s``: world control steps per second over both, the trainer's throughput. For the
  pinch-lift-move task ``robot_steps_per_s`` multiplies it by the team size (``robot_count``; with several
  team sizes trained together, their mean over the worlds).
* ``wall_env_steps_per_s``: the same from one iteration's TensorBoard event to the next (their wall times and global
  steps): everything a run does between two iterations too (logging, the curriculum, the next rollout's
  randomization), what a training run's wall clock sees.

Where the collection's time goes comes from one more rollout timed part by part after the timed iterations
(:func:`collection_split`): the policy, the env's step as the trainer calls it, the runner's bookkeeping, and the
simulation's own step alone (``sim_step_ms``; for a run in parts, several training payloads or team sizes, each
part's alone too: ``sim_step_part_ms``), so that a gap between the trainer's env step and the simulation's, a large
share outside the env, or a part costing more than its share of the worlds, is seen before a remedy is chosen.

``iteration_s`` is the median over the timed iterations of each one's collection plus update (not the sum of the two
medians), and the wall-clock figure is taken over the same iterations (iteration k's event to k+1's covers all of
iteration k+1), so it can never exceed ``env_steps_per_s``: the gap is what runs outside the two timers.

The locomotion task is one robot per world; the PLM task is ``const+, cf+`` with two robots held in one curriculum
phase (``phase``, 3 by default: the carry, the training condition; the phases differ in commands and payload mass, so in
contacts and solver work) with the frozen low-level policy shipped in ``assets/policies/locomotion.pt`` when present
(else the stance is held, which is recorded in the row). Every row records ``env_steps_per_s``, ``robot_steps_per_s``,
``update_share`` and ``phase`` (None for locomotion, which has none). PLM rows also hold the solver's iterations per
substep over the run's rollouts (``solver_iterations``: every world's mean; ``solver_iterations_worst``: the worst
world's, which a batched GPU solve waits for), the figure that sets the cost of its env steps.
"""

from __future__ import annotations

import math
import statistics
import tempfile
import time
from pathlib import Path

from decplm.benchmark_results import markdown_table, results_writer

# Each trainer at its own default world count on a GPU (``--worlds`` sets one list for both tasks).
DEFAULT_GPU_WORLDS = {"locomotion": [4096], "plm": [2048]}
DEFAULT_CPU_WORLDS = {"locomotion": [16], "plm": [16]}
TASKS = ("locomotion", "plm")
DEFAULT_PLM_PHASE = 3
SHIPPED_LOW_LEVEL = Path(__file__).resolve().parent.parent / "assets" / "policies" / "locomotion.pt"


def _perf_scalars(run_dir: Path) -> dict[str, list[float]]:
    """The ``perf/`` scalars of a run's TensorBoard events, in iteration order, and under ``wall/iteration_s`` the
    wall-clock seconds from each iteration's ``perf/collection_time`` event to the next one's, per iteration (NaN for the
    first, which has none before it)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    values: dict[str, list[float]] = {}
    timeline: list[tuple[float, int]] = []
    for events in sorted(run_dir.glob("events.out.tfevents.*")):
        accumulator = EventAccumulator(str(events), size_guidance={"scalars": 0})
        accumulator.Reload()
        for tag in accumulator.Tags()["scalars"]:
            if tag.startswith("perf/"):
                values.setdefault(tag, []).extend(event.value for event in accumulator.Scalars(tag))
            if tag == "perf/collection_time":
                timeline += [(event.wall_time, event.step) for event in accumulator.Scalars(tag)]
    # The wall seconds of iteration k + 1: event k to event k + 1 (NaN for the
    # first, which has none before it). The benchmark's runs log every iteration.
    values["wall/iteration_s"] = [float("nan")] + [b[0] - a[0] for a, b in zip(timeline, timeline[1:])]
    return values


def _train_locomotion(world_count: int, device: str, iterations: int, run_dir: Path, phase: int, solver: dict | None,
                      plm: dict | None) -> dict:
    from dataclasses import replace

    from decplm.sim.locomotion_env import LocomotionEnv, LocomotionEnvConfig
    from decplm.sim.torch_bridge import TorchVecEnv
    from decplm.train import RunnerConfig, train

    config = replace(RunnerConfig(), max_iterations=iterations, save_interval=10**9)
    env = LocomotionEnv(LocomotionEnvConfig(world_count=world_count), device=device)
    runner = train(TorchVecEnv(env), config, run_dir)
    return {"robot_count": 1, "steps_per_env": config.steps_per_env, "low_level": None, "phase": None,
            **collection_split(runner, env.step)}


def _train_plm(world_count: int, device: str, iterations: int, run_dir: Path, phase: int, solver: dict | None,
               plm: dict | None) -> dict:
    from dataclasses import replace

    from decplm.overrides import apply_overrides
    from decplm.train.plm import PLMTrainingConfig, train_plm
    from decplm.train.plm_task import make_plm_training_env

    config = PLMTrainingConfig(world_count=world_count, low_level_policy=str(SHIPPED_LOW_LEVEL) if SHIPPED_LOW_LEVEL.exists() else None)
    config = replace(config, runner=replace(config.runner, max_iterations=iterations, save_interval=10**9),
                     curriculum=replace(config.curriculum, start_phase=phase, auto_advance=False),
                     env={**config.env, "solver_statistics": True, **({"solver": solver} if solver else {})})
    if plm:
        config = apply_overrides(config, plm, "--plm")
    env = make_plm_training_env(config, device, run_dir)
    runner = train_plm(env, config, run_dir)
    # MAPPO's env is the training wrapper itself: one PLM env, or one a training payload
    sims = [part.plm_env for part in env.parts] if hasattr(env, "parts") else [env.plm_env]
    # The simulation as the trainer steps it (a mixed run's parts one after the other, or overlapped as one graph)
    split = collection_split(runner, env.simulate, parts=[sim.step for sim in sims])
    from decplm.sim.sweep import low_level_file_label

    # The legs the rollouts walked on, as the sweeps name them (locomotion.pt@<SHA-256 prefix>).
    low_level = low_level_file_label(config.low_level_policy) if config.low_level_policy else "stance held"
    counts = [sim.solver_iterations() for sim in sims]
    mean = sum(count["mean"] * sim.world_count for count, sim in zip(counts, sims)) / sum(sim.world_count for sim in sims)
    # Robots a world: the team size, or over several team sizes their mean (robot_steps_per_s counts every robot)
    robots = sum(sim.world_count * sim.robot_count for sim in sims) / sum(sim.world_count for sim in sims)
    return {"robot_count": int(robots) if robots == int(robots) else round(robots, 4),
            "steps_per_env": config.runner.steps_per_env, "low_level": low_level,
            "variant": config.variant.name, "phase": config.curriculum.start_phase,
            "solver_iterations": mean, "solver_iterations_worst": max(count["worst"] for count in counts),
            **({"solver": solver} if solver else {}), **({"plm": plm} if plm else {}), **split}


def collection_split(runner, simulate, parts=()) -> dict:
    """Where a rollout's time goes, from one more rollout of the trained ``runner`` timed part by part
    (:class:`decplm.train.runner.CollectionTimer`: it synchronizes at every boundary, so its parts, not their sum,
    are the figures), and ``simulate()`` (the simulation's own step: every Warp env of the run) alone,
    ``steps_per_env`` times with the rollout's last actions, without the torch side.

    Rows get ``collection_{policy,env,bookkeeping,returns}_ms`` per control step [ms], ``collection_env_share`` (the
    env's part of the four) and ``sim_step_ms`` (``simulate()`` alone [ms]): ``collection_env_ms`` well above
    ``sim_step_ms`` is time spent in the wrappers between the trainer and the simulation, a large policy or
    bookkeeping part time spent in the runner's own small torch operations. With several ``parts`` (one step
    function each: a run's training payloads or team sizes), ``sim_step_part_ms`` is each one's step alone [ms], in
    order: a part's cost against its share of the worlds is what stepping a run in parts costs.
    """
    import torch

    from decplm.train.runner import CollectionTimer

    steps = runner.config.steps_per_env
    runner.collection_timer = timer = CollectionTimer(runner.device)
    try:
        runner.collect()
    finally:
        runner.collection_timer = None
    row = {f"collection_{part}_ms": 1e3 * seconds / steps for part, seconds in timer.seconds.items()}
    row["collection_env_share"] = timer.seconds["env"] / sum(timer.seconds.values())
    with torch.no_grad():
        row["sim_step_ms"] = 1e3 * _seconds_alone(simulate, steps, runner.device) / steps
        if len(parts) > 1:
            row["sim_step_part_ms"] = [1e3 * _seconds_alone(part, steps, runner.device) / steps for part in parts]
    return row


def _seconds_alone(step, count: int, device) -> float:
    """Seconds of ``count`` calls of ``step`` with nothing else queued on the device (synchronized before and after)."""
    from decplm.train.runner import CollectionTimer

    timer = CollectionTimer(device)
    timer.start()
    for _ in range(count):
        step()
    timer.mark("env")
    return timer.seconds["env"]


def run(device: str, world_counts: list[int] | dict[str, list[int]], tasks: tuple[str, ...] = TASKS, iterations: int = 6,
        warmup: int = 2, on_row=None, phase: int = DEFAULT_PLM_PHASE, solver: dict | None = None,
        plm: dict | None = None) -> list[dict]:
    """Train each task for ``warmup + iterations`` iterations per world count; one row per (task, world count).

    ``world_counts`` is one list for every task, or a list per task name; ``phase`` is the PLM task's (held), and
    ``solver`` changes fields of its :class:`~decplm.sim.scene.SolverConfig` and ``plm`` of its
    :class:`~decplm.train.plm.PLMTrainingConfig` (e.g. several ``training_payload``; both recorded in its rows)."""
    from decplm.sim.devices import device_name

    trainers = {"locomotion": _train_locomotion, "plm": _train_plm}
    rows = []
    for task in tasks:
        for world_count in world_counts[task] if isinstance(world_counts, dict) else world_counts:
            with tempfile.TemporaryDirectory() as tmp:
                run_dir = Path(tmp) / "run"
                start = time.perf_counter()
                row = {"device": device_name(device), "task": task, "world_count": world_count}
                row.update(trainers[task](world_count, device, warmup + iterations, run_dir, phase, solver, plm))
                row["wall_s"] = time.perf_counter() - start
                perf = _perf_scalars(run_dir)
            measured = {name: values[warmup:] for name, values in perf.items()}
            if not measured.get("perf/collection_time"):
                logged = len(perf.get("perf/collection_time", []))
                raise RuntimeError(f"{task} at {world_count} worlds logged {logged} iterations, none after the {warmup} "
                                   "warm-up ones (stopped early, e.g. by a SIGTERM the trainer honours?)")
            row["iterations_timed"] = len(measured["perf/collection_time"])
            row["collection_s"] = statistics.median(measured["perf/collection_time"])
            row["update_s"] = statistics.median(measured["perf/update_time"])
            timed = [c + u for c, u in zip(measured["perf/collection_time"], measured["perf/update_time"])]
            row["iteration_s"] = statistics.median(timed)
            steps = world_count * row["steps_per_env"]
            row["env_steps_per_s"] = steps / row["iteration_s"]
            row["robot_steps_per_s"] = row["env_steps_per_s"] * row["robot_count"]
            row["update_share"] = row["update_s"] / row["iteration_s"]
            # the same iterations on the wall clock (each one's interval holds its two timers and what runs between)
            wall = [seconds for seconds in measured["wall/iteration_s"] if not math.isnan(seconds)]
            row["wall_env_steps_per_s"] = steps / statistics.median(wall) if wall else float("nan")
            print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}, flush=True)
            rows.append(row)
            if on_row is not None:
                on_row(rows)
    return rows


MARKDOWN_KEYS = ["device", "task", "phase", "world_count", "robot_count", "solver", "plm", "low_level", "collection_s", "update_s", "env_steps_per_s",
                 "wall_env_steps_per_s", "robot_steps_per_s", "update_share", "collection_env_share", "collection_policy_ms", "collection_env_ms",
                 "collection_bookkeeping_ms", "sim_step_ms", "sim_step_part_ms", "solver_iterations", "solver_iterations_worst", "iterations_timed"]


def run_from_cli(device: str | None, world_counts: list[int] | None, json_path: str, phase: int | None = None,
                 tasks: tuple[str, ...] | None = None, solver: dict | None = None, plm: dict | None = None) -> None:
    """Entry point of ``decplm bench train``."""
    import warp as wp

    from decplm.errors import DecplmError
    from decplm.sim.devices import resolve_device

    if tasks is not None and (not tasks or set(tasks) - set(TASKS)):
        raise DecplmError(f"--tasks takes {' and/or '.join(TASKS)}, comma-separated; got {','.join(tasks) or 'nothing'}")

    wp.config.quiet = True
    device = resolve_device(device)
    worlds = world_counts or (DEFAULT_GPU_WORLDS if device.startswith("cuda") else DEFAULT_CPU_WORLDS)
    write = results_writer(json_path, lambda rows: markdown_table(rows, MARKDOWN_KEYS), warp=wp.__version__)
    write(run(device, worlds, tasks=tasks or TASKS, on_row=write, phase=phase or DEFAULT_PLM_PHASE, solver=solver, plm=plm))
    print(f"wrote {json_path} and its .md table")
