"""The low-level locomotion task's runs: the configs a ``decplm train locomotion`` run trains with, its training,
and the evaluation of a checkpoint (``decplm eval locomotion``).

A run's configs come from the defaults (or, when resuming, the ones the run saved: ``locomotion_env.json`` and
``config.json`` in its run directory) with the ``DECPLM_LOCOMOTION_CONFIG`` file's overrides
(:func:`decplm.overrides.locomotion_overrides`) over them, checked field by field.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from decplm.errors import CheckpointMismatchError, DecplmError
from decplm.overrides import LOCOMOTION_CONFIG_ENV, apply_overrides, locomotion_overrides
from decplm.sim.locomotion_env import LocomotionEnvConfig
from decplm.train.distributed import DistributedContext, broadcast_object, process_seed
from decplm.train.runner import RunnerConfig, resume_run_dir

LOCOMOTION_ENV_FILE = "locomotion_env.json"
"""The environment config a training run writes into its run directory (read back by resume and eval)."""


def locomotion_env_config(saved: dict[str, Any], overrides: dict[str, Any]) -> LocomotionEnvConfig:
    """A ``LocomotionEnvConfig`` from a saved (or default) dict, read leniently so that a run saved by an older
    version resumes, with the ``env`` part of ``DECPLM_LOCOMOTION_CONFIG`` over it, checked strictly: a misspelt
    field is an error naming the valid ones, not a setting silently ignored."""
    return apply_overrides(LocomotionEnvConfig.from_dict(saved), overrides.get("env", {}), f"{LOCOMOTION_CONFIG_ENV}.env")


@dataclass(frozen=True)
class LocomotionRun:
    """What a ``train locomotion`` run trains with, as :func:`start_locomotion_run` settled it."""

    run_dir: Path
    """The run directory (new, or the one resumed)."""
    device: str
    """The Warp device this process trains on."""
    env_config: LocomotionEnvConfig
    """The run's env config (the run's seed; each process of a distributed run derives its own)."""
    runner_config: RunnerConfig
    """The trainer's config."""
    resume: bool
    """The run continues from ``run_dir/checkpoints/last.pt``."""


def start_locomotion_run(
    *,
    device: str | None,
    worlds: int | None,
    iterations: int | None,
    resume: str | None,
    out: str | None,
    context: DistributedContext,
) -> LocomotionRun:
    """Settle a ``train locomotion`` run's configs and write its env config into its run directory.

    Args:
        device: the device asked for (None: CUDA if present); a distributed run trains on ``context.device``.
        worlds: worlds per process (None: 4096 on a GPU, 64 on a CPU; a resumed run keeps its own).
        iterations: the run's total iterations (None: as configured or saved).
        resume: a run directory to continue (``--resume``), or None for a new run.
        out: the new run's directory (None: ``runs/locomotion-<time>``, rank 0's clock in a distributed run).
        context: where this process sits among the training processes (only the main one writes).

    Raises:
        DecplmError: ``resume`` is no run directory, or the override file is unreadable or names unknown fields.
    """
    from decplm.sim.scene import default_device

    device = str(context.device) if context.enabled else device or default_device()
    overrides = locomotion_overrides()
    if resume:
        run_dir = resume_run_dir(resume)
    else:
        run_dir = Path(out or f"runs/locomotion-{time.strftime('%Y%m%d-%H%M%S')}")
        if context.enabled:
            run_dir = Path(broadcast_object(str(run_dir)))  # rank 0's clock names the one shared folder
    env_data = LocomotionEnvConfig().to_dict()
    saved = run_dir / LOCOMOTION_ENV_FILE
    if resume and saved.exists():
        env_data = json.loads(saved.read_text())
    env_config = locomotion_env_config(env_data, overrides)
    default_worlds = 4096 if device.startswith("cuda") else 64
    env_config = dataclasses.replace(env_config, world_count=worlds or (env_config.world_count if resume else default_worlds))
    runner_data = RunnerConfig().to_dict()
    if resume and (run_dir / "config.json").exists():
        runner_data = json.loads((run_dir / "config.json").read_text())
    runner_config = apply_overrides(RunnerConfig.from_dict(runner_data), overrides.get("runner", {}), f"{LOCOMOTION_CONFIG_ENV}.runner")
    if iterations:
        runner_config = dataclasses.replace(runner_config, max_iterations=iterations)
    context.barrier()  # every process has read the saved configs before rank 0 rewrites them
    if context.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        saved.write_text(json.dumps(env_config.to_dict(), indent=2) + "\n")
    return LocomotionRun(run_dir, device, env_config, runner_config, bool(resume))


def train_locomotion_run(
    run: LocomotionRun, context: DistributedContext, *, time_limit_s: float | None = None, time_limit_start: float | None = None
) -> Path:
    """Train ``run`` in this process (each process of a distributed run on its own worlds, with its own seed);
    returns the last checkpoint's path. ``time_limit_s`` and ``time_limit_start`` as for :func:`decplm.train.train`."""
    from decplm.sim.locomotion_env import LocomotionEnv
    from decplm.sim.torch_bridge import TorchVecEnv
    from decplm.train.runner import train

    env_config = run.env_config
    if context.enabled:
        # Each process simulates its own worlds: its own seed (the run dir keeps the run's seed).
        env_config = dataclasses.replace(env_config, seed=process_seed(env_config.seed, context.rank))
    env = LocomotionEnv(env_config, device=run.device)
    train(TorchVecEnv(env), run.runner_config, run.run_dir, resume=run.resume, time_limit_s=time_limit_s,
          time_limit_start=time_limit_start)
    return run.run_dir / "checkpoints" / "last.pt"


def evaluate_locomotion_checkpoint(
    policy: str | Path,
    *,
    episodes: int,
    seed: int,
    device: str | None,
    conditions: tuple[str, ...],
    walk_check: bool = False,
    diagnose_falls: bool = False,
    carry_check: int | None = None,
) -> dict[str, Any]:
    """``decplm eval locomotion``'s report: a locomotion checkpoint evaluated under each of ``conditions``.

    The env config is the run's own where the checkpoint sits in its run directory (``RUN/checkpoints/x.pt``),
    else the defaults, with the ``DECPLM_LOCOMOTION_CONFIG`` file's ``env`` over it, observation noise on and
    episodes of its ``eval_episode_length`` (default 14 s).

    Args:
        policy: the checkpoint.
        episodes: episodes per condition.
        seed: the env's seed.
        device: the Warp device (None: CUDA if present).
        conditions: names among :data:`decplm.sim.locomotion_env.LOCOMOTION_EVAL_CONDITIONS`.
        walk_check: add ``walk_check`` (:func:`decplm.sim.locomotion_env.walk_check`).
        diagnose_falls: add each condition's ``falls`` (:func:`decplm.sim.locomotion_diagnosis.fall_diagnosis`).
        carry_check: add ``carry_check`` (:func:`run_carry_check`) of that many episodes; None: none.

    Returns:
        The report: the first condition's figures at the top level, each condition's under its name, and how it
        was run (conditions, episodes, episode length, policy, ``env_config``: the run's env file it read or
        ``"defaults"``, seed, device, commit).

    Raises:
        DecplmError: the checkpoint is missing.
        CheckpointMismatchError: it is a pinch-lift-move checkpoint, or not a locomotion policy.
    """
    from decplm.checkpoints import load_checkpoint
    from decplm.provenance import git_commit
    from decplm.sim.devices import device_name
    from decplm.sim.locomotion_env import LocomotionEnv, LocomotionEvalConfig, evaluate_locomotion_conditions
    from decplm.sim.locomotion_env import walk_check as run_walk_check
    from decplm.sim.policy_weights import mlp_weights_from_state_dict
    from decplm.sim.scene import default_device
    from decplm.train.env import ObservationLayout, ObservationTerm

    policy_path = Path(policy)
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
    device = device or default_device()
    # The run's own env config where it sits beside the checkpoint (run_dir/checkpoints/x.pt), else defaults.
    env_data = LocomotionEnvConfig().to_dict()
    saved = policy_path.parent.parent / LOCOMOTION_ENV_FILE
    if saved.exists():
        env_data = json.loads(saved.read_text())
    overrides = locomotion_overrides()
    env_config = locomotion_env_config(env_data, overrides)
    env_config = dataclasses.replace(
        env_config,
        world_count=min(episodes, 500 if device.startswith("cuda") else 32),
        seed=seed,
        noise=dataclasses.replace(env_config.noise, enabled=True),
        terminations=dataclasses.replace(env_config.terminations, episode_length=overrides.get("eval_episode_length", 14.0)),
    )
    by_condition = evaluate_locomotion_conditions(env_config, weights, conditions, LocomotionEvalConfig(episodes=episodes, record_episodes=diagnose_falls), device)
    first = next(iter(by_condition.values()))
    report = {
        # The first condition's figures (by default ``undisturbed``), kept at the top level for older readers.
        "lin_vel_error": first["lin_vel_error"],
        "ang_vel_error": first["ang_vel_error"],
        "fall_rate": first["fall_rate"],
        "command_sets": first["command_sets"],
        **by_condition,
        "conditions": list(conditions),
        "episodes": episodes,
        "episode_length": env_config.terminations.episode_length,
        "policy": str(policy_path),
        "env_config": str(saved) if saved.exists() else "defaults",
        "seed": seed,
        "device": device_name(device) if device.startswith("cuda") else "cpu",
        "commit": git_commit(),
    }
    if walk_check:
        report["walk_check"] = run_walk_check(weights, env_config, seed=seed, device=device)
    if carry_check:
        report["carry_check"] = run_carry_check(policy_path, episodes=carry_check, seed=seed, device=device,
                                                episode_length=overrides.get("eval_episode_length"))
    return report


CARRY_CHECK_KEYS = ("drop_rate", "fall_rate", "never_lifted_episodes", "dropped_episodes", "fallen_episodes",
                    "robot_contact_episodes", "normal_force_per_robot", "lin_vel_error", "ang_vel_error", "height_error")
"""What :func:`run_carry_check` reports of its evaluation (the ``decplm eval plm`` JSON's keys)."""


def run_carry_check(policy: str | Path, *, episodes: int, seed: int, device: str | None,
                    episode_length: float | None = None) -> dict[str, Any]:
    """Does a low level hold the squeeze? The IK reference (``decplm eval plm --policy reference``, which walks on
    whatever legs it is given) pinches, lifts and carries the 2-robot box on ``policy`` under the protocol.

    Falling less under the pinch load is not enough to carry: a low level that gives way to the squeeze drops the
    payload far more often (docs/results/locomotion). Compare the figures with the shipped low level's.

    Returns:
        :data:`CARRY_CHECK_KEYS` of the evaluation, with its ``episodes``, ``payload``, ``robots``, ``mass`` and
        ``low_level`` (the legs it walked on, ``name@sha256[:12]``, as the sweeps' rows name them).
    """
    from decplm.sim.evaluation import EvaluationConfig, ReferencePolicy, evaluate_plm
    from decplm.sim.policy_sources import evaluation_context
    from decplm.sim.sweep import low_level_label

    config = EvaluationConfig(payload="box", robot_count=2, episodes=episodes, seed=seed, device=device,
                              **evaluation_context("reference", str(policy)),
                              **({"episode_length": episode_length} if episode_length is not None else {}))
    summary = evaluate_plm(config, ReferencePolicy()).summary
    return {**{key: summary[key] for key in CARRY_CHECK_KEYS if key in summary},
            **{key: summary[key] for key in ("episodes", "payload", "robots", "mass")},
            "low_level": low_level_label(summary.get("low_level"))}
