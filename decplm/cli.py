"""The ``decplm`` command line.

This is the only module that parses arguments. Every verb turns its arguments into config objects and
calls library code; errors a user can fix (bad input) are raised as :class:`decplm.errors.DecplmError`
and printed as one line with a non-zero exit.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
from pathlib import Path
from typing import Callable

from decplm.errors import DecplmError, NotBuiltError

PAYLOAD_KINDS = ("box", "log", "barrel", "couch")


def _positive_int(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {value}")
    return value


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

    config = SceneConfig(payload=args.payload, robot_count=args.robots, mass=args.mass, seed=args.seed, arm_preset=args.arm)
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


def _locomotion_overrides() -> dict:
    import json

    path = os.environ.get(LOCOMOTION_CONFIG_ENV)
    if not path:
        return {}
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise DecplmError(f"cannot read {LOCOMOTION_CONFIG_ENV}={path}: {exc}") from exc


def _cmd_train_locomotion(args: argparse.Namespace) -> None:
    import json
    import time

    from decplm.sim.locomotion_env import LocomotionEnv, LocomotionEnvConfig
    from decplm.sim.scene import default_device
    from decplm.sim.torch_bridge import TorchVecEnv
    from decplm.train import RunnerConfig, train

    device = args.device or default_device()
    overrides = _locomotion_overrides()
    if args.resume:
        run_dir = Path(args.resume)
        if not (run_dir / "checkpoints" / "last.pt").exists():
            raise DecplmError(f"nothing to resume: {run_dir / 'checkpoints' / 'last.pt'} does not exist")
    else:
        run_dir = Path(args.out or f"runs/locomotion-{time.strftime('%Y%m%d-%H%M%S')}")
    env_data = LocomotionEnvConfig().to_dict()
    saved = run_dir / LOCOMOTION_ENV_FILE
    if args.resume and saved.exists():
        env_data = json.loads(saved.read_text())
    env_data = _merge(env_data, overrides.get("env", {}))
    default_worlds = 4096 if device.startswith("cuda") else 64
    env_data["world_count"] = args.worlds or (env_data["world_count"] if args.resume else default_worlds)
    env_config = LocomotionEnvConfig.from_dict(env_data)
    runner_data = RunnerConfig().to_dict()
    if args.resume and (run_dir / "config.json").exists():
        runner_data = json.loads((run_dir / "config.json").read_text())
    runner_data = _merge(runner_data, overrides.get("runner", {}))
    if args.iterations:
        runner_data["max_iterations"] = args.iterations
    runner_config = RunnerConfig.from_dict(runner_data)
    run_dir.mkdir(parents=True, exist_ok=True)
    saved.write_text(json.dumps(env_config.to_dict(), indent=2) + "\n")
    print(f"decplm: training locomotion on {device}, {env_config.world_count} worlds, run dir {run_dir}")
    env = LocomotionEnv(env_config, device=device)
    train(TorchVecEnv(env), runner_config, run_dir, resume=bool(args.resume))
    print(f"wrote {run_dir / 'checkpoints' / 'last.pt'}")


def _cmd_eval_locomotion(args: argparse.Namespace) -> None:
    import dataclasses
    import json

    import warp as wp

    from decplm.errors import CheckpointMismatchError
    from decplm.sim.locomotion_env import LocomotionEnv, LocomotionEnvConfig, LocomotionEvalConfig, evaluate_locomotion
    from decplm.sim.policy_weights import FrozenMLP, mlp_weights_from_state_dict
    from decplm.sim.scene import default_device
    from decplm.train.checkpoint import git_commit, load_checkpoint
    from decplm.train.env import ObservationLayout, ObservationTerm

    policy_path = Path(args.policy)
    if not policy_path.exists():
        raise DecplmError(f"policy {policy_path} does not exist")
    checkpoint = load_checkpoint(policy_path)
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
    env_data = _merge(env_data, _locomotion_overrides().get("env", {}))
    env_data["world_count"] = min(args.episodes, 500 if device.startswith("cuda") else 32)
    env_data["seed"] = args.seed
    env_config = LocomotionEnvConfig.from_dict(env_data)
    env_config = dataclasses.replace(
        env_config,
        noise=dataclasses.replace(env_config.noise, enabled=True),
        terminations=dataclasses.replace(env_config.terminations, episode_length=_locomotion_overrides().get("eval_episode_length", 14.0)),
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
    module_name = {"kernels": "bench_kernels", "env": "bench_env", "train": "bench_train"}[args.target]
    path = Path(__file__).resolve().parent.parent / "benchmarks" / f"{module_name}.py"
    if not path.exists():
        issue = {"kernels": 3, "env": 4, "train": 5}[args.target]
        raise NotBuiltError(f"'decplm bench {args.target}' is not built yet (tracked in issue {issue})")
    module = _load_benchmark(module_name)
    module.run_from_cli(device=args.device, world_counts=args.worlds, json_path=args.json)


# ----------------------------------------------------------------------------------------------------
# parser
# ----------------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="decplm",
        description="Decentralized pinch-lift-move: train and evaluate teams of quadrupeds with arms "
        "carrying an ungraspable payload (Warp + Newton + MuJoCo-Warp).",
    )
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="VERB")

    # author ------------------------------------------------------------------------------------------
    author = verbs.add_parser("author", help="write robot, payload and scene USD files")
    author_kinds = author.add_subparsers(dest="what", required=True, metavar="WHAT")

    p = author_kinds.add_parser("robot", help="write the Go2 + D1-550-style arm robot as USD")
    p.add_argument("-o", "--output", required=True, help="output .usda path")
    p.add_argument("--arm", choices=("sim", "d1"), default="sim", help="arm actuator preset (default: sim)")
    p.set_defaults(func=_cmd_author_robot)

    p = author_kinds.add_parser("payload", help="write a payload (rigid body) as USD")
    p.add_argument("--kind", choices=PAYLOAD_KINDS, required=True)
    p.add_argument("--size", type=float, nargs=3, metavar=("X", "Y", "Z"), help="box size [m] (box only)")
    p.add_argument("--mass", type=float, help="payload mass [kg]")
    p.add_argument("-o", "--output", required=True, help="output .usda path")
    p.set_defaults(func=_cmd_author_payload)

    p = author_kinds.add_parser("scene", help="write a team scene: payload, N robots and their contact frames")
    p.add_argument("--payload", required=True, help=f"one of {', '.join(PAYLOAD_KINDS)} or a payload .usd(a) file")
    p.add_argument("--robots", type=int, required=True, help="team size N (1..10)")
    p.add_argument("--mass", type=float, help="payload mass [kg] (default: the payload's own)")
    p.add_argument("--seed", type=int, default=0, help="seed for anything random in the layout")
    p.add_argument("--arm", choices=("sim", "d1"), default="sim", help="arm actuator preset (default: sim)")
    p.add_argument("-o", "--output", required=True, help="output .usda path")
    p.set_defaults(func=_cmd_author_scene)

    # train -------------------------------------------------------------------------------------------
    train = verbs.add_parser("train", help="train the low-level locomotion or the high-level PLM policy")
    train_kinds = train.add_subparsers(dest="what", required=True, metavar="WHAT")
    p = train_kinds.add_parser("locomotion", help="PPO for the low-level velocity-tracking policy")
    p.add_argument("--device", default=None)
    p.add_argument("--worlds", type=_positive_int)
    p.add_argument("--iterations", type=_positive_int)
    p.add_argument("--resume", help="run directory to resume from")
    p.add_argument("--out", help="run directory to write")
    p.set_defaults(func=_cmd_train_locomotion)
    p = train_kinds.add_parser("plm", help="MAPPO for the high-level pinch-lift-move policy")
    p.add_argument("--variant", default="const+,cf+")
    p.add_argument("--robots", type=_positive_int, default=2)
    p.add_argument("--phase", default="auto", choices=("1", "2", "3", "auto"))
    p.add_argument("--init")
    p.add_argument("--resume")
    p.add_argument("--out")
    p.add_argument("--device", default=None)
    p.set_defaults(func=_not_built("train plm", 6))

    # eval --------------------------------------------------------------------------------------------
    evaluate = verbs.add_parser("eval", help="evaluate a policy with the paper's protocol")
    eval_kinds = evaluate.add_subparsers(dest="what", required=True, metavar="WHAT")
    p = eval_kinds.add_parser("locomotion", help="evaluate the low-level policy")
    p.add_argument("--policy", required=True)
    p.add_argument("--episodes", type=_positive_int, default=500)
    p.add_argument("--device", default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", required=True)
    p.set_defaults(func=_cmd_eval_locomotion)
    p = eval_kinds.add_parser("plm", help="evaluate a team on a payload or scene")
    p.add_argument("--policy", required=True)
    p.add_argument("--payload", required=True)
    p.add_argument("--robots", type=_positive_int)
    p.add_argument("--mass", type=float)
    p.add_argument("--episodes", type=_positive_int, default=500)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default=None)
    p.add_argument("--json", required=True)
    p.add_argument("--replay")
    p.set_defaults(func=_not_built("eval plm", 7))

    # bench -------------------------------------------------------------------------------------------
    p = verbs.add_parser("bench", help="benchmark kernels, the environment or training")
    p.add_argument("target", choices=("kernels", "env", "train"))
    p.add_argument("--device", default=None, help="cpu, cuda or cuda:N (default: cuda if present)")
    p.add_argument("--worlds", type=_int_list, default=None, help="comma-separated world counts")
    p.add_argument("--json", required=True, help="output JSON path (a Markdown table is written beside it)")
    p.set_defaults(func=_cmd_bench)

    # export / demo -----------------------------------------------------------------------------------
    p = verbs.add_parser("export", help="export policies as ONNX")
    p.add_argument("--policy", required=True)
    p.add_argument("--onnx", required=True)
    p.set_defaults(func=_not_built("export", 7))

    p = verbs.add_parser("demo", help="the main job: shipped policies, 2 robots, box")
    p.add_argument("--device", default=None)
    p.set_defaults(func=_not_built("demo", 7))
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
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
