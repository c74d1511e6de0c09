"""The PLM training task: the training scene, its contact-set bank and the environment a baseline trains on.

:func:`make_plm_training_env` authors the training scene (a box and N robots), samples a cached bank of
random force-closure contact sets on the box (:mod:`decplm.sim.contact_bank`; another ``training_payload`` trains
on the one contact set its scene plans), builds the
:class:`~decplm.sim.plm_env.PLMEnv` for the chosen variant, sees it through the zero-copy bridge
(:class:`decplm.sim.torch_bridge.PLMTrainingEnv`, which also carries the curriculum hooks) and wraps it as the
chosen baseline sees it.
"""

from __future__ import annotations

from pathlib import Path

from decplm.checkpoints import load_checkpoint
from decplm.errors import DecplmError
from decplm.kernels.observations import ObservationConfig
from decplm.kernels.rewards import RewardConfig
from decplm.overrides import apply_overrides
from decplm.sim.contact_bank import default_cache_dir, sample_box_bank, training_force_closure
from decplm.sim.plm_env import LowLevelController, PLMEnv, PLMEnvConfig
from decplm.sim.torch_bridge import PLMTrainingEnv
from decplm.train.env import VecEnv
from decplm.train.plm import (
    CurriculumState,
    PLMTrainingConfig,
    contact_frame_observation,
    wrap_for_baseline,
)
from decplm.usd.scene import SceneConfig, resolve_payload, write_scene_usd


def training_scene_config(robot_count: int, payload: str = "box", mass: float | None = None) -> SceneConfig:
    """The training scene: by default the paper's box for the team size (0.5 × 0.4 × 0.7 m for 2 robots); a mesh
    ``payload`` needs its ``mass`` [kg] (None keeps the payload's own)."""
    return SceneConfig(payload=payload, robot_count=robot_count, mass=mass)


def make_plm_training_env(
    config: PLMTrainingConfig,
    device: str,
    work_dir: Path | str,
    low_level: LowLevelController | None = None,
    bank_cache_dir: Path | str | None = "default",
) -> VecEnv:
    """The training environment of a run, wrapped for its baseline.

    Args:
        config: the run's configuration (variant, team size, world count, seeds, start phase).
        device: Warp device (``cpu``, ``cuda:0``).
        work_dir: where the training scene USD is written (the run directory).
        low_level: the frozen locomotion controller; None loads ``config.low_level_policy`` if it names one,
            else holds the nominal stance (no walking).
        bank_cache_dir: folder of cached contact-set banks; ``"default"`` for :func:`default_cache_dir`,
            None to plan without a cache.

    Returns:
        A :class:`~decplm.train.env.VecEnv` with the :class:`~decplm.train.plm.CurriculumEnv` hooks.

    Raises:
        DecplmError: ``config.env`` names a field the training config owns or one that does not exist.
    """
    owned = sorted(set(config.env) & {"world_count", "device", "seed", "phase", "observation"})
    if owned:
        raise DecplmError(f"env.{owned[0]} is set by the training config (world_count, seed, curriculum, variant), not by env overrides")
    scene_config = training_scene_config(config.robot_count, config.training_payload, config.training_payload_mass)
    work_dir = Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    scene_path = write_scene_usd(work_dir / f"training_scene_{config.robot_count}r.usda", scene_config)
    rate, masked = contact_frame_observation(config, CurriculumState(phase=config.curriculum.start_phase))
    env_config = PLMEnvConfig(
        world_count=config.world_count,
        device=device,
        seed=config.seed,
        phase=config.curriculum.start_phase,
        rewards=RewardConfig(use_constellation=config.variant.constellation),
        observation=ObservationConfig(cf_init=masked, contact_frame_update_rate=rate),
        stagger_episodes=True,  # every reset of all worlds (start, resume, phase or cf-rate switch) would sync them
    )
    env_config = apply_overrides(env_config, config.env, "env")
    cache = default_cache_dir() if bank_cache_dir == "default" else bank_cache_dir
    bank = None  # another payload: the one contact set its scene plans (PLMEnv's default)
    if config.training_payload == "box":
        # Sets the team can hold at the payload's mass on the lowest friction this run draws (TRAINING_MAX_PAD_FORCE).
        bank = sample_box_bank(
            resolve_payload(scene_config), config.robot_count, config.contact_set_count, seed=config.seed, cache_dir=cache,
            force_closure=training_force_closure(env_config.randomization.friction_range),
        )
    if low_level is None and config.low_level_policy:
        from decplm.sim.low_level import FrozenLocomotionController

        low_level = FrozenLocomotionController.from_checkpoint(config.low_level_policy, config.world_count, config.robot_count, device)
    env = PLMEnv(scene_path, env_config, contact_sets=bank, low_level=low_level)
    return wrap_for_baseline(PLMTrainingEnv(env, config.success), config.baseline)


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
