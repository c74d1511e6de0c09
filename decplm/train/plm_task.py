"""The PLM training task: a run's config, the training scene, its contact-set bank and the environment a baseline
trains on.

:func:`start_plm_run` settles a ``decplm train plm`` run's config (the arguments, or a resumed run's
``plm_config.json``, with ``DECPLM_PLM_CONFIG`` over either) and :func:`train_plm_run` trains it on its low level
(:func:`run_low_level`).

:func:`make_plm_training_env` authors the training scene (a box and N robots), samples a cached bank of
random force-closure contact sets on the box (:mod:`decplm.sim.contact_bank`; another ``training_payload`` trains
on the one contact set its scene plans), builds the
:class:`~decplm.sim.plm_env.PLMEnv` for the chosen variant, sees it through the zero-copy bridge
(:class:`decplm.sim.torch_bridge.PLMTrainingEnv`, which also carries the curriculum hooks) and wraps it as the
chosen baseline sees it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from decplm.checkpoints import load_checkpoint
from decplm.errors import DecplmError
from decplm.kernels.observations import ObservationConfig
from decplm.kernels.rewards import RewardConfig
from decplm.overrides import PLM_CONFIG_ENV, apply_overrides, merge_dicts, read_overrides_file
from decplm.sim.contact_bank import default_cache_dir, sample_box_bank, training_force_closure
from decplm.sim.plm_env import LowLevelController, PLMEnv, PLMEnvConfig
from decplm.sim.torch_bridge import MixedPLMTrainingEnv, PLMTrainingEnv
from decplm.train.distributed import DistributedContext
from decplm.train.env import FlattenAgentsEnv, VecEnv
from decplm.train.plm import (
    CurriculumState,
    PLMTrainingConfig,
    Variant,
    contact_frame_observation,
    train_plm,
    wrap_for_baseline,
)
from decplm.usd.scene import MAX_ROBOTS, SceneConfig, resolve_payload, write_scene_usd

PLM_CONFIG_FILE = "plm_config.json"
"""The PLM training config a run writes into its run directory (read back by resume)."""


def training_scene_config(robot_count: int, payload: str = "box", mass: float | None = None) -> SceneConfig:
    """The training scene: by default the paper's box for the team size (0.5 × 0.4 × 0.7 m for 2 robots); a mesh
    ``payload`` needs its ``mass`` [kg] (None keeps the payload's own)."""
    return SceneConfig(payload=payload, robot_count=robot_count, mass=mass)


def training_bank_arguments(config: PLMTrainingConfig, env_config: PLMEnvConfig, seed: int | None = None) -> dict:
    """The :func:`~decplm.sim.contact_bank.sample_box_bank` arguments of a run that trains on the box: sets the team
    can hold at the payload's mass on the lowest friction the run draws (``contact_set_max_pad_force`` a pad), drawn
    with ``seed`` (None: ``config.seed``)."""
    scene_config = training_scene_config(config.robot_count, config.training_payload, config.training_payload_mass)
    return {"payload": resolve_payload(scene_config), "robot_count": config.robot_count, "set_count": config.contact_set_count,
            "seed": config.seed if seed is None else seed,
            "force_closure": training_force_closure(env_config.randomization.friction_range),
            "max_pad_force": config.contact_set_max_pad_force}


def make_plm_training_env(
    config: PLMTrainingConfig,
    device: str,
    work_dir: Path | str,
    low_level: LowLevelController | dict | str | None = None,
    bank_cache_dir: Path | str | None = "default",
) -> VecEnv:
    """The training environment of a run, wrapped for its baseline.

    Args:
        config: the run's configuration (variant, team size, world count, seeds, start phase, payloads).
        device: Warp device (``cpu``, ``cuda:0``).
        work_dir: where the training scene USD is written (the run directory).
        low_level: the frozen locomotion controller, or the checkpoint (path or bundle) to build it from (needed
            for several training payloads: one controller per payload's worlds); None loads
            ``config.low_level_policy`` if it names one, else holds the nominal stance (no walking).
        bank_cache_dir: folder of cached contact-set banks; ``"default"`` for :func:`default_cache_dir`,
            None to plan without a cache.

    Returns:
        A :class:`~decplm.train.env.VecEnv` with the :class:`~decplm.train.plm.CurriculumEnv` hooks: one
        :class:`~decplm.sim.torch_bridge.PLMTrainingEnv`, or for several training payloads a
        :class:`~decplm.sim.torch_bridge.MixedPLMTrainingEnv` of one each (their worlds in ``training_payload``'s
        order, seeds ``seed``, ``seed + 1``, ...; every part's box sets are drawn with ``seed`` itself, so a team size
        in a mixed run trains on the bank a run of that size alone would, shipped in ``decplm/data/contact_banks`` for
        the default seed, instead of sampling a new one: minutes of host time at 6-10 robots).

    Raises:
        DecplmError: ``config.env`` names a field the training config owns or one that does not exist, or a built
            controller is given for several training payloads.
    """
    owned = sorted(set(config.env) & {"world_count", "device", "seed", "phase", "observation"})
    if owned:
        raise DecplmError(f"env.{owned[0]} is set by the training config (world_count, seed, curriculum, variant), not by env overrides")
    work_dir = Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    payloads = config.training_payloads
    if len(payloads) > 1 and low_level is not None and not isinstance(low_level, (dict, str, Path)):
        raise DecplmError("several training payloads need the low-level checkpoint (a path or bundle), not one built controller")
    if low_level is None:
        low_level = config.low_level_policy or None
    pooled = config.runner.model.critic_kind == "pooled"
    groups = config.training_groups()
    several_sizes = len({robots for _, robots in groups}) > 1
    names = [f"{Path(payload).stem}{robots if several_sizes else ''}" for payload, robots in groups]
    if len(set(names)) != len(names):
        names = [f"{index}:{name}" for index, name in enumerate(names)]
    parts, part_names, k = [], [], config.payload_parts
    for index, ((payload, robots), worlds) in enumerate(zip(groups, config.training_world_counts())):
        for split, split_worlds in enumerate(worlds // k + (j < worlds % k) for j in range(k)):
            number = index * k + split  # the part's seed offset and scene
            scene_name = f"training_scene_{robots}r.usda" if len(payloads) * k == 1 else f"training_scene_{robots}r_{number}.usda"
            part_config = replace(config, training_payload=payload, training_payload_shares=None, robot_count=robots,
                                  world_count=split_worlds, seed=config.seed + number, payload_parts=1)
            part = _payload_training_env(part_config, device, work_dir / scene_name, low_level, bank_cache_dir, bank_seed=config.seed)
            # One row per robot, the critic's input padded to the largest team: every team size, one critic.
            parts.append(FlattenAgentsEnv(part, slots=MAX_ROBOTS - 1) if pooled else part)
            part_names.append(names[index])
    if len(parts) == 1:
        return wrap_for_baseline(parts[0], config.baseline)
    return wrap_for_baseline(MixedPLMTrainingEnv(parts, part_names, overlap_steps=config.overlap_payload_steps), config.baseline)


def _payload_training_env(
    config: PLMTrainingConfig, device: str, scene_file: Path, low_level, bank_cache_dir, bank_seed: int | None = None,
) -> PLMTrainingEnv:
    """One training payload's environment (``config.training_payload`` a single payload, ``config.world_count`` its
    worlds): its scene written to ``scene_file``, the box's contact-set bank (drawn with ``bank_seed``, None:
    ``config.seed``) or the scene's one planned set."""
    scene_config = training_scene_config(config.robot_count, config.training_payload, config.training_payload_mass)
    scene_path = write_scene_usd(scene_file, scene_config)
    rate, masked, share = contact_frame_observation(config, CurriculumState(phase=config.curriculum.start_phase))
    env_config = PLMEnvConfig(
        world_count=config.world_count,
        device=device,
        seed=config.seed,
        phase=config.curriculum.start_phase,
        rewards=RewardConfig(use_constellation=config.variant.constellation),
        observation=ObservationConfig(cf_init=masked, contact_frame_update_rate=rate, contact_frame_hold=config.annealing.contact_frame_hold,
                                      cf_init_world_share=share),
        stagger_episodes=True,  # every reset of all worlds (start, resume, phase or cf-rate switch) would sync them
    )
    env_config = apply_overrides(env_config, config.env, "env")
    cache = default_cache_dir() if bank_cache_dir == "default" else bank_cache_dir
    bank = None  # another payload: the one contact set its scene plans (PLMEnv's default)
    if config.training_payload == "box":
        bank = sample_box_bank(**training_bank_arguments(config, env_config, bank_seed), cache_dir=cache)
    if isinstance(low_level, (dict, str, Path)):
        from decplm.sim.low_level import FrozenLocomotionController

        low_level = FrozenLocomotionController.from_checkpoint(low_level, config.world_count, config.robot_count, device)
    env = PLMEnv(scene_path, env_config, contact_sets=bank, low_level=low_level)
    return PLMTrainingEnv(env, config.success)


def check_warm_start(init: str | Path) -> None:
    """Refuse a warm start (``--init``) from a file that is missing or is a low-level locomotion checkpoint."""
    from decplm.errors import CheckpointMismatchError
    from decplm.sim.low_level import is_locomotion_checkpoint

    if not Path(init).exists():
        raise DecplmError(f"--init checkpoint {init} does not exist")
    if is_locomotion_checkpoint(load_checkpoint(init)):
        raise CheckpointMismatchError(
            f"--init {init} is a low-level locomotion checkpoint (leg targets from a velocity command), not a "
            "pinch-lift-move one: --init takes a `decplm train plm` checkpoint; give a low level with --low-level"
        )


def bundled_sha256(path: str | Path) -> str | None:
    """The hash of the low level ``path`` holds now: a locomotion file's own, or the one a high-level checkpoint
    bundles (what ``--init`` records); an unreadable file counts as changed, a missing one as unknown (None)."""
    from decplm.sim.low_level import low_level_bundle

    if not Path(path).is_file():
        return None
    try:
        return low_level_bundle(path).get("sha256")
    except DecplmError:
        return "unreadable"


def run_low_level(
    config: PLMTrainingConfig, run_dir: Path | str, *, resume: bool, init: str | None, low_level: str | None, verbose: bool
) -> tuple[PLMTrainingConfig, dict | None]:
    """``(config, bundle)``: the low-level policy a ``train plm`` run drives, as a bundle
    (:func:`decplm.sim.low_level.low_level_bundle`; None for the held stance), and the config naming its source.

    A resumed run keeps the one bundled in its last checkpoint, even where the file it was read from has changed
    since (a note says so); a warm start (``init``) without ``low_level`` takes the one its checkpoint bundles,
    so phase 2 runs on the legs phase 1 learned with; otherwise ``config.low_level_policy``'s file, if any.

    Args:
        config: the run's config (``low_level_policy`` as given or saved).
        run_dir: the run directory (its ``checkpoints/last.pt`` is read when resuming).
        resume: the run continues from ``run_dir``.
        init: the checkpoint a new run warm-starts from (``--init``), or None.
        low_level: a low-level checkpoint given for this run (``--low-level``), or None.
        verbose: print where the low level comes from (the main process of a distributed run).
    """
    import dataclasses

    from decplm.sim.low_level import low_level_bundle

    bundled = None
    if resume:
        bundled = load_checkpoint(Path(run_dir) / "checkpoints" / "last.pt").get("low_level")
        if low_level:
            if not Path(low_level).is_file():
                raise DecplmError(f"--low-level checkpoint {low_level} does not exist")
            if bundled is None:  # a run from before checkpoints carried their low level: name it again
                config = dataclasses.replace(config, low_level_policy=str(Path(low_level).resolve()))
            elif low_level_bundle(low_level).get("sha256") != bundled.get("sha256"):  # a file, or a run that bundles one
                raise DecplmError(
                    f"--low-level {low_level} is not the low-level policy this run trained on ({bundled.get('source')}, "
                    "bundled in its checkpoint); a resumed run keeps it: start a new run with --init to change it"
                )
    elif init and not low_level:
        bundled = load_checkpoint(init).get("low_level")
        if bundled is not None:
            config = dataclasses.replace(config, low_level_policy=str(Path(init).resolve()))
            if verbose:
                print(f"decplm: low-level policy from {init} (trained on {bundled.get('source')})")
    if isinstance(bundled, dict):
        recorded = config.low_level_policy
        if resume and verbose and recorded and bundled_sha256(recorded) not in (None, bundled.get("sha256")):
            print(f"decplm: {recorded} has changed since this run began; using the low-level policy its checkpoint bundles")
        return config, bundled
    if not config.low_level_policy:
        return config, None
    if not Path(config.low_level_policy).is_file():
        raise DecplmError(f"low-level policy {config.low_level_policy} does not exist (and the run bundles none)")
    return config, low_level_bundle(config.low_level_policy)


@dataclass(frozen=True)
class PLMRun:
    """What a ``train plm`` run trains with, as :func:`start_plm_run` settled it."""

    run_dir: Path
    """The run directory (new, or the one resumed)."""
    device: str
    """The Warp device this process trains on."""
    config: PLMTrainingConfig
    """The run's config (the run's seed; each process of a distributed run derives its own)."""
    resume: bool
    """The run continues from ``run_dir/checkpoints/last.pt``."""
    init: str | None
    """The checkpoint a new run warm-starts from, or None."""
    low_level: str | None
    """The low-level checkpoint given for this run, or None (see :func:`run_low_level`)."""


def start_plm_run(
    *,
    device: str | None,
    variant: str,
    robot_count: int,
    baseline: str,
    seed: int,
    phase: int | None,
    low_level: str | None,
    worlds: int | None,
    iterations: int | None,
    resume: str | None,
    init: str | None,
    init_noise: str,
    out: str | None,
    context: DistributedContext,
) -> PLMRun:
    """Settle a ``train plm`` run's config: a new run's from the arguments and the defaults, a resumed one's from its
    ``plm_config.json``, with the ``DECPLM_PLM_CONFIG`` file's overrides over either (its ``env`` merged into the
    env overrides, the rest checked field by field).

    Args:
        device: the device asked for (None: CUDA if present); a distributed run trains on ``context.device``.
        variant: the variant's spelling (:meth:`decplm.train.plm.Variant.parse`), for a new run.
        robot_count: robots per world, for a new run.
        baseline: one of :data:`decplm.train.plm.BASELINES`, for a new run.
        seed: the run's seed, for a new run.
        phase: the one curriculum phase to train (held), or None for auto-advance, for a new run.
        low_level: a low-level checkpoint for this run (``--low-level``), or None.
        worlds: worlds per process (None: 2048 on a GPU, 64 on a CPU; a resumed run keeps its own).
        iterations: the run's total iterations (None: as configured or saved).
        resume: a run directory to continue (``--resume``), or None.
        init: a checkpoint a new run takes its networks from (``--init``), or None.
        init_noise: with ``init``, ``"checkpoint"`` or ``"config"`` (see :func:`decplm.train.plm.train_plm`).
        out: the new run's directory (None: ``runs/plm-<time>``, rank 0's clock in a distributed run).
        context: where this process sits among the training processes.

    Raises:
        DecplmError: conflicting or missing inputs (both ``init`` and ``resume``, ``init_noise`` without ``init``,
            a missing file, a run directory that is not a PLM run's, another world count for a resumed run), or an
            unreadable or misspelt override file.
    """
    import dataclasses
    import json
    import os
    import time

    from decplm.sim.scene import default_device
    from decplm.train.distributed import broadcast_object
    from decplm.train.runner import resume_run_dir

    if init and resume:
        raise DecplmError("give --init (warm start a new run) or --resume (continue a run), not both")
    if init:
        check_warm_start(init)
    if init_noise != "checkpoint" and not init:
        raise DecplmError("--init-noise applies to a warm start: give --init too")
    device = str(context.device) if context.enabled else device or default_device()
    overrides = read_overrides_file(PLM_CONFIG_ENV)
    if resume:
        run_dir = resume_run_dir(resume)
        saved = run_dir / PLM_CONFIG_FILE
        if not saved.exists():
            raise DecplmError(f"{run_dir} is not a PLM run directory (no {PLM_CONFIG_FILE})")
        data = json.loads(saved.read_text())
    else:
        run_dir = Path(out or f"runs/plm-{time.strftime('%Y%m%d-%H%M%S')}")
        if context.enabled:
            run_dir = Path(broadcast_object(str(run_dir)))  # rank 0's clock names the one shared folder
        data = PLMTrainingConfig().to_dict()
        data["variant"] = dataclasses.asdict(Variant.parse(variant))
        data["robot_count"] = robot_count
        data["baseline"] = baseline
        data["seed"] = seed
        if low_level:
            if not Path(low_level).exists():
                raise DecplmError(f"--low-level checkpoint {low_level} does not exist")
            data["low_level_policy"] = str(Path(low_level).resolve())
        data["world_count"] = 2048 if device.startswith("cuda") else 64
    if not isinstance(overrides, dict):
        raise DecplmError(f"{PLM_CONFIG_ENV}={os.environ[PLM_CONFIG_ENV]}: expected a dict of PLMTrainingConfig fields, got {overrides!r}")
    # `env` is a dict of PLMEnvConfig overrides itself (checked field by field when the env is built): merged. The
    # rest is checked here, field by field: a misspelt key is an error naming it and the valid ones.
    if "env" in overrides:
        data["env"] = merge_dicts(data.get("env") or {}, overrides["env"])
    rest = {key: value for key, value in overrides.items() if key != "env"}
    config = apply_overrides(PLMTrainingConfig.from_dict(data), rest, PLM_CONFIG_ENV)
    if phase is not None and not resume:
        # After the file: --phase on the command line holds, whatever curriculum the file starts with.
        config = dataclasses.replace(config, curriculum=dataclasses.replace(config.curriculum, start_phase=phase, auto_advance=False))
    if worlds and resume and worlds != config.world_count:
        # The checkpoint's pending episodes and counters are per world.
        raise DecplmError(f"a resumed run keeps its {config.world_count} worlds; drop --worlds or start a new run with --init")
    if worlds:
        config = dataclasses.replace(config, world_count=worlds)
    if iterations:
        config = dataclasses.replace(config, runner=dataclasses.replace(config.runner, max_iterations=iterations))
    context.barrier()  # every process has read the saved configs before rank 0 rewrites them
    return PLMRun(run_dir, device, config, bool(resume), init, low_level)


def train_plm_run(
    run: PLMRun,
    context: DistributedContext,
    *,
    init_noise: str = "checkpoint",
    time_limit_s: float | None = None,
    time_limit_start: float | None = None,
) -> Path:
    """Train ``run`` in this process on its low level (:func:`run_low_level`; the main process says where it comes
    from), each process of a distributed run on its own worlds, seed and scene folder; returns the last checkpoint's
    path. ``init_noise``, ``time_limit_s`` and ``time_limit_start`` as for :func:`decplm.train.plm.train_plm`."""
    import dataclasses

    from decplm.train.distributed import process_seed

    config, bundle = run_low_level(
        run.config, run.run_dir, resume=run.resume, init=run.init, low_level=run.low_level, verbose=context.is_main
    )
    env_config, work_dir = config, run.run_dir
    if context.enabled:
        # Each process simulates its own worlds (its own seed, so its own contact-set bank too) and writes its
        # training scene into its own folder; the run's config keeps the run's seed.
        env_config = dataclasses.replace(config, seed=process_seed(config.seed, context.rank))
        work_dir = run.run_dir / f"rank_{context.rank}"
    env = make_plm_training_env(env_config, run.device, work_dir, low_level=bundle)
    train_plm(env, config, run.run_dir, resume=run.resume, init=run.init, low_level=bundle, init_noise=init_noise,
              time_limit_s=time_limit_s, time_limit_start=time_limit_start)
    return run.run_dir / "checkpoints" / "last.pt"
