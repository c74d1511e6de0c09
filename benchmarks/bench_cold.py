"""Cold-start benchmark: seconds from a process's start to its first evaluation step and first training iteration,
with an empty Warp kernel cache (targets: ≤ 90 s to the first ``decplm eval plm`` step, ≤ 120 s to the first
``decplm train plm`` iteration on a bare GPU machine).

Each measurement is a fresh Python process (``python bench_cold.py --child ...``) whose Warp kernel cache
(``wp.config.kernel_cache_dir``, set before ``wp.init``), CUDA driver cache (``CUDA_CACHE_PATH``) and contact-set bank
cache (``DECPLM_CONTACT_BANK_CACHE``, which the train job plans its bank into) are new empty folders, so nothing this
machine compiled or planned before is reused and the parent's own caches are untouched. The child runs
the command as ``decplm`` would (``decplm.cli.main``) and stops itself at the first step that finished (the device
synchronized): for ``eval``, the end of the first :meth:`decplm.sim.plm_env.PLMEnv.step`; for ``train``, the end of the
first iteration (collection and update, when the trainer logs it). The clock starts in the parent just before the
child is spawned, so interpreter start-up and imports count, as they do for a person typing the command.

By default the package's shipped kernels (:mod:`decplm.sim.kernel_archive`) seed the empty cache, as they would on
any fresh machine (``kernels: shipped``); ``--kernels shipped,compiled`` also times each job with them turned off
(``DECPLM_SHIPPED_KERNELS=0``: everything compiles, the cold start of an unshipped architecture). Each shipped-kernel job is
then run again with the cache it just filled (``warm_s``): the difference is what compilation still costs.
The child also counts the Warp modules it loaded that were not loaded yet (``module_loads``, each a (module, block
size) variant) and the seconds spent in those loads (``module_load_s``: code generation, compilation and loading,
summed over the threads that load modules in parallel, so it may exceed the wall time), and when its first env step
ended (``cold_env_step_s``, ``warm_env_step_s``: for the train job, what comes after it is the rest of the first
collection and the first update, the PPO side).

``decplm bench cold --device cuda --json OUT.json [--robots 2,3,...] [--worlds N] [--kernels shipped,compiled] [--tasks eval,train]``
(Markdown beside it).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from decplm.benchmark_results import markdown_table, results_writer

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_POLICY = ROOT / "assets" / "policies" / "high_level.pt"
DEFAULT_LOW_LEVEL = ROOT / "assets" / "policies" / "locomotion.pt"
JOBS = ("eval", "train")
TRAIN_PHASE = 3  # the carry: the training condition


def job_arguments(job: str, device: str, robot_count: int, world_count: int | None, work: Path) -> list[str]:
    """The ``decplm`` command line a job runs (its outputs written under ``work``)."""
    worlds = ["--worlds", str(world_count)] if world_count else []
    if job == "eval":
        episodes = str(world_count) if world_count else "500"  # one round of episodes at the evaluation's world count
        return ["eval", "plm", "--policy", str(DEFAULT_POLICY), "--payload", "box", "--robots", str(robot_count),
                "--episodes", episodes, *worlds, "--device", device, "--json", str(work / "eval.json")]
    if job == "train":
        low_level = ["--low-level", str(DEFAULT_LOW_LEVEL)] if DEFAULT_LOW_LEVEL.exists() else []
        return ["train", "plm", "--robots", str(robot_count), "--phase", str(TRAIN_PHASE), *worlds, "--iterations", "2",
                "--device", device, "--out", str(work / "run"), *low_level]
    raise ValueError(f"unknown job {job!r}: expected one of {', '.join(JOBS)}")


def measure(job: str, device: str, robot_count: int, world_count: int | None, cache: Path, timeout_s: float,
            kernels: str = "shipped") -> dict:
    """Run one job in a child process with ``cache`` as its Warp, CUDA and contact-bank caches (the Warp cache seeded by
    the shipped kernels unless ``kernels`` is ``compiled``); what the child reported, with ``first_s`` and
    ``first_env_step_s``, the seconds from just before the child was spawned to the end of its first step and of its
    first env step."""
    with tempfile.TemporaryDirectory() as work:
        report = Path(work) / "report.json"
        env = {**os.environ, "CUDA_CACHE_PATH": str(cache / "cuda"), "DECPLM_CONTACT_BANK_CACHE": str(cache / "contact_banks"),
               "PYTHONPATH": os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]),
               "DECPLM_SHIPPED_KERNELS": "0" if kernels == "compiled" else "1"}
        command = [sys.executable, str(Path(__file__).resolve()), "--child", job, "--cache", str(cache / "warp"),
                   "--report", str(report), "--", *job_arguments(job, device, robot_count, world_count, Path(work))]
        start = time.time()
        result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=timeout_s)
        if not report.exists():
            tail = "\n".join((result.stdout + result.stderr).strip().splitlines()[-15:])
            raise RuntimeError(f"cold-start {job} with {robot_count} robots exited {result.returncode} before its first "
                               f"step:\n{tail}")
        data = json.loads(report.read_text())
    data["first_s"] = data.pop("first_step_time") - start
    data["first_env_step_s"] = data.pop("first_env_step_time") - start
    return data


def run(device: str, robot_counts: list[int], world_count: int | None = None, jobs: tuple[str, ...] = JOBS,
        timeout_s: float = 1800.0, on_row=None, kernels: tuple[str, ...] = ("shipped",)) -> list[dict]:
    """For each job, team size and kernel source, a cold run (empty caches), then for the shipped kernels a warm one
    (the caches it filled)."""
    from decplm.sim.devices import device_name

    rows = []
    for job in jobs:
        for robot_count in robot_counts:
            for source in kernels:
                with tempfile.TemporaryDirectory(prefix="decplm-cold-") as cache_dir:
                    cache = Path(cache_dir)
                    cold = measure(job, device, robot_count, world_count, cache, timeout_s, source)
                    cached = sum(1 for _ in (cache / "warp").rglob("*.meta"))
                    warm = measure(job, device, robot_count, world_count, cache, timeout_s) if source == "shipped" else None
                row = {"device": device_name(device), "job": job, "robot_count": robot_count, "world_count": world_count,
                       "phase": TRAIN_PHASE if job == "train" else None, "kernels": source, "cold_s": cold["first_s"],
                       "cold_env_step_s": cold["first_env_step_s"], "warm_env_step_s": warm["first_env_step_s"] if warm else None,
                       "warm_s": warm["first_s"] if warm else None,
                       "compile_s": cold["first_s"] - warm["first_s"] if warm else None,
                       "module_loads": cold["module_loads"], "module_load_s": cold["module_load_s"],
                       "warm_module_load_s": warm["module_load_s"] if warm else None, "cached_modules": cached,
                       "warp": cold["warp"], "command": "decplm " + " ".join(cold["argv"])}
                print({k: (round(v, 2) if isinstance(v, float) else v) for k, v in row.items()}, flush=True)
                rows.append(row)
                if on_row is not None:
                    on_row(rows)
    return rows


MARKDOWN_KEYS = ["device", "job", "robot_count", "world_count", "kernels", "cold_s", "warm_s", "compile_s", "cold_env_step_s",
                 "warm_env_step_s", "module_loads", "module_load_s", "cached_modules"]


def run_from_cli(device: str | None, world_counts: list[int] | None, json_path: str, robot_counts: list[int] | None = None,
                 kernels: tuple[str, ...] | None = None, jobs: tuple[str, ...] | None = None) -> None:
    """Entry point of ``decplm bench cold`` (``--worlds`` takes one count, used by both jobs)."""
    import warp as wp

    from decplm.errors import DecplmError
    from decplm.sim.devices import resolve_device

    if world_counts and len(world_counts) > 1:
        raise DecplmError(f"'decplm bench cold' takes one world count, got {','.join(map(str, world_counts))}")
    wp.config.quiet = True
    device = resolve_device(device)
    write = results_writer(json_path, lambda rows: markdown_table(rows, MARKDOWN_KEYS), warp=wp.__version__)
    if jobs is not None and (not jobs or set(jobs) - set(JOBS)):
        raise DecplmError(f"--tasks takes {' and/or '.join(JOBS)}, got {','.join(jobs) or 'nothing'}")
    write(run(device, robot_counts or [2], world_counts[0] if world_counts else None, jobs=jobs or JOBS, on_row=write,
              kernels=kernels or ("shipped",)))
    print(f"wrote {json_path} and its .md table")


# ------------------------------------------------------------------------------------------------------------------
# the child process
# ------------------------------------------------------------------------------------------------------------------


def _child(job: str, cache: str, report: str, argv: list[str]) -> None:
    """Run ``decplm argv`` with ``cache`` as the Warp kernel cache; at the end of the first step, write the report and
    leave at once (``os._exit``: the rest of the command is not part of the measurement)."""
    import warp as wp

    wp.config.kernel_cache_dir = cache  # before wp.init: the cache is chosen there
    import threading

    from warp._src import context as warp_context

    loads, lock = {"count": 0, "seconds": 0.0}, threading.Lock()  # modules may load on several threads at once
    load = warp_context.Module.load

    def timed_load(self, device, block_dim=None, *args, **kwargs):
        resolved = warp_context.runtime.get_device(device) if warp_context.runtime else None
        key = (getattr(resolved, "context", None), block_dim if block_dim is not None else self.options["block_dim"])
        if key in self.execs:
            return load(self, device, block_dim, *args, **kwargs)
        start = time.perf_counter()
        try:
            return load(self, device, block_dim, *args, **kwargs)
        finally:
            with lock:
                loads["count"] += 1
                loads["seconds"] += time.perf_counter() - start

    warp_context.Module.load = timed_load

    env_step_times: list[float] = []  # the end of the first env step (the train job's collection goes on after it)

    def finish() -> None:
        wp.synchronize()
        now = time.time()
        Path(report).write_text(json.dumps({"first_step_time": now, "first_env_step_time": (env_step_times or [now])[0],
                                            "module_loads": loads["count"],
                                            "module_load_s": loads["seconds"], "warp": wp.__version__, "argv": argv,
                                            "kernel_cache_dir": wp.config.kernel_cache_dir}))
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)

    from decplm.sim.plm_env import PLMEnv

    step = PLMEnv.step

    def first_step(self, *args, **kwargs):
        out = step(self, *args, **kwargs)
        if not env_step_times:
            wp.synchronize()
            env_step_times.append(time.time())
        if job == "eval":
            finish()
        return out

    PLMEnv.step = first_step
    if job == "train":
        from decplm.train.runner import Runner

        scalars = Runner._scalars

        def first_iteration(self, *args, **kwargs):  # called once per iteration, after its update
            scalars(self, *args, **kwargs)
            finish()

        Runner._scalars = first_iteration
    from decplm.cli import main

    code = main(argv)
    raise SystemExit(f"decplm {' '.join(argv)} ended ({code}) before its first step")


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--child", choices=JOBS, required=True)
    parser.add_argument("--cache", required=True)
    parser.add_argument("--report", required=True)
    parser.add_argument("argv", nargs=argparse.REMAINDER)
    args = parser.parse_args()
    _child(args.child, args.cache, args.report, args.argv[1:] if args.argv[:1] == ["--"] else args.argv)
