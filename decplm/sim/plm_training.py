"""The glue between the PLM environment and its trainer: builds the training env and drives its phases.

:func:`make_plm_training_env` authors the training scene (a box and N robots), samples a cached bank of
random force-closure contact sets on the box (:mod:`decplm.sim.contact_bank`), builds the
:class:`~decplm.sim.plm_env.PLMEnv` for the chosen variant and wraps it as the chosen baseline sees it.

:class:`PLMTrainingEnv` is the zero-copy bridge plus the curriculum hooks of
:class:`decplm.train.plm.CurriculumEnv`: phase switches, the ``cf_init`` contact-frame mode, the per-rollout
model randomization, and the success measures, tallied on the device inside the step (torch ops on views of
the env's arrays, no host sync) and read once per iteration.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import torch
import warp as wp

from decplm.kernels.observations import ObservationConfig
from decplm.kernels.rewards import RewardConfig
from decplm.sim.contact_bank import default_cache_dir, sample_box_bank
from decplm.sim.plm_env import LowLevelController, PLMEnv, PLMEnvConfig
from decplm.sim.torch_bridge import TorchVecEnv
from decplm.train.env import VecEnv
from decplm.train.plm import (
    CurriculumState,
    PLMTrainingConfig,
    SuccessConfig,
    contact_frame_observation,
    wrap_for_baseline,
)
from decplm.usd.scene import SceneConfig, resolve_payload, write_scene_usd


class PLMTrainingEnv(TorchVecEnv):
    """A :class:`PLMEnv` seen through torch views, with the curriculum hooks.

    Args:
        env: the environment.
        success: when and how success is measured.
    """

    def __init__(self, env: PLMEnv, success: SuccessConfig = SuccessConfig()):
        super().__init__(env)
        self.plm_env = env
        self.success = success
        self._in_contact = wp.to_torch(env.in_contact)
        self._episode_time = wp.to_torch(env.episode_time)
        self._payload_height = wp.to_torch(env.payload_poses)[:, 2]
        self._rest_height = wp.to_torch(env.payload_rest_height)
        self._height_command = wp.to_torch(env.payload_commands)[:, 3]
        zero = lambda: torch.zeros((), device=self.device)  # noqa: E731
        self._tallies = {"pinch_sum": zero(), "pinch_count": zero(), "lift_sum": zero(), "lift_count": zero()}

    def step(self, actions: torch.Tensor):
        result = super().step(actions)
        self._tally()
        return result

    @torch.no_grad()
    def _tally(self) -> None:
        # Worlds that ended this step were reset inside it (time 0), so they never count as crossing.
        dt = self.plm_env.config.control_dt
        time = self._episode_time
        eps = 0.25 * dt
        at_contact_check = ((time >= self.success.contact_check_time - eps) & (time - dt < self.success.contact_check_time - eps)).float()
        touching = self._in_contact.float().mean(dim=1)
        self._tallies["pinch_sum"] += (touching * at_contact_check).sum()
        self._tallies["pinch_count"] += at_contact_check.sum()
        at_lift_check = (time >= self.success.lift_check_time - eps) & (time - dt < self.success.lift_check_time - eps)
        lifting = (at_lift_check & (self._height_command > 0.0)).float()
        reached = ((self._payload_height - self._rest_height - self._height_command).abs() < self.success.lift_tolerance).float()
        self._tallies["lift_sum"] += (reached * lifting).sum()
        self._tallies["lift_count"] += lifting.sum()

    # -- decplm.train.plm.CurriculumEnv --------------------------------------------------------------------

    def set_phase(self, phase: int) -> None:
        self.plm_env.set_phase(phase)
        self.plm_env.randomize_model()

    def set_contact_frame_observation(self, update_rate: float, masked: bool) -> None:
        env = self.plm_env
        env.set_observation(replace(env.config.observation, contact_frame_update_rate=float(update_rate), cf_init=bool(masked)))

    def prepare_rollout(self) -> None:
        self.plm_env.randomize_model()

    def success_metrics(self) -> dict[str, float]:
        host = {name: value.item() for name, value in self._tallies.items()}
        for value in self._tallies.values():
            value.zero_()
        share = lambda total, count: total / count if count > 0 else math.nan  # noqa: E731
        return {
            "pinch_contact_share": share(host["pinch_sum"], host["pinch_count"]),
            "pinch_contact_count": host["pinch_count"],
            "lift_success_share": share(host["lift_sum"], host["lift_count"]),
            "lift_success_count": host["lift_count"],
        }


def training_scene_config(robot_count: int) -> SceneConfig:
    """The training scene: the paper's box for the team size (0.5 × 0.4 × 0.7 m for 2 robots)."""
    return SceneConfig(payload="box", robot_count=robot_count)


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
    """
    scene_config = training_scene_config(config.robot_count)
    work_dir = Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    scene_path = write_scene_usd(work_dir / f"training_scene_{config.robot_count}r.usda", scene_config)
    cache = default_cache_dir() if bank_cache_dir == "default" else bank_cache_dir
    bank = sample_box_bank(
        resolve_payload(scene_config), config.robot_count, config.contact_set_count, seed=config.seed, cache_dir=cache
    )
    rate, masked = contact_frame_observation(config, CurriculumState(phase=config.curriculum.start_phase))
    env_config = PLMEnvConfig(
        world_count=config.world_count,
        device=device,
        seed=config.seed,
        phase=config.curriculum.start_phase,
        rewards=RewardConfig(use_constellation=config.variant.constellation),
        observation=ObservationConfig(cf_init=masked, contact_frame_update_rate=rate),
    )
    if low_level is None and config.low_level_policy:
        from decplm.sim.low_level import FrozenLocomotionController

        low_level = FrozenLocomotionController.from_checkpoint(config.low_level_policy, config.world_count, config.robot_count, device)
    env = PLMEnv(scene_path, env_config, contact_sets=bank, low_level=low_level)
    return wrap_for_baseline(PLMTrainingEnv(env, config.success), config.baseline)
