"""The ``decplm`` command line.

This is the only module that parses arguments. Every verb turns its arguments into config objects and
calls library code; errors a user can fix (bad input) are raised as :class:`decplm.errors.DecplmError`
and printed as one line with a non-zero exit.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import re
import sys
from collections.abc import Callable
from pathlib import Path

from decplm.errors import DecplmError
from decplm.overrides import (
    LOCOMOTION_OVERRIDE_KEYS,  # noqa: F401 (tests read it here)
    eval_episode_length,
)

# What a named policy is and what its training decided live in decplm.sim.policy_sources (light to import); the
# underscored names are the ones tests and scripts have read here. The commands' logic is in the package (a run's
# configs: decplm.train.locomotion_task and decplm.train.plm_task; override files: decplm.overrides).
from decplm.sim.policy_sources import SHIPPED_POLICIES  # noqa: F401
from decplm.sim.policy_sources import evaluation_context as _evaluation_context
from decplm.sim.policy_sources import make_plm_policy as _make_plm_policy
from decplm.sim.policy_sources import policy_training_context as _policy_training_context  # noqa: F401

PAYLOAD_KINDS = ("box", "log", "barrel", "couch")
MESH_HELP = "a mesh file (.obj .stl .ply .off .glb .gltf, in metres, z up; needs --mass)"
CONTACT_HEIGHT_HELP = "height of every pad above the ground [m] (default: the payload's mid-height within the pads' reach)"


DEMO_ANIMATION_FPS = 6.25  # the demo's GIF: a frame every 8 control steps keeps it near half a megabyte
_LOCOMOTION_CONDITIONS = ("undisturbed", "disturbed", "pinch_load")  # decplm.sim.locomotion_env.LOCOMOTION_EVAL_CONDITIONS


def _names_among(choices: tuple[str, ...]) -> Callable[[str], tuple[str, ...]]:
    """An argument type: a comma-separated list of distinct names, each one of ``choices``, as a tuple."""

    def parse(text: str) -> tuple[str, ...]:
        names = tuple(name.strip() for name in text.split(",") if name.strip())
        if not names or any(name not in choices for name in names) or len(set(names)) != len(names):
            raise argparse.ArgumentTypeError(f"expected distinct names among {', '.join(choices)}, got {text!r}")
        return names

    return parse


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds, got {text!r}")
    return value


TIME_LIMIT_HELP = ("stop before SECONDS from the command's start: when the next iteration and its checkpoint would not end "
                   "before it, save checkpoints/last.pt and exit 0; --resume RUN continues at the next iteration "
                   "(for a cluster queue's or a rented GPU's time limit)")


def _positive_int(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {value}")
    return value


def _device(text: str) -> str:
    """``--device``: ``cpu``, ``cuda`` or ``cuda:N`` (whether it exists is checked before the command runs)."""
    if text in ("cpu", "cuda") or re.fullmatch(r"cuda:\d+", text):
        return text
    raise argparse.ArgumentTypeError(f"expected cpu, cuda or cuda:N, got {text!r}")


def _usd_output(text: str) -> str:
    """A USD file to write: its suffix picks USD's file format, so it must be one USD knows."""
    if Path(text).suffix.lower() not in (".usda", ".usdc", ".usd"):
        raise argparse.ArgumentTypeError(f"expected a .usda, .usdc or .usd path, got {text!r}")
    return text


def _animation_output(text: str) -> str:
    """An animation to write: a .gif, or an .mp4 where ffmpeg is installed (checked before any episode runs)."""
    from decplm.sim.animation import check_animation_path

    try:
        check_animation_path(text)
    except DecplmError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc
    return text


def _up_axis(text: str) -> str:
    """``--up``: an axis, ``x``, ``y`` or ``z`` with an optional sign (``+z`` and ``z`` are the same)."""
    axis = text if text[:1] in "+-" else f"+{text}"
    if axis not in ("+x", "-x", "+y", "-y", "+z", "-z"):
        raise argparse.ArgumentTypeError(f"expected x, y or z with an optional sign (e.g. y, -z), got {text!r}")
    return axis


def _ood_payload(text: str) -> tuple[str, int, float | None]:
    """``--ood-payload``: ``FILE:ROBOTS`` or ``FILE:ROBOTS:KG`` (a mesh file needs the mass)."""
    parts = text.rsplit(":", 2)
    try:
        if len(parts) == 3 and parts[1].isdigit():
            return parts[0], int(parts[1]), float(parts[2])
        path, robots = text.rsplit(":", 1)
        return path, int(robots), None
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected FILE:ROBOTS or FILE:ROBOTS:KG, got {text!r}") from exc


def _int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:  # pragma: no cover - argparse reports it
        raise argparse.ArgumentTypeError(f"expected a comma-separated list of integers, got {text!r}") from exc
    if not values or any(v <= 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return values


# ----------------------------------------------------------------------------------------------------
# author
# ----------------------------------------------------------------------------------------------------


def _cmd_author_robot(args: argparse.Namespace) -> None:
    from decplm.usd.robot import RobotConfig, write_robot_usd

    path = write_robot_usd(args.output, RobotConfig(arm_preset=args.arm))
    print(f"wrote {path}")


def _cmd_author_payload(args: argparse.Namespace) -> None:
    from decplm.usd.payload import make_payload, write_payload_usd

    if args.mesh:
        from decplm.usd.mesh_payload import MeshPayloadConfig, read_mesh_payload

        if args.size:
            raise DecplmError("--size applies to a built-in box, not to a mesh (its size is the mesh's)")
        payload = read_mesh_payload(args.mesh, args.mass, MeshPayloadConfig(unit=args.unit, up_axis=args.up_axis))
    else:
        payload = make_payload(args.kind, size=tuple(args.size) if args.size else None, mass=args.mass)
    path = write_payload_usd(args.output, payload)
    print(f"wrote {path}  ({payload.describe()}, {len(payload.shapes)} collision shape{'s' if len(payload.shapes) != 1 else ''})")


def _cmd_author_scene(args: argparse.Namespace) -> None:
    from decplm.usd.scene import SceneConfig, write_scene_usd

    config = SceneConfig(
        payload=args.payload, robot_count=args.robots, mass=args.mass, seed=args.seed, arm_preset=args.arm, contact_height=args.contact_height
    )
    path = write_scene_usd(args.output, config)
    print(f"wrote {path}")


# ----------------------------------------------------------------------------------------------------
# locomotion
# ----------------------------------------------------------------------------------------------------


def _run_training(args: argparse.Namespace, train) -> None:
    """``train(args, context)`` in this process (``context`` None), or with ``--distributed`` in the process group
    torchrun started (a DistributedContext; one GPU per process: "cuda" or "cuda:N" becomes cuda:<local rank>)."""
    from decplm.train.distributed import distributed_process_group, launched_by_torchrun

    if launched_by_torchrun() and not args.distributed:
        raise DecplmError("started by torchrun with several processes: add --distributed (else each trains alone)")
    if not args.distributed:
        train(args, None)
        return
    from decplm.sim.scene import default_device

    device = args.device or default_device()
    with distributed_process_group("cuda" if device.startswith("cuda") else device) as context:
        train(args, context)


def _cmd_train_locomotion(args: argparse.Namespace) -> None:
    _run_training(args, _train_locomotion)


def _train_locomotion(args: argparse.Namespace, context) -> None:
    """``train locomotion`` in this process; ``context`` (a DistributedContext) when several processes train."""
    from decplm.train.distributed import DistributedContext
    from decplm.train.locomotion_task import start_locomotion_run, train_locomotion_run

    context = context or DistributedContext()
    run = start_locomotion_run(device=args.device, worlds=args.worlds, iterations=args.iterations, resume=args.resume,
                               out=args.out, context=context)
    if context.is_main:
        processes = f" x {context.process_count} processes" if context.enabled else ""
        print(f"decplm: training locomotion on {run.device}, {run.env_config.world_count} worlds{processes}, run dir {run.run_dir}")
    last = train_locomotion_run(run, context, time_limit_s=args.time_limit, time_limit_start=COMMAND_START)
    if context.is_main:
        print(f"wrote {last}")


def _carry_check_episodes(args: argparse.Namespace) -> int | None:
    """``--carry-check``'s episodes: its own number, ``--episodes`` when given bare, None when absent."""
    if args.carry_check is None:
        return None
    return args.carry_check or args.episodes


def _cmd_eval_locomotion(args: argparse.Namespace) -> None:
    import json

    from decplm.train.locomotion_task import evaluate_locomotion_checkpoint

    conditions = args.conditions
    report = evaluate_locomotion_checkpoint(args.policy, episodes=args.episodes, seed=args.seed, device=args.device,
                                            conditions=conditions, walk_check=args.walk_check, diagnose_falls=args.diagnose_falls,
                                            carry_check=_carry_check_episodes(args))
    if report["env_config"] != "defaults":
        print(f"decplm: evaluated under the run's env config, {report['env_config']} (its disturbances and pinch "
              "load); a copy of the checkpoint outside its run directory is evaluated under the defaults")
    if args.walk_check:
        for name, row in ((n, report["walk_check"][n]) for n in ("forward", "stand")):
            print(f"walk check, {name}: distance {row['distance']} m, fell {row['fell']}, base height {row['base_height']} m, "
                  f"hips off nominal {row['hip_offset']} rad")
    if "carry_check" in report:
        row = report["carry_check"]
        forces = ", ".join(f"{f:.1f}" for f in row["normal_force_per_robot"])
        print(f"carry check (the IK reference on the 2-robot box, {row['episodes']} episodes): drop_rate "
              f"{row['drop_rate']:.1f} %, fall_rate {row['fall_rate']:.1f} %, never lifted {row['never_lifted_episodes']}, "
              f"pad force per robot [{forces}] N")
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    for condition, name, row in ((c, n, r) for c in conditions for n, r in report[c]["command_sets"].items()):
        print(f"{condition} {name}: lin_vel_error {row['lin_vel_error']:.3f} m/s, ang_vel_error {row['ang_vel_error']:.3f} rad/s, "
              f"fall_rate {row['fall_rate']:.1f} %")
    for condition in (c for c in conditions if "falls" in report[c]):
        by_load = report[condition]["falls"].get("by_pinch_load", {}).get("back")
        if by_load:
            split = ", ".join(f"{r['range'][0]:g}-{r['range'][1]:g} N: {r['falls']}/{r['episodes']}" for r in by_load)
            print(f"{condition} falls by the pinch load's push back: {split}")
    print(f"wrote {out}")


# ----------------------------------------------------------------------------------------------------
# pinch-lift-move training
# ----------------------------------------------------------------------------------------------------


def _cmd_train_plm(args: argparse.Namespace) -> None:
    _run_training(args, _train_plm)


def _train_plm(args: argparse.Namespace, context) -> None:
    """``train plm`` in this process; ``context`` (a DistributedContext) when several processes train."""
    from decplm.train.distributed import DistributedContext
    from decplm.train.plm_task import start_plm_run, train_plm_run

    context = context or DistributedContext()
    run = start_plm_run(
        device=args.device, variant=args.variant, robot_count=args.robots, baseline=args.baseline, seed=args.seed,
        phase=None if args.phase == "auto" else int(args.phase), low_level=args.low_level, worlds=args.worlds,
        iterations=args.iterations, resume=args.resume, init=args.init, init_noise=args.init_noise, out=args.out,
        context=context,
    )
    if context.is_main:
        config, processes = run.config, f" x {context.process_count} processes" if context.enabled else ""
        print(
            f"decplm: training PLM ({config.baseline}, {config.variant.name}, {config.robot_count} robots) on {run.device}, "
            f"{config.world_count} worlds{processes}, phase {args.phase if not args.resume else 'as saved'}, run dir {run.run_dir}"
        )
    last = train_plm_run(run, context, init_noise=args.init_noise, time_limit_s=args.time_limit, time_limit_start=COMMAND_START)
    if context.is_main:
        print(f"wrote {last}")


# ----------------------------------------------------------------------------------------------------
# pinch-lift-move evaluation, sweeps, export and the demo
# ----------------------------------------------------------------------------------------------------


class _NativeStdoutSilenced:
    """Sends file descriptor 1 to /dev/null while a rollout runs: MuJoCo-Warp's kernels ``printf`` solver
    iteration warnings straight to it, one per substep, which would bury the progress bar (on stderr)."""

    def __enter__(self):
        sys.stdout.flush()
        self._saved = os.dup(1)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.close(devnull)
        return self

    def __exit__(self, *exc) -> None:
        import warp as wp

        wp.synchronize()
        sys.stdout.flush()
        os.dup2(self._saved, 1)
        os.close(self._saved)


def _quiet_warp() -> None:
    import warp as wp

    wp.config.quiet = True
    if hasattr(wp, "LOG_WARNING"):  # Warp >= 1.19 reports module loads at INFO level
        wp.config.log_level = wp.LOG_WARNING


def _run_plm_evaluation(config, policy, *, replay: bool, work_dir=None, description: str = "eval"):
    """Build the env, run the protocol behind a progress bar; returns the result."""
    import dataclasses
    import math

    from tqdm import tqdm

    from decplm.sim.evaluation import evaluate_plm, make_evaluation_env, resolve_scene

    if (episode_length := eval_episode_length()) is not None:
        config = dataclasses.replace(config, episode_length=episode_length)
    scene = resolve_scene(config, work_dir)
    env = make_evaluation_env(scene, config)
    steps = int(round(min(config.episode_length, env.config.episode_length) / env.config.control_dt))
    total = math.ceil(config.episodes / env.world_count) * steps
    print(f"decplm: {description}: {policy.name} on {scene.payload} ({scene.mass:g} kg), {scene.robot_count} robots, "
          f"{config.episodes} episodes in {env.world_count} worlds on {env.device}")
    with tqdm(total=total, unit="step", desc=description, file=sys.stderr) as bar, _NativeStdoutSilenced():
        result = evaluate_plm(config, policy, record_replay=replay, progress=bar.update, env=env, scene=scene)
    return result


def _print_plm_summary(summary: dict) -> None:
    forces = ", ".join(f"{f:.1f}" for f in summary["normal_force_per_robot"])
    print(
        f"lin_vel_error {summary['lin_vel_error']:.3f} m/s, ang_vel_error {summary['ang_vel_error']:.3f} rad/s, "
        f"height_error {summary['height_error']:.3f} m, drop_rate {summary['drop_rate']:.1f} %, "
        f"fall_rate {summary['fall_rate']:.1f} % ({summary['fallen_episodes']} with a fall, "
        f"{summary['robot_contact_episodes']} with robots touching), normal force per robot [{forces}] N"
    )
    if math.isfinite(summary.get("least_robot_gap", math.nan)):
        print(f"least distance between two robots' legs: {summary['least_robot_gap']:.3f} m (the median episode's)")
    if (loss := summary.get("robot_loss")) is not None:
        print(f"robot lost at {loss['time']:g} s in {loss['lost_episodes']} of {summary['episodes']} episodes "
              f"(per robot index: {', '.join(map(str, loss['lost_per_robot']))}); its falls and contacts are not counted")


def _write_replay(result, path: Path, title: str) -> tuple[Path, Path]:
    from decplm.sim.replay import write_result_replay

    return write_result_replay(result, path, title)


def _cmd_eval_plm(args: argparse.Namespace) -> None:
    import json

    from decplm.provenance import git_commit
    from decplm.sim.evaluation import EvaluationConfig, arm_reference_overrides, reference_gains, report
    from decplm.sim.scene import solver_overrides

    _quiet_warp()
    policy = _make_plm_policy(args.policy)
    context = _evaluation_context(args.policy, args.low_level)
    context.update(reference_gains(args.policy, args.reference_hold_gain, args.reference_feedforward,
                                   args.reference_tangential_hold_gain))
    context.update(arm_reference_overrides(args.arm_reference))
    config = EvaluationConfig(
        payload=args.payload, robot_count=args.robots, mass=args.mass, episodes=args.episodes, world_count=args.worlds,
        seed=args.seed, device=args.device, contact_height=args.contact_height, robot_loss_time=args.lose_robot,
        solver=solver_overrides(args.solver) or None, **context,
    )
    result = _run_plm_evaluation(config, policy, replay=bool(args.replay or args.animate))
    metrics = report(result, git_commit())
    if args.diagnose:
        from decplm.sim.evaluation_diagnosis import diagnose

        metrics["diagnosis"] = diagnose(result, config.windows, args.diagnose)
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(metrics, indent=2) + "\n")
    _print_plm_summary(result.summary)
    print(f"wrote {out}")
    if args.replay:
        usd, png = _write_replay(result, Path(args.replay), f"{policy.name}, {result.summary['payload']}, {result.summary['robots']} robots")
        print(f"wrote {usd} and {png}")
    if args.animate:
        from decplm.sim.animation import write_animation_from_result

        title = f"{policy.name}, {result.summary['payload']}, {result.summary['robots']} robots"
        print(f"wrote {write_animation_from_result(args.animate, result, title=title)}")


def _float_list(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a comma-separated list of numbers, got {text!r}") from exc
    if not values or any(not v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected positive numbers, got {text!r}")
    return values


_DIAGNOSES = ("drops", "tracking")  # decplm.sim.evaluation_diagnosis.DIAGNOSES


def _policy_pair(text: str) -> tuple[str, str]:
    """``NAME=POLICY`` (split at the first ``=``), or a bare ``POLICY`` named after itself."""
    name, _, spec = text.partition("=") if "=" in text else (text, "", text)
    if not name.strip() or not spec.strip():
        raise argparse.ArgumentTypeError(f"expected NAME=POLICY, got {text!r}")
    return name.strip(), spec.strip()


def _add_eval(text: str) -> tuple[str, str]:
    part, sep, path = text.partition("=")
    if not sep or not part or not path:
        raise argparse.ArgumentTypeError(f"expected PART=JSON (e.g. team=runs/box10.json), got {text!r}")
    return part.strip(), path


def _cmd_sweep(args: argparse.Namespace) -> None:
    from tqdm import tqdm

    from decplm import time_limit
    from decplm.provenance import git_commit
    from decplm.sim.evaluation import arm_reference_overrides, reference_gains
    from decplm.sim.scene import solver_overrides
    from decplm.sim.sweep import (
        SweepConfig,
        add_evaluations,
        check_sweep,
        expected_arm_references,
        expected_low_levels,
        pending_jobs,
        run_sweep,
        skipped_jobs,
        write_sweep_outputs,
    )

    _quiet_warp()
    out = Path(args.out)
    if not args.plot_only or args.add_evals:
        config = SweepConfig(
            policies=tuple(args.policies or [("scripted", "scripted")]), parts=tuple(p.strip() for p in args.parts.split(",") if p.strip()),
            team_sizes=tuple(args.robots), masses=tuple(args.masses), mass_team_sizes=tuple(args.mass_robots),
            episodes=args.episodes, world_count=args.worlds, seed=args.seed, device=args.device,
            episode_length=eval_episode_length(14.0), contact_height=args.contact_height,
            ood_files=tuple(args.ood_files), lose_team_sizes=tuple(args.lose_robots), lose_time=args.lose_robot,
            solver=solver_overrides(args.solver) or None, batch_jobs=not args.separate_jobs,
        )
        gains = reference_gains("reference", args.reference_hold_gain, args.reference_feedforward, args.reference_tangential_hold_gain)
        context = check_sweep(config, args.low_level, gains, arm_reference_overrides(args.arm_reference))
        out.mkdir(parents=True, exist_ok=True)
        for (_, path), row in zip(args.add_evals, add_evaluations(config, out / "sweep.csv", args.add_evals, context)):
            print(f"decplm: sweep: added {path} as the {row['part']} row of {row['policy']}, {row['payload']}, "
                  f"{row['robots']} robots, {row['mass']:g} kg")
    if not args.plot_only:
        def pending():
            return pending_jobs(config, out / "sweep.csv", expected_low_levels(config, context), expected_arm_references(config, context))

        jobs = pending()
        for line in skipped_jobs(config):
            print(f"decplm: sweep: {line}")
        print(f"decplm: sweep: {len(jobs)} jobs to run ({args.episodes} episodes each), results in {out / 'sweep.csv'}")
        with tqdm(total=len(jobs), unit="job", desc="sweep", file=sys.stderr) as bar, _NativeStdoutSilenced():
            def on_job(batch, done, total):
                bar.update(done - bar.n)
                job, more = batch[0], f" (+{len(batch) - 1} together)" if len(batch) > 1 else ""
                bar.set_postfix_str(f"{job['part']} {job['policy']} {job['payload']} N={job['robots']} m={job['mass'] or 'own'}{more}")

            limit = None if args.time_limit is None else time_limit.TimeLimit(args.time_limit, start=COMMAND_START)
            run_sweep(config, out, lambda name, spec: _make_plm_policy(spec), commit=git_commit(), on_job=on_job,
                      training_context=context, time_limit=limit)
            bar.update(len(jobs) - len(pending()) - bar.n)  # the jobs done: short of all where the time limit stopped it
    if not (out / "sweep.csv").exists():
        raise DecplmError(f"no sweep results in {out / 'sweep.csv'}")
    for path in write_sweep_outputs(out / "sweep.csv", out):
        print(f"wrote {path}")


def _cmd_report(args: argparse.Namespace) -> None:
    from decplm.sim.report import write_report

    parts = tuple(p.strip() for p in args.parts.split(",") if p.strip()) if args.parts else None
    report = write_report(args.csvs, args.out, parts)
    for line in report.skipped:
        print(f"decplm: report: skipped {line}")
    for path in report.files:
        print(f"wrote {path}")


def _cmd_export(args: argparse.Namespace) -> None:
    if args.weights_only and not args.checkpoint:
        raise DecplmError("--weights-only says what --checkpoint writes: give --checkpoint OUT.pt too")
    from decplm.train.export import export_policies, write_shipping_checkpoint

    checkpoint, exported = export_policies(args.policy, args.onnx, args.low_level)
    for path, sidecar in exported:
        print(f"wrote {path} ({sidecar['kind']}: observation ({sidecar['observation_size']},) -> action "
              f"({sidecar['action_size']},), onnxruntime vs torch max |diff| {sidecar['onnx_vs_torch_max_abs_difference']:.2g})")
    if args.checkpoint:
        what = write_shipping_checkpoint(checkpoint, args.checkpoint, weights_only=args.weights_only)
        print(f"wrote {args.checkpoint} (the checkpoint without its pending episodes, {what}, "
              f"{Path(args.checkpoint).stat().st_size / 1e6:.2f} MB)")


def _cmd_demo(args: argparse.Namespace) -> None:
    import json
    import time

    from decplm.provenance import git_commit
    from decplm.sim.evaluation import EvaluationConfig, report
    from decplm.sim.policy_sources import demo_team
    from decplm.sim.replay import plot_episode

    _quiet_warp()
    start = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    policy, context, note = demo_team(args.policy)
    if note:
        print(note)
    config = EvaluationConfig(
        payload=args.payload, robot_count=2, mass=args.mass, episodes=args.episodes, world_count=args.worlds, seed=args.seed,
        device=args.device, **context,
    )
    result = _run_plm_evaluation(config, policy, replay=True, work_dir=out, description="demo")
    (out / "metrics.json").write_text(json.dumps(report(result, git_commit()), indent=2) + "\n")
    _print_plm_summary(result.summary)
    title = f"{Path(policy.name).name}, {result.summary['payload']}, 2 robots"  # the file, not where it sits
    usd, png = _write_replay(result, out / "replay.usda", title)
    plot = plot_episode(result.traces, 0, out / "episode.png", title=f"{title}: episode 0")
    written = [out / "metrics.json", usd, png, plot]
    if args.animate:
        from decplm.sim.animation import write_animation_from_result

        written.append(write_animation_from_result(out / "episode.gif", result, title=title, fps=DEMO_ANIMATION_FPS))
    for path in written:
        print(f"wrote {path}")
    print(f"decplm: demo done in {time.perf_counter() - start:.0f} s")


def _load_benchmark(name: str):
    """Benchmarks live in the source tree's ``benchmarks/`` folder, beside the package."""
    path = Path(__file__).resolve().parent.parent / "benchmarks" / f"{name}.py"
    if not path.exists():
        raise DecplmError(f"benchmark '{name}' needs a source checkout: {path} not found")
    spec = importlib.util.spec_from_file_location(f"decplm_benchmarks_{name}", path)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    sys.modules[spec.name] = module  # dataclasses look their module up here while the file executes
    spec.loader.exec_module(module)
    return module


def _plm_overrides(text: str | None) -> dict:
    """``bench train --plm``'s JSON: :class:`~decplm.train.plm.PLMTrainingConfig` fields (checked by name here, by
    value when applied)."""
    from dataclasses import fields

    from decplm.overrides import json_option
    from decplm.train.plm import PLMTrainingConfig

    return json_option(text, "--plm", "PLMTrainingConfig fields", [f.name for f in fields(PLMTrainingConfig)])


def _cmd_bench(args: argparse.Namespace) -> None:
    module_name = {"kernels": "bench_kernels", "env": "bench_env", "train": "bench_train", "cold": "bench_cold"}[args.target]
    module = _load_benchmark(module_name)
    extra = {}
    if args.action_noise_correlation is not None and args.target != "env":
        raise DecplmError("--action-noise-correlation applies to 'decplm bench env' only")
    if args.solver is not None and args.target not in ("env", "train"):
        raise DecplmError("--solver applies to 'decplm bench env' and 'decplm bench train' only")
    if args.robots is not None and args.target not in ("env", "cold"):
        raise DecplmError("--robots applies to 'decplm bench env' and 'decplm bench cold' only")
    if args.kernels is not None and args.target != "cold":
        raise DecplmError("--kernels applies to 'decplm bench cold' only")
    if args.phase is not None and args.target != "train":
        raise DecplmError("--phase applies to 'decplm bench train' only")
    if args.plm is not None and args.target != "train":
        raise DecplmError("--plm applies to 'decplm bench train' only")
    if args.tasks is not None and args.target not in ("train", "cold"):
        raise DecplmError("--tasks applies to 'decplm bench train' and 'decplm bench cold' only")
    if args.target == "env":
        from decplm.kernels.randomization import RandomizationConfig
        from decplm.sim.scene import solver_overrides

        correlation = 0.0 if args.action_noise_correlation is None else args.action_noise_correlation
        RandomizationConfig(action_noise_correlation=correlation)  # refuses a value outside [0, 1)
        extra = {"robot_counts": args.robots, "solver": solver_overrides(args.solver), "action_noise_correlation": correlation}
    elif args.target == "cold":
        extra = {"robot_counts": args.robots, "kernels": args.kernels, "jobs": args.tasks}
    elif args.target == "train":
        from decplm.sim.scene import solver_overrides

        extra = {"phase": args.phase, "tasks": args.tasks, "solver": solver_overrides(args.solver), "plm": _plm_overrides(args.plm)}
    module.run_from_cli(device=args.device, world_counts=args.worlds, json_path=args.json, **extra)


def _cmd_kernels_build(args: argparse.Namespace) -> None:
    os.environ["CUDA_VISIBLE_DEVICES"] = ""  # the recorded commands run on the CPU, whatever this machine has
    from decplm.sim import kernel_archive

    out_dir = Path(args.out) if args.out else kernel_archive.ARCHIVE_DIR
    kernel_archive.build(out_dir, archs=tuple(args.arch), low_level=args.low_level, policy=args.policy, sweep=not args.no_sweep)


# ----------------------------------------------------------------------------------------------------
# parser
# ----------------------------------------------------------------------------------------------------


def version_text() -> str:
    """decplm's version and commit, and the installed versions of the stack it runs on (read from the packages'
    metadata, without importing them)."""
    from decplm.provenance import git_commit, software_versions

    versions = software_versions()
    stack = ", ".join(f"{name} {value}" for name, value in versions.items() if name != "decplm")
    return f"decplm {versions['decplm']} (commit {git_commit()})\n{stack}"


class _VersionAction(argparse.Action):
    """``--version``: like argparse's own, but the text is made only when asked for."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(version_text())
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="decplm",
        description="Decentralized pinch-lift-move: train and evaluate teams of quadrupeds with arms "
        "carrying an ungraspable payload (Warp + Newton + MuJoCo-Warp).",
    )
    parser.add_argument("--version", action=_VersionAction, help="print decplm's version, commit and physics stack")
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="VERB")

    # author ------------------------------------------------------------------------------------------
    author = verbs.add_parser("author", help="write robot, payload and scene USD files")
    author_kinds = author.add_subparsers(dest="what", required=True, metavar="WHAT")

    p = author_kinds.add_parser("robot", help="write the Go2 + D1-550-style arm robot as USD")
    p.add_argument("-o", "--output", required=True, type=_usd_output, help="output .usda path")
    p.add_argument("--arm", choices=("sim", "d1"), default="sim", help="arm actuator preset (default: sim)")
    p.set_defaults(func=_cmd_author_robot)

    p = author_kinds.add_parser("payload", help="write a payload (rigid body) as USD, built in or from a mesh file")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--kind", choices=PAYLOAD_KINDS)
    source.add_argument("--mesh", metavar="FILE", help="a mesh file (.obj .stl .ply .off .glb .gltf): convex collision "
                        "shapes (its hull, or a CoACD decomposition if concave), its own mass properties at --mass")
    p.add_argument("--size", type=float, nargs=3, metavar=("X", "Y", "Z"), help="box size [m] (box only)")
    p.add_argument("--mass", type=float, help="payload mass [kg] (required with --mesh)")
    p.add_argument("--units", "--unit", dest="unit", choices=("m", "dm", "cm", "mm", "in", "ft"), default="m",
                   help="--mesh: the file's length unit (default: m)")
    p.add_argument("--up", "--up-axis", dest="up_axis", type=_up_axis, default="+z", metavar="{x,y,z,-x,-y,-z}",
                   help="--mesh: the file's up axis, turned onto +z (default: z; glTF's is y)")
    p.add_argument("-o", "--output", required=True, type=_usd_output, help="output .usda path")
    p.set_defaults(func=_cmd_author_payload)

    p = author_kinds.add_parser("scene", help="write a team scene: payload, N robots and their contact frames")
    p.add_argument("--payload", required=True, help=f"one of {', '.join(PAYLOAD_KINDS)}, a payload .usd(a) file or {MESH_HELP}")
    p.add_argument("--robots", type=int, required=True, help="team size N (1..10)")
    p.add_argument("--mass", type=float, help="payload mass [kg] (default: the payload's own)")
    p.add_argument("--seed", type=int, default=0, help="seed for anything random in the layout")
    p.add_argument("--arm", choices=("sim", "d1"), default="sim", help="arm actuator preset (default: sim)")
    p.add_argument("--contact-height", type=float, help=CONTACT_HEIGHT_HELP)
    p.add_argument("-o", "--output", required=True, type=_usd_output, help="output .usda path")
    p.set_defaults(func=_cmd_author_scene)

    # train -------------------------------------------------------------------------------------------
    train = verbs.add_parser("train", help="train the low-level locomotion or the high-level PLM policy")
    train_kinds = train.add_subparsers(dest="what", required=True, metavar="WHAT")
    p = train_kinds.add_parser("locomotion", help="PPO for the low-level velocity-tracking policy")
    p.add_argument("--device", default=None, type=_device, help="cpu, cuda or cuda:N (default: cuda if present)")
    p.add_argument("--worlds", type=_positive_int, help="parallel worlds (per process with --distributed)")
    p.add_argument("--iterations", type=_positive_int)
    p.add_argument("--resume", help="run directory to resume from")
    p.add_argument("--out", help="run directory to write")
    p.add_argument("--time-limit", type=_positive_seconds, metavar="SECONDS", help=TIME_LIMIT_HELP)
    p.add_argument("--distributed", action="store_true",
                   help="one of several processes started by torchrun (one per GPU; NCCL on GPUs, gloo on CPUs)")
    p.set_defaults(func=_cmd_train_locomotion)
    p = train_kinds.add_parser("plm", help="MAPPO for the high-level pinch-lift-move policy")
    p.add_argument("--variant", default="const+,cf+", help="const+|const- , cf+|cf_init (default: const+,cf+)")
    p.add_argument("--robots", type=_positive_int, default=2, help="robots per world while training (default: 2)")
    p.add_argument("--phase", default="auto", choices=("1", "2", "3", "auto"),
                   help="train one curriculum phase only, or auto: 1 -> 2 -> 3 by the success rule (default)")
    p.add_argument("--init", help="checkpoint to take the networks from (e.g. phase 2 from a phase-1 run); from another "
                   "team size, its actor only (the critics start afresh)")
    p.add_argument("--init-noise", choices=("checkpoint", "config"), default="checkpoint",
                   help="with --init: keep the checkpoint's exploration noise (default) or restart it at the config's "
                   "init_noise_std (in phase 3: curriculum.phase3_init_noise_std)")
    p.add_argument("--resume", help="run directory to resume from")
    p.add_argument("--out", help="run directory to write")
    p.add_argument("--device", default=None, type=_device, help="cpu, cuda or cuda:N (default: cuda if present)")
    p.add_argument("--worlds", type=_positive_int, help="parallel worlds (default: 2048 on a GPU, 64 on a CPU)")
    p.add_argument("--iterations", type=_positive_int, help="total iterations of the run")
    p.add_argument("--time-limit", type=_positive_seconds, metavar="SECONDS", help=TIME_LIMIT_HELP)
    p.add_argument("--distributed", action="store_true",
                   help="one process per GPU under torchrun: torchrun --standalone --nproc_per_node=N -m decplm train plm --distributed ...")
    p.add_argument("--low-level", help="frozen low-level locomotion checkpoint (default: hold the stance; no walking; "
                   "--init: the one its checkpoint carries; --resume: the run's own, which cannot change)")
    p.add_argument("--baseline", choices=("mappo", "ippo", "centralized"), default="mappo",
                   help="mappo (per-robot centralized critics, default), ippo (local critics), centralized (one team policy)")
    p.add_argument("--seed", type=int, default=0, help="seed of the env, the contact-set bank and the trainer")
    p.set_defaults(func=_cmd_train_plm)

    # eval --------------------------------------------------------------------------------------------
    evaluate = verbs.add_parser("eval", help="evaluate a policy with the paper's protocol")
    eval_kinds = evaluate.add_subparsers(dest="what", required=True, metavar="WHAT")
    p = eval_kinds.add_parser("locomotion", help="evaluate the low-level policy")
    p.add_argument("--policy", required=True)
    p.add_argument("--episodes", type=_positive_int, default=500)
    p.add_argument("--device", default=None, type=_device, help="cpu, cuda or cuda:N (default: cuda if present)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--conditions", type=_names_among(_LOCOMOTION_CONDITIONS), default=_LOCOMOTION_CONDITIONS,
                   help="comma-separated conditions, each reported by name in the JSON: undisturbed (arm still, no "
                        "pushes), disturbed (training's arm motions, pad forces, kicks), pinch_load (those and a "
                        "pinch's steady load on every robot); default: all three")
    p.add_argument("--walk-check", action="store_true",
                   help="also command 0.3 m/s forward for 3 s, then standing, in 4 undisturbed worlds: each one's distance, "
                   "fall, base height and hip offset from the nominal stance, in the JSON's 'walk_check'")
    p.add_argument("--diagnose-falls", action="store_true",
                   help="also split each condition's falls by its episodes' commands and pinch loads, and list the "
                   "fallen episodes, in the JSON's '<condition>.falls'")
    p.add_argument("--carry-check", type=_positive_int, nargs="?", const=0, metavar="EPISODES",
                   help="also let the IK reference carry the 2-robot box on this low level for EPISODES protocol "
                   "episodes (default: --episodes): does it hold the squeeze? Drops, falls and pad force in the JSON's "
                   "'carry_check'; compare with the shipped low level's")
    p.add_argument("--json", required=True)
    p.set_defaults(func=_cmd_eval_locomotion)
    p = eval_kinds.add_parser("plm", help="evaluate a team on a payload or scene (the paper's protocol, SPEC 6)")
    p.add_argument("--policy", required=True, help="a PLM training checkpoint (.pt), an exported actor (.onnx, one "
                   "session per robot), 'scripted' (the scripted pinch-lift controller) or 'reference' (the zero action on the "
                   "IK arm reference, walking on the shipped low level unless --low-level)")
    p.add_argument("--payload", required=True, help=f"one of {', '.join(PAYLOAD_KINDS)}, a payload .usd(a), a scene .usd(a) or {MESH_HELP}")
    p.add_argument("--robots", type=_positive_int, help="team size 2..10 (a scene file brings its own)")
    p.add_argument("--mass", type=float, help="payload mass [kg] (default: the payload's own)")
    p.add_argument("--contact-height", type=float, help=CONTACT_HEIGHT_HELP + " (a payload only: a scene file brings its own)")
    p.add_argument("--episodes", type=_positive_int, default=500, help="episodes of 14 s (default: 500)")
    p.add_argument("--worlds", type=_positive_int, help="worlds run together (default: 500 on a GPU, 4 on a CPU)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default=None, type=_device, help="cpu, cuda or cuda:N (default: cuda if present)")
    p.add_argument("--json", required=True, help="output JSON (SPEC 7 keys)")
    p.add_argument("--low-level", help="frozen low-level locomotion checkpoint (default: the one the policy was trained with, else hold the stance)")
    p.add_argument("--reference-hold-gain", type=float, help="--policy reference: its base hold [1/s] (default 3; 0 for a "
                   "low level that leans into the pinch by itself)")
    p.add_argument("--reference-feedforward", type=float, help="--policy reference: the share of the carry's base "
                   "velocity it commands (default 0: it stands and holds)")
    p.add_argument("--reference-tangential-hold-gain", type=float, help="--policy reference: its base hold along the "
                   "payload's face [1/s] (default 0: a drift along the face is left alone)")
    p.add_argument("--replay", type=_usd_output, help="write the first episode as time-sampled USD to this .usda, .usdc or "
                   ".usd file (and a PNG snapshot beside it)")
    p.add_argument("--diagnose", type=_names_among(_DIAGNOSES), metavar="drops,tracking",
                   help="add to the JSON's 'diagnosis': drops (each episode's outcome; for a drop its cause, tilt and turn "
                   "times, pad forces and releases, move command; the drop rate split by command), tracking (achieved "
                   "against commanded yaw rate and speed over the move, fitted across the episodes)")
    p.add_argument("--animate", type=_animation_output, help="write the first episode as an animation at real time to this "
                   ".gif (or .mp4 where ffmpeg is installed): a 3/4 view and a top view, with the time and the command")
    p.add_argument("--solver", default=None, help='SolverConfig fields to change for this evaluation, as JSON, e.g. '
                   '\'{"impratio": 100}\' (an A/B of a solver setting on a trained team; recorded in the JSON)')
    p.add_argument("--arm-reference", default=None, metavar="JSON", help='arm-reference settings to run instead of those the '
                   'policy trained with, e.g. \'{"arm_squeeze_reference": 0.03}\' (an A/B of a reference setting on a trained '
                   "team; the JSON's 'arm_reference' shows the values run)")
    p.add_argument("--lose-robot", type=float, metavar="SECONDS", help="at this episode time one robot, drawn per episode from "
                   "the seed, lets go and stands still; the others, told nothing, carry on (its fall and contacts are no robot "
                   "failure; the JSON's 'robot_loss' says which robot each episode lost)")
    p.set_defaults(func=_cmd_eval_plm)

    # sweep -------------------------------------------------------------------------------------------
    p = verbs.add_parser("sweep", help="the paper's sweeps: team sizes, masses, out-of-distribution payloads")
    p.add_argument("--policy", dest="policies", action="append", type=_policy_pair, metavar="NAME=POLICY",
                   help="a variant to sweep, repeatable: e.g. --policy 'const+,cf+=runs/a/last.pt' --policy "
                   "'const+,cf_init=runs/b/last.pt'; POLICY as for eval plm (default: scripted)")
    p.add_argument("--parts", default="team,mass,ood", help="which sweeps: team,mass,ood (the paper's, the default) and lose "
                   "(beyond the paper: one robot of a team lost mid-carry)")
    p.add_argument("--robots", type=_int_list, default=list(range(2, 11)), help="team sizes of the team sweep (default: 2..10)")
    p.add_argument("--masses", type=_float_list, default=[2.0, 5.0, 10.0, 15.0, 20.0], help="masses [kg] of the mass sweep")
    p.add_argument("--mass-robots", type=_int_list, default=[2], help="team sizes of the mass sweep, each run at every "
                   "mass (default: 2; the paper's figure: 2,3,4,5,6,7,8,9,10)")
    p.add_argument("--lose-robots", type=_int_list, default=list(range(3, 11)), help="team sizes of the lose sweep (default: 3..10)")
    p.add_argument("--lose-robot", type=float, default=8.0, metavar="SECONDS", help="episode time at which the lose sweep's "
                   "robot lets go and stands still (default: 8)")
    p.add_argument("--ood-payload", dest="ood_files", action="append", type=_ood_payload, default=[], metavar="FILE:ROBOTS[:KG]",
                   help="a payload file the ood part runs too, repeatable: a payload .usd(a) (KG: default its own) or "
                   f"{MESH_HELP.replace('--mass', 'KG')}, e.g. crate.obj:3:4")
    p.add_argument("--add-eval", dest="add_evals", action="append", type=_add_eval, default=[], metavar="PART=JSON",
                   help="a decplm eval plm JSON to add to sweep.csv as a row of PART (team, mass, ood or lose), repeatable: "
                   "a configuration evaluated on its own joins the sweep, which then skips it as done (its episodes, seed, "
                   "policy, low level and arm reference must be the sweep's), e.g. team=runs/box10.json; with --plot-only, "
                   "added before the figures are drawn")
    p.add_argument("--episodes", type=_positive_int, default=500, help="episodes per configuration (default: 500)")
    p.add_argument("--worlds", type=_positive_int, help="worlds per configuration (default: 500 on a GPU, 4 on a CPU)")
    p.add_argument("--time-limit", type=_positive_seconds, metavar="SECONDS", help="stop before SECONDS from the command's "
                   "start: a batch of jobs starts only where it is expected to end before it, the first configuration "
                   "alone timing the rest (every finished row is in sweep.csv; the same command goes on)")
    p.add_argument("--separate-jobs", action="store_true", help="one configuration at a time (default: a team size's "
                   "team, mass and lose configurations run together in one environment, a block of --worlds worlds each)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default=None, type=_device, help="cpu, cuda or cuda:N (default: cuda if present)")
    p.add_argument("--out", required=True, help="folder for sweep.csv (appended; done rows are skipped), report.md with "
                   "its figures (as decplm report draws them) and sweep_summary.json")
    p.add_argument("--low-level", help="frozen low-level locomotion checkpoint for every policy (default: the one each "
                   "was trained with; 'reference': the shipped one; 'scripted' and a policy without one: hold the stance); sweep.csv records "
                   "it per row and refuses a policy's rows from another, so give each low level its own --out")
    p.add_argument("--contact-height", type=float, help=CONTACT_HEIGHT_HELP + " in every job (sweep.csv keeps one height: "
                   "rows of another need another --out)")
    p.add_argument("--reference-hold-gain", type=float, help="the swept reference's (--policy NAME=reference) base hold [1/s] "
                   "(default 3; 0 for a low level that leans into the pinch by itself); sweep.csv records the gains per row "
                   "and refuses a policy's rows with others")
    p.add_argument("--reference-feedforward", type=float, help="the swept reference's carry feed-forward (default 0: it stands "
                   "and holds)")
    p.add_argument("--reference-tangential-hold-gain", type=float, help="the swept reference's base hold along the payload's "
                   "face [1/s] (default 0)")
    p.add_argument("--arm-reference", default=None, metavar="JSON", help="arm-reference settings every swept policy runs with "
                   'instead of its own, e.g. \'{"arm_squeeze_reference": 0.03}\' (an A/B of a reference setting on trained teams; '
                   "each row's arm_reference names what ran)")
    p.add_argument("--solver", default=None, help='SolverConfig fields to change in every job, as JSON, e.g. \'{"impratio": 100}\' '
                   '(sweep.csv records each row\'s solver settings and refuses a policy\'s rows with others)')
    p.add_argument("--plot-only", action="store_true", help="only redraw report.md, its figures and sweep_summary.json "
                   "from an existing sweep.csv")
    p.set_defaults(func=_cmd_sweep)

    # report ------------------------------------------------------------------------------------------
    p = verbs.add_parser("report", help="sweep results beside the paper's: its figures, its OOD table, a comparison")
    p.add_argument("csvs", nargs="+", metavar="SWEEP.csv", help="sweep.csv files of decplm sweep (their rows are joined)")
    p.add_argument("--out", required=True, help="folder for report.md, team_size.png, mass.png and pad_force.png")
    p.add_argument("--parts", default=None, help="which parts: team,mass,ood,lose (default: the paper's and the others the CSVs have; a part "
                   "asked for without rows is an error)")
    p.set_defaults(func=_cmd_report)

    # bench -------------------------------------------------------------------------------------------
    p = verbs.add_parser("bench", help="benchmark kernels, the environment, training or a cold start")
    p.add_argument("target", choices=("kernels", "env", "train", "cold"),
                   help="cold: seconds to the first eval step and train iteration with empty kernel caches")
    p.add_argument("--device", default=None, type=_device, help="cpu, cuda or cuda:N (default: cuda if present)")
    p.add_argument("--worlds", type=_int_list, default=None, help="comma-separated world counts")
    p.add_argument("--json", required=True, help="output JSON path (a Markdown table is written beside it)")
    p.add_argument("--robots", type=_int_list, default=None, help="env: comma-separated team sizes (default 2,4); cold: "
                   "(default 2)")
    p.add_argument("--phase", type=int, choices=(1, 2, 3), default=None, help="train: the PLM task's curriculum phase, "
                   "held (default 3)")
    p.add_argument("--tasks", type=lambda text: tuple(t.strip() for t in text.split(",") if t.strip()), default=None,
                   help="train: locomotion, plm or both (default locomotion,plm); cold: eval, train or both (default)")
    p.add_argument("--solver", default=None, help='env, and train\'s PLM task: SolverConfig fields to change, as JSON, e.g. '
                   '\'{"impratio": 100}\' (recorded in each row)')
    p.add_argument("--plm", default=None, metavar="JSON", help="train: PLMTrainingConfig fields to change for the PLM task, "
                   'e.g. \'{"training_payload": ["box", "log"], "overlap_payload_steps": true}\' (recorded in each row)')
    p.add_argument("--action-noise-correlation", type=float, default=None, metavar="RHO",
                   help="env: the training condition's action noise as an AR(1) process of this step-to-step "
                   "correlation (default 0: independent draws; recorded in each row)")
    p.add_argument("--kernels", type=_names_among(("shipped", "compiled")), default=None,
                   help="cold: shipped (the package's compiled kernels seed the empty cache, default) and/or compiled "
                   "(turned off: every kernel compiles), e.g. shipped,compiled")
    p.set_defaults(func=_cmd_bench)

    # kernels -----------------------------------------------------------------------------------------
    p = verbs.add_parser("kernels", help="build the GPU kernels the package ships, ahead of time, on a CPU")
    kernel_kinds = p.add_subparsers(dest="what", required=True, metavar="WHAT")
    p = kernel_kinds.add_parser("build", help="compile, for each --arch, every Warp module the trainers and "
                                "the sweeps load (runs them once on the CPU; about 20 minutes on 2 cores)")
    p.add_argument("--arch", type=_int_list, default=[90], help="CUDA compute capabilities as numbers, comma-separated "
                   "(default 90: H100, H200, the archive the package ships; e.g. 80 for an A100, 89 for an L4 or L40)")
    p.add_argument("--out", default=None, help="folder for the sm_ARCH.tar.xz archives (default: the package's "
                   "decplm/data/kernels, where a GPU of that architecture finds them)")
    p.add_argument("--low-level", default=None, help="low level the recorded commands train with (default: the shipped one)")
    p.add_argument("--policy", default=None, help="team the recorded sweep runs (default: the shipped one)")
    p.add_argument("--no-sweep", action="store_true", help="record the trainers only (a sweep's other team sizes and "
                   "payloads then compile on the GPU)")
    p.set_defaults(func=_cmd_kernels_build)

    # export / demo -----------------------------------------------------------------------------------
    p = verbs.add_parser("export", help="export policies as ONNX")
    p.add_argument("--policy", required=True)
    p.add_argument("--onnx", required=True, help="output .onnx (a .json with layout and parity check is written beside)")
    p.add_argument("--low-level", help="a low-level locomotion checkpoint to export too, as OUT.low_level.onnx "
                   "(default: the one bundled in the policy checkpoint, if any)")
    p.add_argument("--checkpoint", help="also write a copy of the policy's checkpoint to ship: all it learned "
                   "(resumable, warm-startable), without the pending episodes of every world")
    p.add_argument("--weights-only", action="store_true", help="with --checkpoint: leave out the optimizer and RNG "
                   "states too (about a third of a high-level checkpoint; it starts runs with --init and evaluates, "
                   "but does not resume)")
    p.set_defaults(func=_cmd_export)

    p = verbs.add_parser("plot", help="draw a training run's learning curves")
    plot_kinds = p.add_subparsers(dest="what", required=True, metavar="WHAT")
    p = plot_kinds.add_parser("curves", help="a run's TensorBoard scalars as a PNG (and a CSV beside it)")
    p.add_argument("run", help="run directory (the --out of decplm train)")
    p.add_argument("--png", required=True, help="output PNG; the same numbers go to a .csv beside it")
    p.add_argument("--tags", default=None, help="comma-separated scalar tags (default: return, length, std, "
                   "speed and every episode/* and curriculum/* tag)")
    p.add_argument("--title", default=None)
    p.set_defaults(func=_cmd_plot_curves)
    p = plot_kinds.add_parser("table", help="a run's TensorBoard scalars as a Markdown table of means over windows of iterations")
    p.add_argument("run", help="run directory (the --out of decplm train)")
    p.add_argument("--every", type=_positive_int, default=25, help="iterations per row (default: 25)")
    p.add_argument("--tags", default=None, help="comma-separated scalar tags (default: as for curves)")
    p.add_argument("--md", default=None, help="also write the table to this file")
    p.set_defaults(func=_cmd_plot_table)

    p = verbs.add_parser("demo", help="the main job: shipped policies, 2 robots, box")
    p.add_argument("--device", default=None, type=_device, help="cpu, cuda or cuda:N (default: cuda if present)")
    p.add_argument("--out", default="demo_out", help="output folder (default: ./demo_out)")
    p.add_argument("--episodes", type=_positive_int, default=2, help="episodes of 14 s (default: 2)")
    p.add_argument("--worlds", type=_positive_int, default=2, help="worlds run together (default: 2)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--policy", default=None,
                   help="a team to run instead of the shipped choice: a PLM checkpoint, its .onnx, reference or scripted "
                        "(default: assets/policies/high_level.pt)")
    p.add_argument("--payload", default="box", help=f"one of {', '.join(PAYLOAD_KINDS)}, a payload .usd(a) file or {MESH_HELP} (default: box)")
    p.add_argument("--mass", type=float, help="payload mass [kg] (default: the payload's own; required for a mesh)")
    p.add_argument("--no-animate", dest="animate", action="store_false", help="skip the animation of the first episode (episode.gif)")
    p.set_defaults(func=_cmd_demo)
    return parser


def _cmd_plot_curves(args: argparse.Namespace) -> None:
    from decplm.train.curves import plot_curves

    tags = [tag for tag in args.tags.split(",") if tag] if args.tags else None
    try:
        png, table = plot_curves(args.run, args.png, tags=tags, title=args.title)
    except (FileNotFoundError, KeyError) as exc:
        raise DecplmError(str(exc).strip("'\"")) from exc
    print(f"wrote {png} and {table}")


def _cmd_plot_table(args: argparse.Namespace) -> None:
    from decplm.train.curves import chosen_tags, read_scalars, window_table

    tags = [tag for tag in args.tags.split(",") if tag] if args.tags else None
    try:
        scalars = read_scalars(args.run)
        table = window_table(scalars, chosen_tags(scalars, tags), args.every)
    except (FileNotFoundError, KeyError) as exc:
        raise DecplmError(str(exc).strip("'\"")) from exc
    print(table, end="")
    if args.md:
        Path(args.md).write_text(table)


COMMAND_START: float | None = None
"""The :func:`decplm.time_limit.clock` reading at the start of the running command (``--time-limit`` counts from it)."""


def main(argv: list[str] | None = None) -> int:
    global COMMAND_START
    from decplm import time_limit

    COMMAND_START = time_limit.clock()
    from decplm.provenance import git_commit

    parser = build_parser()
    args = parser.parse_args(argv)
    git_commit()  # the code this process runs, before anything can commit to the checkout
    try:
        if str(getattr(args, "device", None)).startswith("cuda"):  # one that is not there fails before any work
            from decplm.sim.devices import resolve_device

            resolve_device(args.device)
        args.func(args)
    except DecplmError as exc:
        print(f"decplm: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("decplm: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":  # pragma: no cover
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
