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
