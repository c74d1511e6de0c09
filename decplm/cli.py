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

from decplm.errors import DecplmError, NotBuiltError
from decplm.overrides import apply_overrides

PAYLOAD_KINDS = ("box", "log", "barrel", "couch")
CONTACT_HEIGHT_HELP = "height of every pad above the ground [m] (default: the payload's mid-height within the pads' reach)"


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

    payload = make_payload(args.kind, size=tuple(args.size) if args.size else None, mass=args.mass)
    path = write_payload_usd(args.output, payload)
    print(f"wrote {path}  ({payload.describe()})")


def _cmd_author_scene(args: argparse.Namespace) -> None:
    from decplm.usd.scene import SceneConfig, write_scene_usd

    config = SceneConfig(
        payload=args.payload, robot_count=args.robots, mass=args.mass, seed=args.seed, arm_preset=args.arm, contact_height=args.contact_height
    )
    path = write_scene_usd(args.output, config)
    print(f"wrote {path}")


# ----------------------------------------------------------------------------------------------------
# verbs whose implementation lives in other parts of the package
# ----------------------------------------------------------------------------------------------------


def _not_built(verb: str, issue: int) -> Callable[[argparse.Namespace], None]:
    def run(_args: argparse.Namespace) -> None:
        raise NotBuiltError(f"'decplm {verb}' is not built yet (tracked in issue {issue})")

    return run


# ----------------------------------------------------------------------------------------------------
# locomotion (issue 5)
# ----------------------------------------------------------------------------------------------------

LOCOMOTION_CONFIG_ENV = "DECPLM_LOCOMOTION_CONFIG"
"""Environment variable naming a JSON file of overrides ``{"env": {...}, "runner": {...}}`` for
``decplm train locomotion`` (e.g. a short rollout for smoke tests: ``{"runner": {"steps_per_env": 4}}``) and
``{"env": {...}}`` for ``decplm eval locomotion``."""
LOCOMOTION_ENV_FILE = "locomotion_env.json"
"""The environment config a training run writes into its run directory (read back by resume and eval)."""


def _merge(base: dict, overrides: dict) -> dict:
    merged = dict(base)
    for key, value in overrides.items():
        merged[key] = _merge(merged[key], value) if isinstance(value, dict) and isinstance(merged.get(key), dict) else value
    return merged


LOCOMOTION_OVERRIDE_KEYS = ("env", "runner", "eval_episode_length")
"""What a ``DECPLM_LOCOMOTION_CONFIG`` file may hold: ``LocomotionEnvConfig`` and ``RunnerConfig`` fields (nested
dicts), and the episode length [s] of ``decplm eval locomotion``."""


def _locomotion_overrides() -> dict:
    import json

    path = os.environ.get(LOCOMOTION_CONFIG_ENV)
    if not path:
        return {}
    try:
        overrides = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise DecplmError(f"cannot read {LOCOMOTION_CONFIG_ENV}={path}: {exc}") from exc
    unknown = sorted(set(overrides) - set(LOCOMOTION_OVERRIDE_KEYS)) if isinstance(overrides, dict) else None
    if unknown is None or unknown:
        raise DecplmError(
            f"{LOCOMOTION_CONFIG_ENV}={path}: expected a dict of {', '.join(LOCOMOTION_OVERRIDE_KEYS)}, got {unknown or overrides!r}"
        )
    return overrides


def _resume_run_dir(path: str) -> Path:
    """The run directory ``--resume`` names, checked: it holds ``checkpoints/last.pt``."""
    run_dir = Path(path)
    if run_dir.is_file():
        raise DecplmError(
            f"--resume takes a run directory (a run's --out; it continues from RUN/checkpoints/last.pt), and {run_dir} "
            "is a file: to start a new run from a checkpoint's networks, give it to --init"
        )
    if not (run_dir / "checkpoints" / "last.pt").exists():
        raise DecplmError(f"nothing to resume: {run_dir / 'checkpoints' / 'last.pt'} does not exist")
    return run_dir


def _locomotion_env_config(saved: dict, overrides: dict):
    """A ``LocomotionEnvConfig`` from a saved (or default) dict, read leniently so that a run saved by an older
    version resumes, with the ``env`` part of ``DECPLM_LOCOMOTION_CONFIG`` over it, checked strictly: a misspelt
    field is an error naming the valid ones, not a setting silently ignored."""
    from decplm.sim.locomotion_env import LocomotionEnvConfig

    return apply_overrides(LocomotionEnvConfig.from_dict(saved), overrides.get("env", {}), f"{LOCOMOTION_CONFIG_ENV}.env")


def _cmd_train_locomotion(args: argparse.Namespace) -> None:
    from decplm.train.distributed import distributed_process_group, launched_by_torchrun

    if launched_by_torchrun() and not args.distributed:
        raise DecplmError("started by torchrun with several processes: add --distributed (else each trains alone)")
    if not args.distributed:
        _train_locomotion(args, None)
        return
    from decplm.sim.scene import default_device

    device = args.device or default_device()
    # One GPU per process: "cuda" or "cuda:N" becomes cuda:<local rank>.
    with distributed_process_group("cuda" if device.startswith("cuda") else device) as context:
        _train_locomotion(args, context)


def _train_locomotion(args: argparse.Namespace, context) -> None:
    """``train locomotion`` in this process; ``context`` (a DistributedContext) when several processes train."""
    import dataclasses
    import json
    import time

    from decplm.sim.locomotion_env import LocomotionEnv, LocomotionEnvConfig
    from decplm.sim.scene import default_device
    from decplm.sim.torch_bridge import TorchVecEnv
    from decplm.train import RunnerConfig, train
    from decplm.train.distributed import DistributedContext, broadcast_object, process_seed

    context = context or DistributedContext()
    device = str(context.device) if context.enabled else args.device or default_device()
    overrides = _locomotion_overrides()
    if args.resume:
        run_dir = _resume_run_dir(args.resume)
    else:
        run_dir = Path(args.out or f"runs/locomotion-{time.strftime('%Y%m%d-%H%M%S')}")
        if context.enabled:
            run_dir = Path(broadcast_object(str(run_dir)))  # rank 0's clock names the one shared folder
    env_data = LocomotionEnvConfig().to_dict()
    saved = run_dir / LOCOMOTION_ENV_FILE
    if args.resume and saved.exists():
        env_data = json.loads(saved.read_text())
    env_config = _locomotion_env_config(env_data, overrides)
    default_worlds = 4096 if device.startswith("cuda") else 64
    env_config = dataclasses.replace(env_config, world_count=args.worlds or (env_config.world_count if args.resume else default_worlds))
    runner_data = RunnerConfig().to_dict()
    if args.resume and (run_dir / "config.json").exists():
        runner_data = json.loads((run_dir / "config.json").read_text())
    runner_config = apply_overrides(RunnerConfig.from_dict(runner_data), overrides.get("runner", {}), f"{LOCOMOTION_CONFIG_ENV}.runner")
    if args.iterations:
        runner_config = dataclasses.replace(runner_config, max_iterations=args.iterations)
    context.barrier()  # every process has read the saved configs before rank 0 rewrites them
    if context.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        saved.write_text(json.dumps(env_config.to_dict(), indent=2) + "\n")
        processes = f" x {context.process_count} processes" if context.enabled else ""
        print(f"decplm: training locomotion on {device}, {env_config.world_count} worlds{processes}, run dir {run_dir}")
    if context.enabled:
        # Each process simulates its own worlds: its own seed (the run dir keeps the run's seed).
        env_config = dataclasses.replace(env_config, seed=process_seed(env_config.seed, context.rank))
    env = LocomotionEnv(env_config, device=device)
    train(TorchVecEnv(env), runner_config, run_dir, resume=bool(args.resume))
    if context.is_main:
        print(f"wrote {run_dir / 'checkpoints' / 'last.pt'}")


def _cmd_eval_locomotion(args: argparse.Namespace) -> None:
    import dataclasses
    import json

    import warp as wp

    from decplm.errors import CheckpointMismatchError
    from decplm.provenance import git_commit
    from decplm.sim.locomotion_env import LocomotionEnv, LocomotionEnvConfig, LocomotionEvalConfig, evaluate_locomotion
    from decplm.sim.policy_weights import FrozenMLP, mlp_weights_from_state_dict
    from decplm.sim.scene import default_device
    from decplm.train.checkpoint import load_checkpoint
    from decplm.train.env import ObservationLayout, ObservationTerm

    policy_path = Path(args.policy)
    if not policy_path.exists():
        raise DecplmError(f"policy {policy_path} does not exist")
    checkpoint = load_checkpoint(policy_path)
    if isinstance(checkpoint.get("plm"), dict):
        raise CheckpointMismatchError(
            f"{policy_path} is a pinch-lift-move (high-level) checkpoint, not a locomotion policy: evaluate it with "
            "`decplm eval plm --policy` (the low level it bundles walks under it there)"
        )
    layout = ObservationLayout({g: tuple(ObservationTerm(n, s) for n, s in f) for g, f in LocomotionEnv.observation_fields.items()})
    differences = ObservationLayout.from_dict(checkpoint["observation_layout"]).differences(layout)
    if differences or checkpoint["action_size"] != LocomotionEnv.action_size:
        raise CheckpointMismatchError(f"{policy_path} is not a locomotion policy: " + "; ".join(differences or ["action size"]))
    weights = mlp_weights_from_state_dict(checkpoint["model"], activation=checkpoint["config"]["model"]["activation"])
    device = args.device or default_device()
    # The run's own env config where it sits beside the checkpoint (run_dir/checkpoints/x.pt), else defaults.
    env_data = LocomotionEnvConfig().to_dict()
    saved = policy_path.parent.parent / LOCOMOTION_ENV_FILE
    if saved.exists():
        env_data = json.loads(saved.read_text())
    overrides = _locomotion_overrides()
    env_config = _locomotion_env_config(env_data, overrides)
    env_config = dataclasses.replace(
        env_config,
        world_count=min(args.episodes, 500 if device.startswith("cuda") else 32),
        seed=args.seed,
        noise=dataclasses.replace(env_config.noise, enabled=True),
        terminations=dataclasses.replace(env_config.terminations, episode_length=overrides.get("eval_episode_length", 14.0)),
    )
    env = LocomotionEnv(env_config, device=device)
    policy = FrozenMLP(weights, env.world_count, 1, env.device)
    results = evaluate_locomotion(env, policy, LocomotionEvalConfig(episodes=args.episodes))
    first = next(iter(results.values()))
    report = {
        "lin_vel_error": first["lin_vel_error"],
        "ang_vel_error": first["ang_vel_error"],
        "fall_rate": first["fall_rate"],
        "command_sets": results,
        "episodes": args.episodes,
        "episode_length": env_config.terminations.episode_length,
        "policy": str(policy_path),
        "seed": args.seed,
        "device": wp.get_device(device).name if device.startswith("cuda") else "cpu",
        "commit": git_commit(),
    }
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    for name, row in results.items():
        print(f"{name}: lin_vel_error {row['lin_vel_error']:.3f} m/s, ang_vel_error {row['ang_vel_error']:.3f} rad/s, "
              f"fall_rate {row['fall_rate']:.1f} %")
    print(f"wrote {out}")


# ----------------------------------------------------------------------------------------------------
# pinch-lift-move training (issue 6)
# ----------------------------------------------------------------------------------------------------

PLM_CONFIG_ENV = "DECPLM_PLM_CONFIG"
"""Environment variable naming a JSON file of overrides of :class:`decplm.train.plm.PLMTrainingConfig` for
``decplm train plm`` (e.g. a short rollout for smoke tests: ``{"runner": {"steps_per_env": 4}}``)."""
PLM_CONFIG_FILE = "plm_config.json"
"""The PLM training config a run writes into its run directory (read back by resume)."""


def _cmd_train_plm(args: argparse.Namespace) -> None:
    from decplm.train.distributed import distributed_process_group, launched_by_torchrun

    if launched_by_torchrun() and not args.distributed:
        raise DecplmError("started by torchrun with several processes: add --distributed (else each trains alone)")
    if not args.distributed:
        _train_plm(args, None)
        return
    from decplm.sim.scene import default_device

    device = args.device or default_device()
    with distributed_process_group("cuda" if device.startswith("cuda") else device) as context:  # cuda:<local rank> per process
        _train_plm(args, context)


def _train_plm(args: argparse.Namespace, context) -> None:
    """``train plm`` in this process; ``context`` (a DistributedContext) when several processes train."""
    import dataclasses
    import json
    import time

    from decplm.errors import CheckpointMismatchError
    from decplm.sim.low_level import is_locomotion_checkpoint
    from decplm.sim.scene import default_device
    from decplm.train.checkpoint import load_checkpoint
    from decplm.train.distributed import DistributedContext, broadcast_object, process_seed
    from decplm.train.plm import PLMTrainingConfig, Variant, train_plm
    from decplm.train.plm_task import make_plm_training_env

    context = context or DistributedContext()
    if args.init and args.resume:
        raise DecplmError("give --init (warm start a new run) or --resume (continue a run), not both")
    if args.init and not Path(args.init).exists():
        raise DecplmError(f"--init checkpoint {args.init} does not exist")
    if args.init and is_locomotion_checkpoint(load_checkpoint(args.init)):
        raise CheckpointMismatchError(
            f"--init {args.init} is a low-level locomotion checkpoint (leg targets from a velocity command), not a "
            "pinch-lift-move one: --init takes a `decplm train plm` checkpoint; give a low level with --low-level"
        )
    if args.init_noise != "checkpoint" and not args.init:
        raise DecplmError("--init-noise applies to a warm start: give --init too")
    device = str(context.device) if context.enabled else args.device or default_device()
    overrides = {}
    if os.environ.get(PLM_CONFIG_ENV):
        try:
            overrides = json.loads(Path(os.environ[PLM_CONFIG_ENV]).read_text())
        except (OSError, ValueError) as exc:
            raise DecplmError(f"cannot read {PLM_CONFIG_ENV}={os.environ[PLM_CONFIG_ENV]}: {exc}") from exc
    if args.resume:
        run_dir = _resume_run_dir(args.resume)
        saved = run_dir / PLM_CONFIG_FILE
        if not saved.exists():
            raise DecplmError(f"{run_dir} is not a PLM run directory (no {PLM_CONFIG_FILE})")
        data = json.loads(saved.read_text())
    else:
        run_dir = Path(args.out or f"runs/plm-{time.strftime('%Y%m%d-%H%M%S')}")
        if context.enabled:
            run_dir = Path(broadcast_object(str(run_dir)))  # rank 0's clock names the one shared folder
        data = PLMTrainingConfig().to_dict()
        data["variant"] = dataclasses.asdict(Variant.parse(args.variant))
        data["robot_count"] = args.robots
        data["baseline"] = args.baseline
        data["seed"] = args.seed
        if args.low_level:
            if not Path(args.low_level).exists():
                raise DecplmError(f"--low-level checkpoint {args.low_level} does not exist")
            data["low_level_policy"] = str(Path(args.low_level).resolve())
        data["world_count"] = 2048 if device.startswith("cuda") else 64
        if args.phase != "auto":
            data["curriculum"].update(start_phase=int(args.phase), auto_advance=False)
    if not isinstance(overrides, dict):
        raise DecplmError(f"{PLM_CONFIG_ENV}={os.environ[PLM_CONFIG_ENV]}: expected a dict of PLMTrainingConfig fields, got {overrides!r}")
    # `env` is a dict of PLMEnvConfig overrides itself (checked field by field when the env is built): merged. The
    # rest is checked here, field by field: a misspelt key is an error naming it and the valid ones.
    if "env" in overrides:
        data["env"] = _merge(data.get("env") or {}, overrides["env"])
    rest = {key: value for key, value in overrides.items() if key != "env"}
    config = apply_overrides(PLMTrainingConfig.from_dict(data), rest, PLM_CONFIG_ENV)
    if args.worlds and args.resume and args.worlds != config.world_count:
        # The checkpoint's pending episodes and counters are per world.
        raise DecplmError(f"a resumed run keeps its {config.world_count} worlds; drop --worlds or start a new run with --init")
    if args.worlds:
        config = dataclasses.replace(config, world_count=args.worlds)
    if args.iterations:
        config = dataclasses.replace(config, runner=dataclasses.replace(config.runner, max_iterations=args.iterations))
    context.barrier()  # every process has read the saved configs before rank 0 rewrites them
    if context.is_main:
        processes = f" x {context.process_count} processes" if context.enabled else ""
        print(
            f"decplm: training PLM ({config.baseline}, {config.variant.name}, {config.robot_count} robots) on {device}, "
            f"{config.world_count} worlds{processes}, phase {args.phase if not args.resume else 'as saved'}, run dir {run_dir}"
        )
    config, bundle = _plm_low_level(args, config, run_dir, verbose=context.is_main)
    env_config, work_dir = config, run_dir
    if context.enabled:
        # Each process simulates its own worlds (its own seed, so its own contact-set bank too) and writes its
        # training scene into its own folder; the run's config keeps the run's seed.
        env_config = dataclasses.replace(config, seed=process_seed(config.seed, context.rank))
        work_dir = run_dir / f"rank_{context.rank}"
    low_level = None
    if bundle is not None:
        from decplm.sim.low_level import FrozenLocomotionController

        low_level = FrozenLocomotionController.from_checkpoint(bundle, config.world_count, config.robot_count, device)
    env = make_plm_training_env(env_config, device, work_dir, low_level=low_level)
    train_plm(env, config, run_dir, resume=bool(args.resume), init=args.init, low_level=bundle, init_noise=args.init_noise)
    if context.is_main:
        print(f"wrote {run_dir / 'checkpoints' / 'last.pt'}")


# ----------------------------------------------------------------------------------------------------
# pinch-lift-move evaluation, sweeps, export and the demo (issue 7)
# ----------------------------------------------------------------------------------------------------

SHIPPED_POLICIES = Path(__file__).resolve().parent.parent / "assets" / "policies"
"""Where shipped policies live in a source checkout: ``high_level.pt`` (a PLM training checkpoint) or
``high_level.onnx`` (an exported actor)."""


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


def _load_training_checkpoint(path: Path) -> dict:
    from decplm.train.checkpoint import load_checkpoint

    if not path.exists():
        raise DecplmError(f"policy {path} does not exist")
    return load_checkpoint(path)  # a file that is not a checkpoint raises CheckpointMismatchError, naming it


def _make_plm_policy(spec: str):
    """``scripted``, ``reference`` (the zero action on the IK arm reference), an exported ``.onnx`` actor (one session
    per robot) or a training checkpoint (Warp MLP)."""
    from decplm.sim.evaluation import MLPPolicy, ReferencePolicy, ScriptedPolicy

    if spec == "scripted":
        return ScriptedPolicy()
    if spec == "reference":
        return ReferencePolicy()
    path = Path(spec)
    if path.suffix.lower() == ".onnx":
        from decplm.sim.decentralized import DecentralizedOnnxPolicy

        return DecentralizedOnnxPolicy(path)
    return MLPPolicy.from_checkpoint(_load_training_checkpoint(path), name=str(path))


def _bundled_sha256(path: str) -> str | None:
    """The hash of the low level ``path`` holds now: a locomotion file's own, or the one a high-level checkpoint
    bundles (what ``--init`` records); an unreadable file counts as changed, a missing one as unknown (None)."""
    from decplm.sim.low_level import low_level_bundle

    if not Path(path).is_file():
        return None
    try:
        return low_level_bundle(path).get("sha256")
    except DecplmError:
        return "unreadable"


def _plm_low_level(args: argparse.Namespace, config, run_dir: Path, verbose: bool):
    """``(config, bundle)``: the low-level policy a ``train plm`` run drives, as a bundle
    (:func:`decplm.sim.low_level.low_level_bundle`; None for the held stance), and the config naming its source.

    A resumed run keeps the one bundled in its last checkpoint, even where the file it was read from has changed
    since (a note says so); a warm start (``--init``) without ``--low-level`` takes the one its checkpoint bundles,
    so phase 2 runs on the legs phase 1 learned with; otherwise ``config.low_level_policy``'s file, if any."""
    import dataclasses

    from decplm.sim.low_level import low_level_bundle
    from decplm.train.checkpoint import load_checkpoint

    bundled = None
    if args.resume:
        bundled = load_checkpoint(Path(run_dir) / "checkpoints" / "last.pt").get("low_level")
        if args.low_level:
            if not Path(args.low_level).is_file():
                raise DecplmError(f"--low-level checkpoint {args.low_level} does not exist")
            if bundled is None:  # a run from before checkpoints carried their low level: name it again
                config = dataclasses.replace(config, low_level_policy=str(Path(args.low_level).resolve()))
            elif low_level_bundle(args.low_level).get("sha256") != bundled.get("sha256"):  # a file, or a run that bundles one
                raise DecplmError(
                    f"--low-level {args.low_level} is not the low-level policy this run trained on ({bundled.get('source')}, "
                    "bundled in its checkpoint); a resumed run keeps it: start a new run with --init to change it"
                )
    elif args.init and not args.low_level:
        bundled = load_checkpoint(args.init).get("low_level")
        if bundled is not None:
            config = dataclasses.replace(config, low_level_policy=str(Path(args.init).resolve()))
            if verbose:
                print(f"decplm: low-level policy from {args.init} (trained on {bundled.get('source')})")
    if isinstance(bundled, dict):
        recorded = config.low_level_policy
        if args.resume and verbose and recorded and _bundled_sha256(recorded) not in (None, bundled.get("sha256")):
            print(f"decplm: {recorded} has changed since this run began; using the low-level policy its checkpoint bundles")
        return config, bundled
    if not config.low_level_policy:
        return config, None
    if not Path(config.low_level_policy).is_file():
        raise DecplmError(f"low-level policy {config.low_level_policy} does not exist (and the run bundles none)")
    return config, low_level_bundle(config.low_level_policy)


def _policy_training_context(spec: str) -> tuple[str | None, str]:
    """(low-level checkpoint, contact-frame mode) a PLM training checkpoint was trained with; defaults otherwise."""
    context = _evaluation_context(spec)
    return context["low_level_policy"], context["contact_frame_mode"]


def _evaluation_context(spec: str, low_level: str | None = None) -> dict:
    """The :class:`~decplm.sim.evaluation.EvaluationConfig` fields a policy's training decides, for ``decplm eval
    plm``, ``decplm demo`` and sweeps: the low-level checkpoint and the contact-frame mode a PLM training checkpoint
    was trained with, and its arm references (``PLMEnvConfig.ARM_REFERENCE_FIELDS``: the lift and squeeze
    references, from the run's env overrides, or from the JSON sidecar ``decplm export`` writes beside an ONNX actor);
    the IK reference for ``reference``; the defaults otherwise (scripted, a run without them, an ONNX file without its
    sidecar). ``low_level`` (a ``--low-level`` file), if given, replaces the low-level checkpoint whatever the policy
    was trained with."""
    if low_level:
        if not Path(low_level).exists():
            raise DecplmError(f"--low-level checkpoint {low_level} does not exist")
        return {**_evaluation_context(spec), "low_level_policy": low_level}
    import json

    from decplm.sim.plm_env import arm_reference_settings

    context = {"low_level_policy": None, "contact_frame_mode": "cf+", **arm_reference_settings({})}
    if spec == "reference":  # it walks on the shipped low level (its base holds need one)
        from decplm.sim.evaluation import REFERENCE_SQUEEZE

        shipped = SHIPPED_POLICIES / "locomotion.pt"
        context.update(arm_reference_ik=True, arm_squeeze_reference=REFERENCE_SQUEEZE,
                       low_level_policy=str(shipped) if shipped.exists() else None)
        return context
    path = Path(spec)
    if path.suffix.lower() == ".onnx" and path.with_suffix(".json").exists():
        context.update(arm_reference_settings(json.loads(path.with_suffix(".json").read_text())))
    if spec == "scripted" or path.suffix.lower() != ".pt" or not path.exists():
        return context
    from decplm.train.checkpoint import load_checkpoint

    checkpoint = load_checkpoint(path)
    plm = checkpoint.get("plm") or {}
    if (plm.get("variant") or {}).get("cf_init"):
        context["contact_frame_mode"] = "cf_init"
    context.update(arm_reference_settings(plm.get("env") or {}))
    if isinstance(checkpoint.get("low_level"), dict):
        context["low_level_policy"] = str(path)  # the low level it trained on travels inside it (low_level_bundle)
    else:
        context["low_level_policy"] = _find_low_level(plm.get("low_level_policy"), path)
    return context


def _find_low_level(recorded: str | None, checkpoint: Path) -> str | None:
    """The low-level checkpoint a PLM run recorded, found on this machine.

    Runs record the absolute path they loaded, which names another machine's checkout when a policy trained on
    the GPU machine is shipped. When it is gone, a file at the same place under ``assets/policies/`` of this
    checkout (or beside the high-level checkpoint) stands in for it, and a note says so; None if neither exists."""
    if not recorded:
        return None
    if Path(recorded).exists():
        return recorded
    parts = Path(recorded).parts
    tail = Path(*parts[parts.index("assets"):]) if "assets" in parts else Path(Path(recorded).name)
    for candidate in (SHIPPED_POLICIES.parent.parent / tail, checkpoint.parent / Path(recorded).name):
        if candidate.exists():
            print(f"decplm: low-level policy {recorded} (recorded in {checkpoint.name}) is not on this machine; using {candidate}")
            return str(candidate)
    print(f"decplm: low-level policy {recorded} (recorded in {checkpoint.name}) is not on this machine; bases hold their stance")
    return None


EVAL_EPISODE_LENGTH_ENV = "DECPLM_EVAL_EPISODE_LENGTH"
"""Environment variable overriding the 14 s episode length of ``eval plm``, ``sweep`` and ``demo`` [s]: for smoke
tests only (the protocol's metrics windows are clipped to it)."""


def _run_plm_evaluation(config, policy, *, replay: bool, work_dir=None, description: str = "eval"):
    """Build the env, run the protocol behind a progress bar; returns the result."""
    import dataclasses
    import math

    from tqdm import tqdm

    from decplm.sim.evaluation import evaluate_plm, make_evaluation_env, resolve_scene

    if os.environ.get(EVAL_EPISODE_LENGTH_ENV):
        config = dataclasses.replace(config, episode_length=float(os.environ[EVAL_EPISODE_LENGTH_ENV]))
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


def _write_replay(result, path: Path, title: str) -> tuple[Path, Path]:
    from decplm.sim.replay import render_replay_png, write_replay_from_result

    command = result.traces.command[0, -1] if result.traces.alive[0].any() else None
    metadata = {"policy": result.summary["policy"], "payload": result.summary["payload"], "robots": result.summary["robots"],
                "mass": result.summary["mass"], "command": None if command is None else [round(float(c), 3) for c in command]}
    usd = write_replay_from_result(path, result, metadata)
    frames = len(result.replay_body_q)
    # The snapshot at the middle of the move window (or the last frame of a short episode).
    time_code = min(frames - 1, int(round(9.0 / result.control_dt)))
    png = render_replay_png(usd, path.with_suffix(".png"), time_code=time_code, title=title)
    return usd, png


def _reference_gains(policy: str, hold_gain: float | None, feedforward: float | None, tangential: float | None = None) -> dict:
    """The IK reference's base hold, carry feed-forward and hold along the face ``--reference-hold-gain`` /
    ``--reference-feedforward`` / ``--reference-tangential-hold-gain`` ask for (None: as shipped), as
    :class:`~decplm.sim.evaluation.EvaluationConfig` fields; only for ``--policy reference``: a trained policy keeps
    the values it was trained with (they are part of what its actions mean)."""
    flags = {"arm_reference_base_hold_gain": ("--reference-hold-gain", hold_gain),
             "arm_reference_feedforward": ("--reference-feedforward", feedforward),
             "arm_reference_tangential_hold_gain": ("--reference-tangential-hold-gain", tangential)}
    gains = {name: value for name, (_, value) in flags.items() if value is not None}
    if gains and policy != "reference":
        raise DecplmError(
            "--reference-hold-gain, --reference-feedforward and --reference-tangential-hold-gain set the reference's gains "
            "(--policy reference); a trained policy is evaluated with the gains it was trained with"
        )
    for name, value in gains.items():
        if not (math.isfinite(value) and value >= 0):
            raise DecplmError(f"{flags[name][0]} must be a finite number >= 0, got {value}")
    return gains


def _cmd_eval_plm(args: argparse.Namespace) -> None:
    import json

    from decplm.provenance import git_commit
    from decplm.sim.evaluation import EvaluationConfig, report

    _quiet_warp()
    policy = _make_plm_policy(args.policy)
    context = {**_evaluation_context(args.policy, args.low_level), **_reference_gains(args.policy, args.reference_hold_gain, args.reference_feedforward,
                                                                               args.reference_tangential_hold_gain)}
    config = EvaluationConfig(
        payload=args.payload, robot_count=args.robots, mass=args.mass, episodes=args.episodes, world_count=args.worlds,
        seed=args.seed, device=args.device, contact_height=args.contact_height, **context,
    )
    result = _run_plm_evaluation(config, policy, replay=bool(args.replay))
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report(result, git_commit()), indent=2) + "\n")
    _print_plm_summary(result.summary)
    print(f"wrote {out}")
    if args.replay:
        usd, png = _write_replay(result, Path(args.replay), f"{policy.name}, {result.summary['payload']}, {result.summary['robots']} robots")
        print(f"wrote {usd} and {png}")


def _float_list(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a comma-separated list of numbers, got {text!r}") from exc
    if not values or any(not v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected positive numbers, got {text!r}")
    return values


def _policy_pair(text: str) -> tuple[str, str]:
    """``NAME=POLICY`` (split at the first ``=``), or a bare ``POLICY`` named after itself."""
    name, _, spec = text.partition("=") if "=" in text else (text, "", text)
    if not name.strip() or not spec.strip():
        raise argparse.ArgumentTypeError(f"expected NAME=POLICY, got {text!r}")
    return name.strip(), spec.strip()


def _cmd_sweep(args: argparse.Namespace) -> None:
    from tqdm import tqdm

    from decplm.provenance import git_commit
    from decplm.sim.sweep import (
        SweepConfig,
        check_contact_height,
        expected_arm_references,
        expected_low_levels,
        pending_jobs,
        run_sweep,
        write_sweep_outputs,
    )

    _quiet_warp()
    out = Path(args.out)
    if not args.plot_only:
        config = SweepConfig(
            policies=tuple(args.policies or [("scripted", "scripted")]), parts=tuple(p.strip() for p in args.parts.split(",") if p.strip()),
            team_sizes=tuple(args.robots), masses=tuple(args.masses), mass_robot_count=args.mass_robots,
            episodes=args.episodes, world_count=args.worlds, seed=args.seed, device=args.device,
            episode_length=float(os.environ.get(EVAL_EPISODE_LENGTH_ENV, "14.0")), contact_height=args.contact_height,
        )
        gains = _reference_gains("reference", args.reference_hold_gain, args.reference_feedforward, args.reference_tangential_hold_gain)
        if gains and all(spec != "reference" for _, spec in config.policies):
            raise DecplmError("--reference-hold-gain, --reference-feedforward and --reference-tangential-hold-gain set the IK "
                              "reference's gains, and no swept policy is the reference: add --policy NAME=reference")
        check_contact_height(config)
        for _, spec in config.policies:
            _make_plm_policy(spec)  # fail on a bad policy (or --low-level file) before hours of sweeping
            _evaluation_context(spec, args.low_level)
        context = lambda spec: {**_evaluation_context(spec, args.low_level), **(gains if spec == "reference" else {})}
        jobs = pending_jobs(config, out / "sweep.csv", expected_low_levels(config, context), expected_arm_references(config, context))
        print(f"decplm: sweep: {len(jobs)} jobs to run ({args.episodes} episodes each), results in {out / 'sweep.csv'}")
        with tqdm(total=len(jobs), unit="job", desc="sweep", file=sys.stderr) as bar, _NativeStdoutSilenced():
            def on_job(job, index, total):
                if index:
                    bar.update(1)
                bar.set_postfix_str(f"{job['part']} {job['policy']} {job['payload']} N={job['robots']} m={job['mass'] or 'own'}")

            run_sweep(config, out, lambda name, spec: _make_plm_policy(spec), commit=git_commit(), on_job=on_job,
                      training_context=context)
            bar.update(bar.total - bar.n)
    if not (out / "sweep.csv").exists():
        raise DecplmError(f"no sweep results in {out / 'sweep.csv'}")
    for path in write_sweep_outputs(out / "sweep.csv", out):
        print(f"wrote {path}")


def _export_one(checkpoint: dict, source: str, onnx_path: Path) -> dict:
    """Export a checkpoint's actor (with normalizer) to ONNX, check it against torch, write a JSON sidecar."""
    import json

    import numpy as np
    import torch

    from decplm.errors import CheckpointMismatchError
    from decplm.provenance import software_versions
    from decplm.sim.evaluation import check_actor_layout
    from decplm.sim.low_level import is_locomotion_checkpoint
    from decplm.train.checkpoint import actor_critic_from_checkpoint, git_commit
    from decplm.train.export import DeployedActor, export_actor_onnx, run_onnx

    kind = "high_level"
    try:
        check_actor_layout(checkpoint, source)
    except CheckpointMismatchError as plm_error:
        if not is_locomotion_checkpoint(checkpoint):
            raise CheckpointMismatchError(f"{plm_error}; nor is it a low-level locomotion policy") from None
        kind = "low_level"
    actor_critic = actor_critic_from_checkpoint(checkpoint)
    export_actor_onnx(actor_critic, onnx_path, check=True)
    deployed = DeployedActor(actor_critic).eval()
    size = deployed.actor.mean_net[0].in_features
    observations = torch.randn(256, size, generator=torch.Generator().manual_seed(1)) * 2.0
    difference = float(np.abs(run_onnx(onnx_path, observations.numpy()) - deployed(observations).detach().numpy()).max())
    sidecar = {
        "kind": kind, "input": "observation", "output": "action", "observation_size": size,
        "action_size": checkpoint["action_size"], "observation_layout": checkpoint["observation_layout"]["policy"],
        "source": source, "source_commit": checkpoint.get("git_commit", "unknown"), "export_commit": git_commit(),
        "export_software": software_versions(), "onnx_vs_torch_max_abs_difference": difference,
    }
    if kind == "high_level":
        # Part of what the actions mean (PLMEnvConfig.ARM_REFERENCE_FIELDS): evaluation reads them back from here.
        from decplm.sim.plm_env import arm_reference_settings

        sidecar.update(arm_reference_settings((checkpoint.get("plm") or {}).get("env") or {}))
    onnx_path.with_suffix(".json").write_text(json.dumps(sidecar, indent=2) + "\n")
    return sidecar


def _cmd_export(args: argparse.Namespace) -> None:
    if args.weights_only and not args.checkpoint:
        raise DecplmError("--weights-only says what --checkpoint writes: give --checkpoint OUT.pt too")
    out = Path(args.onnx)
    checkpoint = _load_training_checkpoint(Path(args.policy))
    exported = [(out, _export_one(checkpoint, args.policy, out))]
    low_level = None
    if args.low_level:
        low_level = (_load_training_checkpoint(Path(args.low_level)), args.low_level)
    elif isinstance(checkpoint.get("low_level"), dict) and "model" in checkpoint["low_level"]:
        low_level = (checkpoint["low_level"], f"{args.policy} (bundled low-level policy)")
    if low_level is not None:
        path = out.with_name(out.stem + ".low_level.onnx")
        exported.append((path, _export_one(low_level[0], low_level[1], path)))
    for path, sidecar in exported:
        print(f"wrote {path} ({sidecar['kind']}: observation ({sidecar['observation_size']},) -> action "
              f"({sidecar['action_size']},), onnxruntime vs torch max |diff| {sidecar['onnx_vs_torch_max_abs_difference']:.2g})")
    if args.checkpoint:
        from decplm.train.checkpoint import save_checkpoint, shipping_copy, weights_copy

        copy, what = (weights_copy, "its weights only, no optimizer state") if args.weights_only else (shipping_copy, "resumable")
        save_checkpoint(args.checkpoint, copy(checkpoint))
        print(f"wrote {args.checkpoint} (the checkpoint without its pending episodes, {what}, "
              f"{Path(args.checkpoint).stat().st_size / 1e6:.2f} MB)")


def _cmd_demo(args: argparse.Namespace) -> None:
    import json
    import time

    from decplm.provenance import git_commit
    from decplm.sim.evaluation import EvaluationConfig, MLPPolicy, ReferencePolicy, ScriptedPolicy, report
    from decplm.sim.replay import plot_episode

    _quiet_warp()
    start = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    checkpoint_path, onnx_path = SHIPPED_POLICIES / "high_level.pt", SHIPPED_POLICIES / "high_level.onnx"
    context = {}
    if args.policy:  # any team `eval plm --policy` takes, e.g. assets/policies/plm_gpu_run4.pt (it carries)
        policy = _make_plm_policy(args.policy)
        context = _evaluation_context(args.policy)
    elif checkpoint_path.exists():
        policy = MLPPolicy.from_checkpoint(_load_training_checkpoint(checkpoint_path), name=str(checkpoint_path))
        context = _evaluation_context(str(checkpoint_path))
    elif onnx_path.exists():
        from decplm.sim.decentralized import DecentralizedOnnxPolicy

        policy = DecentralizedOnnxPolicy(onnx_path)
        context = _evaluation_context(str(onnx_path))
    elif (SHIPPED_POLICIES / "locomotion.pt").exists():
        context = _evaluation_context("reference")
        print(f"decplm: no shipped high-level policy in {SHIPPED_POLICIES} yet; running the IK reference's zero action "
              f"(no network: each robot reaches, squeezes, lifts and holds from its own contact frame) on {context['low_level_policy']}")
        policy = ReferencePolicy()
    else:
        print(f"decplm: no shipped policies in {SHIPPED_POLICIES}; running the scripted pinch-lift controller instead")
        policy = ScriptedPolicy()
    config = EvaluationConfig(
        payload=args.payload, robot_count=2, episodes=args.episodes, world_count=args.worlds, seed=args.seed, device=args.device,
        **context,
    )
    result = _run_plm_evaluation(config, policy, replay=True, work_dir=out, description="demo")
    (out / "metrics.json").write_text(json.dumps(report(result, git_commit()), indent=2) + "\n")
    _print_plm_summary(result.summary)
    title = f"{policy.name}, {result.summary['payload']}, 2 robots"
    usd, png = _write_replay(result, out / "replay.usda", title)
    plot = plot_episode(result.traces, 0, out / "episode.png", title=f"{title}: episode 0")
    for path in (out / "metrics.json", usd, png, plot):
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


def _cmd_bench(args: argparse.Namespace) -> None:
    module_name = {"kernels": "bench_kernels", "env": "bench_env", "train": "bench_train", "cold": "bench_cold"}[args.target]
    path = Path(__file__).resolve().parent.parent / "benchmarks" / f"{module_name}.py"
    if not path.exists():
        issue = {"kernels": 3, "env": 4, "train": 5}[args.target]
        raise NotBuiltError(f"'decplm bench {args.target}' is not built yet (tracked in issue {issue})")
    module = _load_benchmark(module_name)
    extra = {}
    if args.solver is not None and args.target != "env":
        raise DecplmError("--solver applies to 'decplm bench env' only")
    if args.robots is not None and args.target not in ("env", "cold"):
        raise DecplmError("--robots applies to 'decplm bench env' and 'decplm bench cold' only")
    if (args.phase is not None or args.tasks is not None) and args.target != "train":
        raise DecplmError("--phase and --tasks apply to 'decplm bench train' only")
    if args.target == "env":
        extra = {"robot_counts": args.robots, "solver": _solver_overrides(args.solver)}
    elif args.target == "cold":
        extra = {"robot_counts": args.robots}
    elif args.target == "train":
        extra = {"phase": args.phase, "tasks": args.tasks}
    module.run_from_cli(device=args.device, world_counts=args.worlds, json_path=args.json, **extra)


def _solver_overrides(text: str | None) -> dict:
    """``--solver`` JSON: SolverConfig fields to change, checked by name and type."""
    import dataclasses
    import json

    from decplm.sim.scene import SolverConfig

    if not text:
        return {}
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DecplmError(f"--solver is not JSON: {exc}") from exc
    # Each field's annotation (a string under postponed evaluation, e.g. "int | None") names the JSON types it takes.
    json_types = {"int": (int,), "float": (int, float), "str": (str,), "bool": (bool,), "None": (type(None),)}
    fields = {f.name: str(f.type) for f in dataclasses.fields(SolverConfig)}
    if not isinstance(data, dict) or set(data) - set(fields):
        known = ", ".join(fields)
        raise DecplmError(f"--solver takes an object of SolverConfig fields ({known}); got {text}")
    for key, value in data.items():
        names = [name.strip() for name in fields[key].split("|")]
        allowed = tuple(t for name in names for t in json_types[name])
        if not isinstance(value, allowed) or (isinstance(value, bool) and "bool" not in names):
            raise DecplmError(f"--solver {key} must be {fields[key]}, got {value!r}")
    return data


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

    p = author_kinds.add_parser("payload", help="write a payload (rigid body) as USD")
    p.add_argument("--kind", choices=PAYLOAD_KINDS, required=True)
    p.add_argument("--size", type=float, nargs=3, metavar=("X", "Y", "Z"), help="box size [m] (box only)")
    p.add_argument("--mass", type=float, help="payload mass [kg]")
    p.add_argument("-o", "--output", required=True, type=_usd_output, help="output .usda path")
    p.set_defaults(func=_cmd_author_payload)

    p = author_kinds.add_parser("scene", help="write a team scene: payload, N robots and their contact frames")
    p.add_argument("--payload", required=True, help=f"one of {', '.join(PAYLOAD_KINDS)} or a payload .usd(a) file")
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
    p.add_argument("--distributed", action="store_true",
                   help="one of several processes started by torchrun (one per GPU; NCCL on GPUs, gloo on CPUs)")
    p.set_defaults(func=_cmd_train_locomotion)
    p = train_kinds.add_parser("plm", help="MAPPO for the high-level pinch-lift-move policy")
    p.add_argument("--variant", default="const+,cf+", help="const+|const- , cf+|cf_init (default: const+,cf+)")
    p.add_argument("--robots", type=_positive_int, default=2, help="robots per world while training (default: 2)")
    p.add_argument("--phase", default="auto", choices=("1", "2", "3", "auto"),
                   help="train one curriculum phase only, or auto: 1 -> 2 -> 3 by the success rule (default)")
    p.add_argument("--init", help="checkpoint to take the networks from (e.g. phase 2 from a phase-1 run)")
    p.add_argument("--init-noise", choices=("checkpoint", "config"), default="checkpoint",
                   help="with --init: keep the checkpoint's exploration noise (default) or restart it at the config's "
                   "init_noise_std (in phase 3: curriculum.phase3_init_noise_std)")
    p.add_argument("--resume", help="run directory to resume from")
    p.add_argument("--out", help="run directory to write")
    p.add_argument("--device", default=None, type=_device, help="cpu, cuda or cuda:N (default: cuda if present)")
    p.add_argument("--worlds", type=_positive_int, help="parallel worlds (default: 2048 on a GPU, 64 on a CPU)")
    p.add_argument("--iterations", type=_positive_int, help="total iterations of the run")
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
    p.add_argument("--json", required=True)
    p.set_defaults(func=_cmd_eval_locomotion)
    p = eval_kinds.add_parser("plm", help="evaluate a team on a payload or scene (the paper's protocol, SPEC 6)")
    p.add_argument("--policy", required=True, help="a PLM training checkpoint (.pt), an exported actor (.onnx, one "
                   "session per robot), 'scripted' (the scripted pinch-lift controller) or 'reference' (the zero action on the "
                   "IK arm reference, walking on the shipped low level unless --low-level)")
    p.add_argument("--payload", required=True, help=f"one of {', '.join(PAYLOAD_KINDS)}, a payload .usd(a) or a scene .usd(a)")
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
                   "low level that leans into the pinch by itself, assets/policies/locomotion_pinch.pt)")
    p.add_argument("--reference-feedforward", type=float, help="--policy reference: the share of the carry's base "
                   "velocity it commands (default 0: it stands and holds)")
    p.add_argument("--reference-tangential-hold-gain", type=float, help="--policy reference: its base hold along the "
                   "payload's face [1/s] (default 0: a drift along the face is left alone)")
    p.add_argument("--replay", type=_usd_output, help="write the first episode as time-sampled USD to this .usda, .usdc or "
                   ".usd file (and a PNG snapshot beside it)")
    p.set_defaults(func=_cmd_eval_plm)

    # sweep -------------------------------------------------------------------------------------------
    p = verbs.add_parser("sweep", help="the paper's sweeps: team sizes, masses, out-of-distribution payloads")
    p.add_argument("--policy", dest="policies", action="append", type=_policy_pair, metavar="NAME=POLICY",
                   help="a variant to sweep, repeatable: e.g. --policy 'const+,cf+=runs/a/last.pt' --policy "
                   "'const+,cf_init=runs/b/last.pt'; POLICY as for eval plm (default: scripted)")
    p.add_argument("--parts", default="team,mass,ood", help="which sweeps: team,mass,ood (default: all)")
    p.add_argument("--robots", type=_int_list, default=list(range(2, 11)), help="team sizes of the team sweep (default: 2..10)")
    p.add_argument("--masses", type=_float_list, default=[2.0, 5.0, 10.0, 15.0, 20.0], help="masses [kg] of the mass sweep")
    p.add_argument("--mass-robots", type=_positive_int, default=2, help="team size of the mass sweep (default: 2)")
    p.add_argument("--episodes", type=_positive_int, default=500, help="episodes per configuration (default: 500)")
    p.add_argument("--worlds", type=_positive_int, help="worlds per configuration (default: 500 on a GPU, 4 on a CPU)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default=None, type=_device, help="cpu, cuda or cuda:N (default: cuda if present)")
    p.add_argument("--out", required=True, help="folder for sweep.csv (appended; done rows are skipped), figures, ood_table.md")
    p.add_argument("--low-level", help="frozen low-level locomotion checkpoint for every policy (default: the one each "
                   "was trained with; 'reference': the shipped one; 'scripted' and a policy without one: hold the stance); sweep.csv records "
                   "it per row and refuses a policy's rows from another, so give each low level its own --out")
    p.add_argument("--contact-height", type=float, help=CONTACT_HEIGHT_HELP + " in every job (sweep.csv keeps one height: "
                   "rows of another need another --out)")
    p.add_argument("--reference-hold-gain", type=float, help="the swept reference's (--policy NAME=reference) base hold [1/s] "
                   "(default 3; 0 with --low-level assets/policies/locomotion_pinch.pt); sweep.csv records the gains per row "
                   "and refuses a policy's rows with others")
    p.add_argument("--reference-feedforward", type=float, help="the swept reference's carry feed-forward (default 0: it stands "
                   "and holds)")
    p.add_argument("--reference-tangential-hold-gain", type=float, help="the swept reference's base hold along the payload's "
                   "face [1/s] (default 0)")
    p.add_argument("--plot-only", action="store_true", help="only redraw figures and the table from an existing sweep.csv")
    p.set_defaults(func=_cmd_sweep)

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
                   help="train: locomotion, plm or both (default locomotion,plm)")
    p.add_argument("--solver", default=None, help='env: SolverConfig fields to change, as JSON, e.g. \'{"iterations": 10}\' '
                   "(recorded in each row)")
    p.set_defaults(func=_cmd_bench)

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
                        "(e.g. assets/policies/plm_gpu_run4.pt, which carries)")
    p.add_argument("--payload", default="box", help=f"one of {', '.join(PAYLOAD_KINDS)} or a payload .usd(a) file (default: box)")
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


def main(argv: list[str] | None = None) -> int:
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
