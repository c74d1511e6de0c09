"""MAPPO for the high-level pinch-lift-move policy: variants, baselines, curriculum and annealing.

The PPO core (:mod:`~decplm.train.ppo`, :mod:`~decplm.train.runner`) already is MAPPO when the actor is
shared and the critic is one network per agent index; this module adds what the PLM task needs around it.

**Method and baselines** (:attr:`PLMTrainingConfig.baseline`):

* ``mappo`` (default, the paper's CTDE): one actor shared by all robots over the local ``policy`` group
  (66 numbers, the previous action included); one critic per robot index over the ``critic`` group (the
  robot's own inputs, the other robots' and the payload's privileged state: 66N + 13), batched; values
  normalized.
* ``ippo``: the same, but each robot's critic sees only its own local observation
  (:class:`LocalCriticEnv` hands the ``policy`` group to the critic).
* ``centralized``: one network for the whole team, joint observation in, joint action out
  (:class:`CentralizedTeamEnv` folds the robots into one agent). It runs only on its own team size.

**Variants** (:class:`Variant`): ``const+``/``const−`` picks the constellation reward terms or the separate
position/orientation errors; ``cf+`` shows ``bT_cf`` all episode at 50 Hz, ``cf_init`` anneals what the policy
sees (:class:`AnnealingConfig`): the pose is shown all episode, refreshed at 50 → 25 → 5 → 0.25 Hz, then
the deployment mode: the first step's pose, shown for the first 2 s and masked after.

**Curriculum** (:class:`CurriculumConfig`): phase 1 (pinch) → 2 (+ lift) → 3 (+ move). With ``auto``
advance, a phase ends when its success measure, averaged over the last ``success_window`` iterations that
measured it (each weighted by how many robots or lift commands it measured), reaches its threshold after at least
``min_phase_iterations`` iterations, or at the latest after ``max_phase_iterations`` (so that a run never stalls):

* phase 1 → 2: the share of robots whose pad touches the payload at 4 s (``pinch_contact_share``) ≥ 0.9;
* phase 2 → 3: the share of lift commands whose payload is within 3 cm of its commanded height at 6 s
  (``lift_success_share``) ≥ 0.8.

At a switch the environment changes phase (episode length, payload mass, command pool, reward tables),
re-randomizes its model and every world starts a fresh episode. Phase 2 starts its payloads heavier than the
paper's U(0.1, 2) kg and reaches it gradually (``lift_mass_warmup``: U(2, 8) kg, moving to the environment's
range over 200 iterations; logged as ``curriculum/lift_mass_warmup_fraction``), so the pinch phase 1 learned on an
immovable box is not first tried on boxes it can knock over. At the switch into phase 3 the exploration noise
restarts at phase 3's own, under its own ceiling (``phase3_init_noise_std``, ``phase3_max_noise_std``: wider on the
base command, which the carry needs and the pinch does not). Phase, annealing stage and the recent success
measures are in every checkpoint, so a resumed run continues in the same phase and stage, and the episodes in progress
(beside ``last.pt``: :meth:`PLMRunner.load`) where it can.

This module sees torch only. The environment side (phase switches, the success measures, the contact-frame
observation mode) comes through :class:`CurriculumEnv`, implemented by :class:`decplm.sim.torch_bridge.PLMTrainingEnv`.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import torch
from torch import nn
from tqdm import tqdm

from decplm.checkpoints import file_sha256
from decplm.errors import CheckpointMismatchError, DecplmError
from decplm.kernels.action_layout import per_action
from decplm.kernels.observations import CONTACT_FRAME_HOLDS
from decplm.time_limit import clock
from decplm.train.checkpoint import check_compatible, load_checkpoint, save_checkpoint
from decplm.train.distributed import all_reduce_sum_, process_seed
from decplm.train.env import CRITIC, POLICY, ObservationLayout, Observations, ObservationTerm, VecEnv
from decplm.train.models import ModelConfig, RunningMeanStd
from decplm.train.runner import Runner, RunnerConfig, _seed_all, make_time_limit, resume_checkpoint

BASELINES = ("mappo", "ippo", "centralized")
"""Training schemes: MAPPO (CTDE, the default), IPPO (local critics), one centralized team policy."""
PHASES = (1, 2, 3)
"""Curriculum phases: 1 pinch, 2 pinch + lift, 3 pinch + lift + move."""
SHARE_UNITS = ("worlds", "robots")
"""What ``PLMTrainingConfig.training_payload_shares`` divide between the training payloads."""
INIT_NOISE_CHOICES = ("checkpoint", "config")
"""What a warm start (``--init``) does with the exploration noise: keep the checkpoint's, or restart at the config's."""
PHASE3_INIT_NOISE_STD = per_action(arm=0.03, base=0.15)
"""Phase 3's starting exploration noise per action: the arm offsets as narrow as the pinch needs, the base command
three times the runner's 0.05 (:func:`default_plm_runner_config`), so that a standing team tries to move."""
PHASE3_MAX_NOISE_STD = per_action(arm=0.05, base=0.3)
"""Phase 3's ceiling on the exploration noise per action."""
DEFAULT_CONTACT_FRAME_RATE = 50.0
"""Contact-frame refresh rate [Hz] of ``cf+`` (every control step)."""


# ----------------------------------------------------------------------------------------------------
# configuration
# ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Variant:
    """One of the paper's four training variants, ``const+/const−`` × ``cf+/cf_init``."""

    constellation: bool = True
    """``const+``: constellation reward terms; ``False`` for ``const−`` (separate position/orientation errors)."""
    cf_init: bool = False
    """``cf_init``: ``bT_cf`` annealed to the first 2 s only; ``False`` for ``cf+`` (shown at 50 Hz throughout)."""

    @property
    def name(self) -> str:
        """``"const+,cf+"`` and so on (ASCII ``-`` for the minus)."""
        return f"{'const+' if self.constellation else 'const-'},{'cf_init' if self.cf_init else 'cf+'}"

    @classmethod
    def parse(cls, text: str) -> Variant:
        """Read ``"const+,cf+"``, ``"const-,cf_init"`` (``−`` accepted), either order.

        Raises:
            DecplmError: an unknown or missing part.
        """
        parts = [part.strip().replace("−", "-").lower() for part in text.split(",") if part.strip()]
        constellation = {"const+": True, "const-": False}
        contact_frame = {"cf+": False, "cf_init": True, "cf-init": True}
        const = [constellation[p] for p in parts if p in constellation]
        cf = [contact_frame[p] for p in parts if p in contact_frame]
        unknown = [p for p in parts if p not in constellation and p not in contact_frame]
        if unknown or len(const) != 1 or len(cf) != 1:
            raise DecplmError(f"variant must be const+|const- and cf+|cf_init, e.g. 'const+,cf+'; got {text!r}")
        return cls(constellation=const[0], cf_init=cf[0])


@dataclass(frozen=True)
class CurriculumConfig:
    """Which phase a run starts in and when it moves on (see the module docstring for the rule)."""

    start_phase: int = 1
    """Phase of the first iteration (1, 2 or 3)."""
    auto_advance: bool = True
    """Advance phases by the rule; ``False`` trains in ``start_phase`` only (``--phase 1|2|3``)."""
    min_phase_iterations: int = 200
    """Iterations a phase lasts at least before its success measure may end it."""
    max_phase_iterations: tuple[int, int] = (1500, 3000)
    """Iterations after which phase 1, phase 2 end whatever their success."""
    pinch_success_threshold: float = 0.9
    """Share [-] of robots in contact at ``SuccessConfig.contact_check_time`` that ends phase 1."""
    lift_success_threshold: float = 0.8
    """Share [-] of lift commands within ``SuccessConfig.lift_tolerance`` at the check time that ends phase 2."""
    success_window: int = 20
    """Iterations (those that measured something) the success measure is averaged over."""
    lift_mass_warmup: tuple[float, float] | None = (2.0, 8.0)
    """Payload mass range [kg] phase 2 starts with, moving linearly to the environment's own (U(0.1, 2) kg, the
    paper's) over :attr:`lift_mass_warmup_iterations`; ``None`` starts at the environment's. Why: a pinch learned
    on phase 1's immovable 100 kg box presses as hard as it likes, and on 1-2 kg boxes it shoves and tips them:
    trained on U(0.1, 2) kg from the start of phase 2, a team loses the pinch (contact at 4 s 0.38 → 0.08 over 500
    iterations of 32 worlds, 0.67 → 0.001 over 300 of 2,048), while on U(2, 8) kg it keeps 0.44-0.67
    (evidence: git show 54c4be5:docs/results/plm_phase2_cpu_probe.md). Each world keeps its own draw, mapped into
    the moving range (:meth:`~decplm.sim.plm_env.PLMEnv.set_payload_mass_range`)."""
    lift_mass_warmup_iterations: int = 200
    """Phase-2 iterations over which the payload mass range moves from :attr:`lift_mass_warmup` to the
    environment's (0: no warm-up)."""
    phase3_init_noise_std: tuple[float, ...] | None = PHASE3_INIT_NOISE_STD
    """Exploration noise (one value, or one per action of a robot: 6 arm offsets, then v_x, v_y, w_z) phase 3 starts
    with: at the switch into it, in a new run that starts in it, and in a warm start into it with ``--init-noise
    config``. ``None`` (with :attr:`phase3_max_noise_std`) leaves phase 3 under the runner's ``init_noise_std`` and
    ``max_noise_std`` as phases 1 and 2 are. Why: those are sized for the pinch (0.05 on the base command, see
    :func:`default_plm_runner_config`), and a team never moved by more than that cannot find the carry. Under a
    0.03 cap on the base command a team's velocity error stays at standing still's (0.218 m/s) through 752 phase-3
    iterations; with this start and ceiling (and wider velocity kernels, so the two are not separated) a team
    carries the log at 0.093 m/s after 696 (evidence: git show 54c4be5:docs/results/plm_gpu_run4.md)."""
    phase3_max_noise_std: tuple[float, ...] | None = PHASE3_MAX_NOISE_STD
    """Ceiling on the exploration noise in phase 3 (see :attr:`phase3_init_noise_std`; both are given or neither)."""

    def __post_init__(self) -> None:
        if self.start_phase not in PHASES:
            raise DecplmError(f"start phase must be 1, 2 or 3, got {self.start_phase}")
        if self.min_phase_iterations < 0 or min(self.max_phase_iterations) < 1 or self.success_window < 1:
            raise DecplmError("curriculum iteration counts must be positive")
        if self.lift_mass_warmup_iterations < 0:
            raise DecplmError("curriculum.lift_mass_warmup_iterations must be >= 0")
        if self.lift_mass_warmup is not None and not 0.0 < self.lift_mass_warmup[0] <= self.lift_mass_warmup[1]:
            raise DecplmError(f"curriculum.lift_mass_warmup needs 0 < low <= high [kg], got {self.lift_mass_warmup}")
        init, ceiling = self.phase3_init_noise_std, self.phase3_max_noise_std
        if (init is None) != (ceiling is None):
            raise DecplmError("curriculum.phase3_init_noise_std and phase3_max_noise_std are given together or not at all")
        if init is not None:
            low, high = (torch.as_tensor(v, dtype=torch.float64).reshape(-1) for v in (init, ceiling))
            if low.numel() != high.numel() and 1 not in (low.numel(), high.numel()):
                raise DecplmError(f"curriculum.phase3_init_noise_std has {low.numel()} values and phase3_max_noise_std {high.numel()}")
            if not bool(torch.all(low > 0)):
                raise DecplmError(f"curriculum.phase3_init_noise_std must be positive, got {init}")
            if not bool(torch.all(high >= low)):
                raise DecplmError(f"curriculum.phase3_max_noise_std {ceiling} is below phase3_init_noise_std {init}")


@dataclass(frozen=True)
class SuccessConfig:
    """How the environment measures the curriculum's success (read by :class:`decplm.sim.torch_bridge.PLMTrainingEnv`)."""

    contact_check_time: float = 4.0
    """Episode time [s] at which the pads should touch the payload (the pinch reward's 4 s)."""
    lift_check_time: float = 6.0
    """Episode time [s] at which a lift should have reached its height (3 s after lift commands start)."""
    lift_tolerance: float = 0.03
    """Height error [m] within which a lift counts as reached."""


@dataclass(frozen=True)
class AnnealingConfig:
    """The ``cf_init`` schedule: the contact-frame refresh rate steps down every ``stage_iterations``."""

    rates: tuple[float, ...] = (50.0, 25.0, 5.0, 0.25, 0.0)
    """Refresh rates [Hz], one per stage; the last stage (0 Hz) is the deployment mode (shown 2 s, masked after)."""
    stage_iterations: int = 300
    """Iterations spent at each rate before the next (the last stage lasts to the end)."""
    contact_frame_hold: str = "base"
    """What the shown frame keeps between refreshes (:attr:`decplm.kernels.observations.ObservationConfig.contact_frame_hold`):
    ``"base"``, the pose in the base frame as last refreshed (the paper does not say); ``"odometry"``, the frame where it
    was last seen in the world, shown in the current base frame. The same at 50 Hz, so it only acts in ``cf_init``."""
    mask_ramp_iterations: int = 0
    """Iterations over which the last stage brings the mask in: the share of worlds in the ``cf_init`` mode rises by
    tenths from 0.1 to 1 (:attr:`decplm.kernels.observations.ObservationConfig.cf_init_world_share`) while the
    others stay at the stage before's rate. 0: every world at once (the paper's schedule). A team fine-tuned from a
    ``cf+`` one stops pressing when every world loses its frame at once (docs/training.md)."""

    def __post_init__(self) -> None:
        if not self.rates or self.rates[-1] != 0.0 or self.stage_iterations < 1:
            raise DecplmError("annealing needs rates ending at 0 Hz and a positive stage length")
        if self.mask_ramp_iterations < 0:
            raise DecplmError(f"annealing.mask_ramp_iterations must be >= 0, got {self.mask_ramp_iterations}")
        if self.mask_ramp_iterations and len(self.rates) < 2:
            raise DecplmError("annealing.mask_ramp_iterations needs a stage before the last (its rate shows the frame to the worlds not yet masked)")
        if self.contact_frame_hold not in CONTACT_FRAME_HOLDS:
            raise DecplmError(f"annealing.contact_frame_hold must be one of {', '.join(CONTACT_FRAME_HOLDS)}, got {self.contact_frame_hold!r}")


def default_plm_runner_config() -> RunnerConfig:
    """The high-level policy's trainer settings: a 2×128 actor, wider critics, normalized values."""
    return RunnerConfig(
        steps_per_env=24,
        max_iterations=6000,
        save_interval=100,
        model=ModelConfig(
            actor_hidden_sizes=(128, 128),
            critic_hidden_sizes=(256, 256, 128),
            # The pinch is fragile to arm noise: with the zero action 61 % of pads touch at 4 s (start offsets on),
            # 25 % at action noise 0.2 and 8 % at 0.5. With the stance held, phase-1 training (32 worlds x 2
            # robots) holds contact at 4 s in 42-48 % of robots after 140-214 iterations from 0.25,
            # against 20-28 % from 0.5. With the low-level policy walking the base, noise on the base command
            # moves the robots away and 0.25 everywhere holds contact in 0-1 % of robots through 180 iterations;
            # 0.1 on the arm and 0.05 on the base command, from the zero action (output gain below), 7-15 % in
            # the first 200 iterations and 32-53 % after 200-404
            # (evidence: git show 54c4be5:docs/results/plm_phase1_cpu_probe.md).
            init_noise_std=per_action(arm=0.1, base=0.05),
            # Never wider than that start: at 2,048 worlds phase 1 narrows it to a mean of 0.052 while the pinch
            # takes (contact at 4 s 0.13 -> 0.95 in 300 iterations); without a ceiling the entropy bonus then widens
            # it to 0.48 in 300 iterations of phase 2 and the pinch goes with it (0.67 -> 0.001), as the noise
            # figures above predict (evidence: git show 54c4be5:docs/results/plm_gpu_run1.md).
            max_noise_std=per_action(arm=0.1, base=0.05),
            # Start at the zero action (the 4 cm press with the base still): PyTorch's initialization gives each
            # action a random bias of about 0.1, i.e. a base command that walks the robot 40 cm away by 4 s.
            actor_output_gain=0.01,
            critic_per_agent=True,
            normalize_observations=True,
            normalize_values=True,
        ),
    )


@dataclass(frozen=True)
class PLMTrainingConfig:
    """Everything a pinch-lift-move training run is, besides the device."""

    variant: Variant = field(default_factory=Variant)
    """Reward and contact-frame variant."""
    baseline: str = "mappo"
    """Training scheme, one of :data:`BASELINES`."""
    robot_count: int = 2
    """Robots per world during training (the trained actor runs on any team size)."""
    world_count: int = 2048
    """Parallel worlds (the paper used 2048)."""
    seed: int = 0
    """Seed of the environment's random streams, the contact-set bank and the trainer."""
    contact_set_count: int = 128
    """Random force-closure contact sets a world may start an episode with (on the box; see ``training_payload``)."""
    contact_set_max_pad_force: float | None = 20.0
    """Largest normal force [N] a pad of a box contact set may need to hold the box's weight (at the box's mass and
    the lowest friction the randomization draws): sets needing more are left out of the bank
    (:data:`decplm.sim.contact_bank.TRAINING_MAX_PAD_FORCE`, whose value is the default, says why). None keeps every
    set the force-closure LP passes: the paper's rule ("randomly sampled on its surface subject to force-closure
    feasibility"). Unused for another ``training_payload``."""
    training_payload: str | tuple[str, ...] = "box"
    """What the team trains on: ``box`` (the paper's: the box for the team size, with ``contact_set_count`` random
    force-closure contact sets), or another payload (``log``, ``barrel``, ``couch`` or a payload ``.usd`` file) with
    the one contact set the scene plans on it, the robots' random start offsets varying the rest; a mesh file (OBJ,
    STL, PLY, OFF, glTF / GLB, in metres, z up: :mod:`decplm.usd.mesh_payload`) needs ``training_payload_mass``. A box's flat bottom
    resists a couple between the pads that rolls a log, so a box-only policy may learn one
    (evidence: git show 54c4be5:docs/results/plm_gpu_run3.md); a resume may change it (``DECPLM_PLM_CONFIG``), so a
    training run can alternate payloads between resumes.

    Several payloads (a list, e.g. ``["box", "log"]``) train side by side: the worlds are split between them
    (:attr:`training_payload_shares`), one scene each, and every rollout and update sees all of them
    (:class:`decplm.train.env.ConcatVecEnv`). An entry ``"<payload>:<robots>"`` (``"box:6"``) trains that payload
    with that team size (``robot_count`` otherwise); teams of several sizes in one run need the team-size-agnostic
    critic, ``runner.model.critic_kind = "pooled"`` (:class:`decplm.train.models.PooledCritic`)."""
    training_payload_shares: tuple[float, ...] | None = None
    """With several ``training_payload``: each one's share (of the worlds, or of the robots: see
    :attr:`training_payload_share_unit`), in order (positive, normalized); None splits them evenly. Every payload
    gets at least one world."""
    training_payload_share_unit: str = "worlds"
    """What :attr:`training_payload_shares` divide: ``"worlds"`` (the default), or ``"robots"``, where a share is of the
    robots, i.e. of the batch's rows under the pooled critic, so a 10-robot part given the share of a 2-robot part
    gets a fifth of its worlds. Under ``"worlds"`` large teams fill most of the actor's batch (a world of 10 robots is
    10 rows) and most of the step's cost."""
    overlap_payload_steps: bool = False
    """With several ``training_payload``: step the payloads' simulations as one recorded graph, on CUDA each part a
    branch of its own (:class:`decplm.sim.torch_bridge.MixedPLMTrainingEnv`), instead of one part's graph after the
    other. The same arithmetic either way. A part's step is mostly fixed cost (a 1,365-world part took 56 % of a
    4,096-world step on an H100), which branches side by side could share. The first form of this option, each
    part's own graph on a CUDA stream of its own, gained nothing on an H100 (``benchmarks/results/train_h100.json``,
    c6701b6, 4,096 worlds: three payloads 69,300 env steps/s against 69,800); the branches are not measured yet, so
    it stays off by default. Team sizes trained together (the pooled critic's parts, one robot a row) overlap too."""
    payload_parts: int = 1
    """Environments each training payload's worlds are stepped as (about equal world counts, one scene and seed
    each, one bank of contact sets), so that :attr:`overlap_payload_steps` can run them side by side. Each part
    costs a step of its own: on an H100 a 1,365-world part's step took 56 % of a 4,096-world one's, and the box
    in two parts trained 18 % slower than in one under the overlap's first form (``benchmarks/results/train_h100.json``,
    c6701b6); the joint graph's branches are not measured yet. The parts of a payload are one
    group in the logs (``curriculum/box/...``); the same learning as one environment of their worlds, up to the
    randomization's draws."""
    training_payload_mass: float | None = None
    """Mass of the training scene's payload [kg]; None keeps the payload's own (a mesh file has none). Phases 2 and
    3 randomize the mass per world anyway (:attr:`decplm.kernels.randomization.RandomizationConfig.payload_mass_range`)."""
    low_level_policy: str | None = None
    """Checkpoint of the frozen low-level locomotion policy (``decplm train locomotion``); None holds the
    nominal stance and ignores base commands, so phase 3's moves cannot be learned without one."""
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    """Phases and the rule that advances them."""
    success: SuccessConfig = field(default_factory=SuccessConfig)
    """How success is measured for the curriculum."""
    annealing: AnnealingConfig = field(default_factory=AnnealingConfig)
    """The ``cf_init`` contact-frame schedule (unused for ``cf+``)."""
    runner: RunnerConfig = field(default_factory=default_plm_runner_config)
    """PPO, network and loop settings."""
    env: dict[str, Any] = field(default_factory=dict)
    """Overrides of the training environment's :class:`~decplm.sim.plm_env.PLMEnvConfig`, merged over what the
    trainer sets (reward weights and windows, terminations, randomization, noise, solver), e.g.
    ``{"rewards": {"termination": {"weight": 50.0}}, "terminations": {"height_check_time": 100.0}}``; saved with
    the run like the rest. An unknown field is an error naming it."""

    def __post_init__(self) -> None:
        if self.baseline not in BASELINES:
            raise DecplmError(f"baseline must be one of {', '.join(BASELINES)}, got {self.baseline!r}")
        from decplm.usd.scene import MAX_ROBOTS

        if not 2 <= self.robot_count <= MAX_ROBOTS:  # one robot's pad cannot pinch: the task needs a team
            raise DecplmError(f"a pinch-lift-move team has 2 to {MAX_ROBOTS} robots, got {self.robot_count}")
        if self.world_count < 1 or self.contact_set_count < 1:
            raise DecplmError("world and contact-set counts must be positive")
        if self.contact_set_max_pad_force is not None and not self.contact_set_max_pad_force > 0:
            raise DecplmError(f"contact_set_max_pad_force must be a positive force in N or null, got {self.contact_set_max_pad_force}")
        from decplm.usd.payload import PAYLOAD_KINDS
        from decplm.usd.scene import PAYLOAD_FILE_SUFFIXES

        if isinstance(self.training_payload, (list, tuple)):
            object.__setattr__(self, "training_payload", tuple(self.training_payload))
            if not self.training_payload:
                raise DecplmError("training_payload names no payload: give one, or a list of several")
            if len(set(self.training_payload)) != len(self.training_payload):
                raise DecplmError(f"training_payload names a payload twice: {list(self.training_payload)}")
        for payload, robots in self.training_groups():
            if payload not in PAYLOAD_KINDS and not str(payload).lower().endswith(PAYLOAD_FILE_SUFFIXES):
                raise DecplmError(f"training_payload must be one of {', '.join(PAYLOAD_KINDS)} or a payload file "
                                  f"({', '.join(PAYLOAD_FILE_SUFFIXES)}), optionally with ':<robots>', got {payload!r}")
            if not 2 <= robots <= MAX_ROBOTS:
                raise DecplmError(f"training_payload {payload!r}: a pinch-lift-move team has 2 to {MAX_ROBOTS} robots, got {robots}")
        sizes = {robots for _, robots in self.training_groups()}
        if len(sizes) > 1 and self.runner.model.critic_kind != "pooled":
            raise DecplmError(f"training_payload trains team sizes {sorted(sizes)} together: that needs the team-size-agnostic "
                              "critic, runner.model.critic_kind = 'pooled'")
        if self.runner.model.critic_kind == "pooled" and self.baseline != "mappo":
            raise DecplmError(f"runner.model.critic_kind 'pooled' is MAPPO's critic; baseline {self.baseline!r} has its own")
        if self.training_payload_shares is not None:
            shares = tuple(float(share) for share in self.training_payload_shares)
            object.__setattr__(self, "training_payload_shares", shares)
            if len(shares) != len(self.training_payloads) or not all(share > 0 for share in shares):
                raise DecplmError(f"training_payload_shares needs one positive share per training payload "
                                  f"({list(self.training_payloads)}), got {list(shares)}")
        if self.training_payload_share_unit not in SHARE_UNITS:
            raise DecplmError(f"training_payload_share_unit must be one of {', '.join(SHARE_UNITS)}, "
                              f"got {self.training_payload_share_unit!r}")
        if not (isinstance(self.payload_parts, int) and self.payload_parts >= 1):
            raise DecplmError(f"payload_parts must be a whole number of environments, at least 1, got {self.payload_parts!r}")
        if self.world_count < len(self.training_payloads) * self.payload_parts:
            need = ("need at least one world each" if self.payload_parts == 1
                    else f"in {self.payload_parts} parts each need at least one world a part")
            raise DecplmError(f"{len(self.training_payloads)} training payloads {need}, got world_count {self.world_count}")
        if self.payload_parts > 1 and min(self.training_world_counts()) < self.payload_parts:
            counts = dict(zip(self.training_payloads, self.training_world_counts()))
            raise DecplmError(f"payload_parts {self.payload_parts} splits each training payload's worlds, but the shares give "
                              f"{counts}: every payload needs at least {self.payload_parts} worlds")
        if self.training_payload_mass is not None and not self.training_payload_mass > 0:
            raise DecplmError(f"training_payload_mass must be a positive mass in kg, got {self.training_payload_mass}")

    @property
    def training_payloads(self) -> tuple[str, ...]:
        """``training_payload`` as a tuple (one entry or several, each ``<payload>`` or ``<payload>:<robots>``)."""
        payload = self.training_payload
        return payload if isinstance(payload, tuple) else (payload,)

    def training_groups(self) -> tuple[tuple[str, int], ...]:
        """``(payload, team size)`` of each ``training_payload`` entry: ``"box:6"`` is the box with 6 robots, an entry
        without ``:<robots>`` trains with ``robot_count``."""
        groups = []
        for entry in self.training_payloads:
            payload, _, robots = str(entry).rpartition(":")
            if payload and robots.isdigit():
                groups.append((payload, int(robots)))
            else:
                groups.append((str(entry), self.robot_count))
        return tuple(groups)

    def training_world_counts(self) -> tuple[int, ...]:
        """Worlds each training payload gets, in order: ``training_payload_shares`` of ``world_count`` (even when
        None; shares of the robots divided by each team's size under ``training_payload_share_unit = "robots"``),
        rounded by largest remainder, at least one each; they sum to ``world_count``."""
        count = len(self.training_payloads)
        shares = self.training_payload_shares or (1.0,) * count
        if self.training_payload_share_unit == "robots":
            shares = tuple(share / robots for share, (_, robots) in zip(shares, self.training_groups()))
        exact = [self.world_count * share / sum(shares) for share in shares]
        worlds = [int(value) for value in exact]
        by_remainder = sorted(range(count), key=lambda i: exact[i] - worlds[i], reverse=True)
        for i in by_remainder[: self.world_count - sum(worlds)]:
            worlds[i] += 1
        for i in range(count):  # a tiny share still gets a world, from the largest
            if worlds[i] == 0:
                worlds[max(range(count), key=worlds.__getitem__)] -= 1
                worlds[i] = 1
        return tuple(worlds)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly nested dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PLMTrainingConfig:
        """Inverse of :meth:`to_dict` (lists become tuples)."""
        data = dict(data)
        tuples = lambda d: {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        curriculum = dict(data["curriculum"])
        for name in ("phase3_init_noise_std", "phase3_max_noise_std"):
            curriculum.setdefault(name, None)  # a run saved before these existed trained phase 3 under the runner's noise
        data["curriculum"] = curriculum
        return cls(
            variant=Variant(**data.pop("variant")),
            curriculum=CurriculumConfig(**tuples(data.pop("curriculum"))),
            success=SuccessConfig(**data.pop("success")),
            annealing=AnnealingConfig(**tuples(data.pop("annealing"))),
            runner=RunnerConfig.from_dict(data.pop("runner")),
            **data,
        )


# ----------------------------------------------------------------------------------------------------
# the environment side of the curriculum
# ----------------------------------------------------------------------------------------------------


@runtime_checkable
class CurriculumEnv(Protocol):
    """What the curriculum asks of the environment (host calls, between iterations only)."""

    def set_phase(self, phase: int) -> None:
        """Switch the curriculum phase and re-randomize the model; the caller then resets every world."""
        ...

    def set_contact_frame_observation(self, update_rate: float, masked: bool, masked_share: float = 1.0) -> None:
        """Refresh ``bT_cf`` at ``update_rate`` Hz; ``masked``: show it for the first 2 s only (``cf_init``), in the
        first ``masked_share`` of the worlds (the others at ``update_rate`` throughout)."""
        ...

    def prepare_rollout(self) -> None:
        """Between rollouts: write the per-world randomized model properties (payload mass, friction)."""
        ...

    def set_lift_mass_warmup(self, start_range: tuple[float, float] | None, fraction: float) -> None:
        """Payload masses from the next :meth:`prepare_rollout` on: ``fraction`` (0..1) of the way from
        ``start_range`` [kg] to the configured range (``None`` or a fraction of 1: the configured range)."""
        ...

    def success_metrics(self) -> dict[str, float]:
        """Success measures since the last call (``pinch_contact_share``, ``lift_success_share``; NaN where
        nothing was measured) and how many samples each had (``*_count``); resets the tallies."""
        ...


class VecEnvWrapper:
    """A :class:`VecEnv` around another; attributes it does not define (the curriculum hooks) pass through."""

    def __init__(self, env: VecEnv):
        self.env = env
        self.world_count = env.world_count
        self.agent_count = env.agent_count
        self.action_size = env.action_size
        self.device = env.device
        self.observation_layout = env.observation_layout

    def __getattr__(self, name: str) -> Any:
        # Only reached for names this wrapper lacks; "env" itself must exist to avoid recursion.
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    def reset(self) -> Observations:
        return self.env.reset()

    def step(self, actions: torch.Tensor):
        return self.env.step(actions)

    def observe(self) -> Observations:
        """The observations of the current state, as :meth:`step` returns them (after a restored state)."""
        return self.env.observe()


class LocalCriticEnv(VecEnvWrapper):
    """IPPO: the critic group is the policy group, so robot ``r``'s critic sees only robot ``r``'s local inputs."""

    def __init__(self, env: VecEnv):
        super().__init__(env)
        groups = dict(env.observation_layout.groups)
        groups[CRITIC] = groups[POLICY]
        self.observation_layout = ObservationLayout(groups)

    @staticmethod
    def _local(observations: Observations) -> Observations:
        return {**observations, CRITIC: observations[POLICY]}

    def reset(self) -> Observations:
        return self._local(self.env.reset())

    def observe(self) -> Observations:
        return self._local(self.env.observe())

    def step(self, actions: torch.Tensor):
        observations, reward, terminated, truncated, extras = self.env.step(actions)
        extras = dict(extras)
        if "final_observation" in extras:
            extras["final_observation"] = self._local(extras["final_observation"])
        return self._local(observations), reward, terminated, truncated, extras


class CentralizedTeamEnv(VecEnvWrapper):
    """The centralized baseline: the whole team as one agent (joint observation in, joint action out).

    Policy observation ``(world, 1, N * 66)``: the robots' local observations side by side; critic observation
    ``(world, 1, 66N + 13)``: robot 0's critic group (every robot's inputs and the payload's state); action
    ``(world, 1, N * 9)``; reward and reward terms: the team mean.
    """

    def __init__(self, env: VecEnv):
        super().__init__(env)
        count = env.agent_count
        policy_terms = env.observation_layout.groups[POLICY]
        joint = tuple(ObservationTerm(f"robot{r}/{t.name}", t.size) for r in range(count) for t in policy_terms)
        groups = dict(env.observation_layout.groups)
        groups[POLICY] = joint
        self.observation_layout = ObservationLayout(groups)
        self.team_size = count
        self.agent_count = 1
        self.action_size = env.action_size * count

    def _join(self, observations: Observations) -> Observations:
        # Views, not copies: (world, robot, size) is contiguous, so the joint vector is a reshape.
        world_count = observations[POLICY].shape[0]
        return {
            **observations,
            POLICY: observations[POLICY].reshape(world_count, 1, -1),
            CRITIC: observations[CRITIC][:, :1],
        }

    def reset(self) -> Observations:
        return self._join(self.env.reset())

    def observe(self) -> Observations:
        return self._join(self.env.observe())

    def step(self, actions: torch.Tensor):
        team_actions = actions.reshape(actions.shape[0], self.team_size, -1)
        observations, reward, terminated, truncated, extras = self.env.step(team_actions)
        extras = dict(extras)
        if "final_observation" in extras:
            extras["final_observation"] = self._join(extras["final_observation"])
        terms = extras.get("reward_terms")
        if isinstance(terms, torch.Tensor):
            extras["reward_terms"] = terms.mean(dim=1, keepdim=True)
        elif isinstance(terms, dict):
            extras["reward_terms"] = {name: term.mean(dim=1, keepdim=True) for name, term in terms.items()}
        return self._join(observations), reward.mean(dim=1, keepdim=True), terminated, truncated, extras


def wrap_for_baseline(env: VecEnv, baseline: str) -> VecEnv:
    """The environment as the chosen training scheme sees it (MAPPO: unchanged)."""
    if baseline == "mappo":
        return env
    if baseline == "ippo":
        return LocalCriticEnv(env)
    if baseline == "centralized":
        return CentralizedTeamEnv(env)
    raise DecplmError(f"baseline must be one of {', '.join(BASELINES)}, got {baseline!r}")


# ----------------------------------------------------------------------------------------------------
# curriculum state and runner
# ----------------------------------------------------------------------------------------------------


@dataclass
class CurriculumState:
    """Where a run is in the curriculum and the ``cf_init`` annealing (stored in checkpoints)."""

    phase: int = 1
    """Current phase."""
    phase_iterations: int = 0
    """Iterations completed in the current phase."""
    anneal_stage: int = 0
    """Index into :attr:`AnnealingConfig.rates`."""
    stage_iterations: int = 0
    """Iterations completed at the current annealing stage."""
    recent_success: list[float] = field(default_factory=list)
    """The current phase's success measure of its last iterations that measured one (newest last)."""
    recent_counts: list[float] = field(default_factory=list)
    """How many samples (robots, lift commands) each of :attr:`recent_success` had: the window's mean weighs
    each iteration by them, so an iteration in which one world's episode ended early (a share of 0.5 or 1.0 from
    two robots) counts for what it measured and not as much as one that measured every world."""
    switches: list[list[int]] = field(default_factory=list)
    """``[iteration, from_phase, to_phase]`` of every phase switch so far."""

    def __post_init__(self) -> None:
        if len(self.recent_counts) != len(self.recent_success):  # a checkpoint from before the counts were kept
            self.recent_counts = [1.0] * len(self.recent_success)

    def windowed_success(self) -> float:
        """The count-weighted mean of :attr:`recent_success` (NaN when empty), what the switch rule compares."""
        total = sum(self.recent_counts)
        if total <= 0:
            return math.nan
        return sum(value * count for value, count in zip(self.recent_success, self.recent_counts)) / total

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CurriculumState:
        return cls(**data)


SUCCESS_MEASURE = {1: "pinch_contact_share", 2: "lift_success_share"}
"""The success measure that ends each phase (phase 3 is the last)."""


def advance_curriculum(
    state: CurriculumState, metrics: dict[str, float], config: PLMTrainingConfig, iteration: int
) -> bool:
    """Count one finished iteration into ``state`` and apply the curriculum and annealing rules.

    Args:
        state: updated in place.
        metrics: the iteration's :meth:`CurriculumEnv.success_metrics`.
        config: thresholds and schedules.
        iteration: the run's completed iterations (recorded with a switch).

    Returns:
        True when the phase changed (the caller switches the environment and resets it).
    """
    curriculum = config.curriculum
    state.phase_iterations += 1
    state.stage_iterations += 1
    annealing = config.annealing
    if config.variant.cf_init and state.anneal_stage < len(annealing.rates) - 1 and (
        state.stage_iterations >= annealing.stage_iterations
    ):
        state.anneal_stage += 1
        state.stage_iterations = 0
    measure = SUCCESS_MEASURE.get(state.phase)
    if measure is not None:
        value = metrics.get(measure, math.nan)
        count = float(metrics.get(measure.replace("_share", "_count"), 1.0))
        if math.isfinite(value) and count > 0:
            window = curriculum.success_window
            state.recent_success = (state.recent_success + [float(value)])[-window:]
            state.recent_counts = (state.recent_counts + [count])[-window:]
    if not curriculum.auto_advance or state.phase == PHASES[-1]:
        return False
    threshold = curriculum.pinch_success_threshold if state.phase == 1 else curriculum.lift_success_threshold
    windowed = state.windowed_success()
    succeeded = state.phase_iterations >= curriculum.min_phase_iterations and math.isfinite(windowed) and windowed >= threshold
    timed_out = state.phase_iterations >= curriculum.max_phase_iterations[state.phase - 1]
    if not (succeeded or timed_out):
        return False
    state.switches.append([iteration, state.phase, state.phase + 1])
    state.phase += 1
    state.phase_iterations = 0
    state.recent_success = []
    state.recent_counts = []
    return True


def lift_mass_warmup(config: PLMTrainingConfig, state: CurriculumState) -> tuple[tuple[float, float] | None, float]:
    """``(start range [kg], fraction done)`` of phase 2's payload-mass warm-up at ``state`` (``(None, 1.0)``
    outside phase 2 or with the warm-up off)."""
    c = config.curriculum
    if state.phase != 2 or c.lift_mass_warmup is None or c.lift_mass_warmup_iterations == 0:
        return None, 1.0
    return tuple(c.lift_mass_warmup), min(state.phase_iterations / c.lift_mass_warmup_iterations, 1.0)


def contact_frame_observation(config: PLMTrainingConfig, state: CurriculumState) -> tuple[float, bool, float]:
    """``(update_rate [Hz], masked, masked share)`` of the contact-frame observation at ``state``: with ``masked``,
    the first ``masked share`` of the worlds are in the ``cf_init`` mode and the others shown at ``update_rate``."""
    if not config.variant.cf_init:
        return DEFAULT_CONTACT_FRAME_RATE, False, 1.0
    annealing = config.annealing
    rate = annealing.rates[state.anneal_stage]
    # Every stage before the last shows the pose all episode; the last (0 Hz) is cf_init itself.
    if state.anneal_stage < len(annealing.rates) - 1:
        return rate, False, 1.0
    ramp = annealing.mask_ramp_iterations
    if ramp == 0 or state.stage_iterations >= ramp:
        return rate, True, 1.0
    tenths = min(10, 1 + (10 * state.stage_iterations) // ramp)
    return annealing.rates[-2], True, tenths / 10


class PLMRunner(Runner):
    """The :class:`~decplm.train.runner.Runner` with the curriculum and annealing between iterations.

    Args:
        env: the environment, seen through the baseline's wrapper; must implement :class:`CurriculumEnv`.
        config: the run's configuration.
        run_dir: where config, TensorBoard events and checkpoints go.
    """

    def __init__(
        self, env: VecEnv, config: PLMTrainingConfig, run_dir: Path | str, low_level: dict[str, Any] | None = None
    ):
        """``low_level``: the bundle of the frozen low-level policy the env runs
        (:func:`decplm.sim.low_level.low_level_bundle`), kept in every checkpoint; None reads
        ``config.low_level_policy`` when that file exists. A resumed checkpoint's own bundle replaces it."""
        if not isinstance(env, CurriculumEnv):
            raise DecplmError("PLM training needs an environment with the curriculum hooks (decplm.sim.torch_bridge.PLMTrainingEnv)")
        runner_config = config.runner
        # The centralized baseline acts for the whole team: each robot's share of the action gets the same noise
        # and the same ceiling.
        per_robot = {
            name: _noise_per_action(std, env.action_size, f"runner.model.{name}")
            for name in ("init_noise_std", "max_noise_std")
            if isinstance(std := getattr(runner_config.model, name), tuple)
        }
        if per_robot:
            runner_config = replace(runner_config, model=replace(runner_config.model, **per_robot))
        super().__init__(env, runner_config, run_dir)
        self.plm_config = config
        if low_level is None and config.low_level_policy and Path(config.low_level_policy).is_file():
            from decplm.sim.low_level import low_level_bundle

            low_level = low_level_bundle(config.low_level_policy)
        self.low_level = low_level
        self.warm_start: dict[str, Any] | None = None
        """What this run's networks started from (:func:`warm_start_record`), None for a fresh policy."""
        self.curriculum = CurriculumState(phase=config.curriculum.start_phase)
        self._applied: tuple[int, float, bool, float] | None = None
        actor = self.actor_critic.actor
        # Phases without their own noise stay under the runner's ceiling; phase 3 may have its own
        # (CurriculumConfig.phase3_init_noise_std / phase3_max_noise_std), as log std per action.
        self._runner_max_log_std = None if actor.max_log_std is None else actor.max_log_std.clone()
        self._phase3_log_std = None
        if config.curriculum.phase3_init_noise_std is not None:
            self._phase3_log_std = tuple(
                torch.log(torch.tensor(_noise_per_action(getattr(config.curriculum, name), env.action_size, f"curriculum.{name}")))
                .to(actor.log_std.device)
                for name in ("phase3_init_noise_std", "phase3_max_noise_std")
            )
        self._set_phase_noise(restart=True)  # a new run that starts in phase 3 starts at phase 3's noise

    def _set_phase_noise(self, restart: bool) -> None:
        """Put the actor's noise ceiling where the current phase has it; ``restart``: also start its log std at the
        phase's own initial noise, where the phase has one (phase 3 with ``phase3_init_noise_std``)."""
        actor = self.actor_critic.actor
        own = self._phase3_log_std if self.curriculum.phase == 3 else None
        ceiling = self._runner_max_log_std if own is None else own[1]
        actor.max_log_std = None if ceiling is None else ceiling.clone()
        if restart and own is not None:
            with torch.no_grad():
                actor.log_std.copy_(own[0])
        actor.clamp_noise_()

    def apply_curriculum(self) -> None:
        """Put the environment in the state's phase and contact-frame mode (resetting it if either changed), and
        its payload masses where phase 2's warm-up has them."""
        self.env.set_lift_mass_warmup(*lift_mass_warmup(self.plm_config, self.curriculum))
        rate, masked, share = contact_frame_observation(self.plm_config, self.curriculum)
        wanted = (self.curriculum.phase, rate, masked, share)
        if wanted == self._applied:
            return
        if self._applied is None or self._applied[0] != self.curriculum.phase:
            self.env.set_phase(self.curriculum.phase)
        self.env.set_contact_frame_observation(rate, masked, share)
        # A step of the mask's ramp (its end included: a masked world ignores the rate) masks more worlds from their
        # next step on; anything else starts every world anew.
        ramp_step = self._applied is not None and self._applied[0] == wanted[0] and self._applied[2] and masked
        self._applied = wanted
        if ramp_step:
            self.env.prepare_rollout()
        else:
            self.reset_env()

    def learn(self) -> dict[str, float]:
        self.apply_curriculum()
        return super().learn()

    def _scalars(self, sums, stats, collection_time: float, update_time: float) -> dict[str, float]:
        # Called once per iteration, after the update and before logging and saving: the curriculum's hook.
        scalars = super()._scalars(sums, stats, collection_time, update_time)
        metrics = self.env.success_metrics()
        if self.distributed.enabled:
            metrics = _success_over_processes(metrics, self.device)
        state = self.curriculum
        rate, masked, share = contact_frame_observation(self.plm_config, state)
        scalars["curriculum/phase"] = float(state.phase)
        scalars["curriculum/contact_frame_update_rate"] = rate
        scalars["curriculum/contact_frame_masked"] = share if masked else 0.0  # the share of worlds in cf_init
        start, fraction = lift_mass_warmup(self.plm_config, state)
        if start is not None:
            scalars["curriculum/lift_mass_warmup_fraction"] = fraction
        for name, value in metrics.items():
            if name.endswith("_count"):  # how many checks the share stands on (the switch rule weighs by it)
                scalars[f"curriculum/phase{state.phase}/{name}"] = value
            elif math.isfinite(value):
                scalars[f"curriculum/{name}"] = value
                scalars[f"curriculum/phase{state.phase}/{name}"] = value
        previous_phase = state.phase
        switched = advance_curriculum(state, metrics, self.plm_config, self.iteration)
        windowed = state.windowed_success()  # NaN right after a switch: the new phase's window is empty
        if math.isfinite(windowed):
            scalars[f"curriculum/phase{state.phase}/success_window"] = windowed
        if switched:
            tqdm.write(f"curriculum: phase {previous_phase} -> {state.phase} after iteration {self.iteration}")
            if self.distributed.is_main:
                # The policy as its phase left it, whatever the next phase does to it: 300 iterations of phase 2
                # can lose the pinch that phase 1 learned (evidence: git show 54c4be5:docs/results/plm_gpu_run1.md).
                # Resuming from it starts the next phase at its beginning; --init or eval take its networks.
                save_checkpoint(self.checkpoint_dir / f"phase{previous_phase}_end.pt", self.state_dict())
            self._set_phase_noise(restart=True)  # after the save: phase{N}_end.pt keeps the noise its phase ended with
        scalars["curriculum/phase_switches"] = float(len(state.switches))
        before = self._applied
        self.apply_curriculum()
        if self._applied == before:
            self.env.prepare_rollout()  # fresh per-world payload masses and friction for the next rollout
        return scalars

    def state_dict(self) -> dict[str, Any]:
        checkpoint = super().state_dict()
        checkpoint["curriculum"] = self.curriculum.to_dict()
        # The phase and contact-frame mode the env was last put in: a resume that continues its episodes is in them.
        checkpoint["curriculum_applied"] = None if self._applied is None else list(self._applied)
        checkpoint["plm"] = self.plm_config.to_dict()
        if self.low_level is not None:
            checkpoint["low_level"] = self.low_level
        if self.warm_start is not None:
            checkpoint["warm_start"] = self.warm_start
        return checkpoint

    def load(self, path: Path | str) -> None:
        """Continue from a checkpoint (:meth:`decplm.train.runner.Runner.load`) in its curriculum phase and
        contact-frame mode. Where the env took back the episodes in progress at the save (``last_env.pt``: their
        physics, clocks, commands, random draws, the model's randomized properties, the env's phase and mode), they go
        on as they would have without the interruption; :meth:`apply_curriculum` resets them only where this run's
        config wants another phase or mode than the saved run had. Without them (a checkpoint from before they were
        kept, a copy, another world count, payload or team split), the run starts fresh, staggered episodes in the
        restored phase and mode."""
        super().load(path)
        checkpoint = load_checkpoint(path, map_location="cpu")
        if "curriculum" in checkpoint:
            self.curriculum = CurriculumState.from_dict(checkpoint["curriculum"])
        if isinstance(checkpoint.get("low_level"), dict):
            self.low_level = checkpoint["low_level"]
        self.warm_start = checkpoint.get("warm_start")
        self._set_phase_noise(restart=False)  # the restored phase's ceiling over the restored noise
        applied = checkpoint.get("curriculum_applied")
        if self.observations is not None and applied is not None:
            phase, rate, masked, share = applied
            self._applied = (int(phase), float(rate), bool(masked), float(share))
        else:
            self._applied = None
            self.observations = None

    def initialize_from(self, path: Path | str, noise: str = "checkpoint") -> None:
        """Warm-start the networks and normalizers (not the optimizer or counters) from another run's checkpoint,
        e.g. phase 2 from a phase-1 policy; the ``cf_init`` annealing stage carries over from a ``cf_init`` checkpoint
        (from a ``cf+`` one, a ``cf_init`` run starts the schedule at its first rate).

        Args:
            path: the checkpoint (a full one or a weights-only copy).
            noise: ``"checkpoint"`` keeps the exploration noise (the actor's log std) the checkpoint learned;
                ``"config"`` restarts it at this run's ``init_noise_std`` (in phase 3 at
                ``curriculum.phase3_init_noise_std`` where given), for a phase whose config asks for
                less (or more) exploration than the last phase ended with. Either way it starts under this run's
                ceiling for its phase.
        """
        if noise not in INIT_NOISE_CHOICES:
            raise DecplmError(f"init noise must be one of {', '.join(INIT_NOISE_CHOICES)}; got {noise!r}")
        checkpoint = load_checkpoint(path, map_location=self.device)
        self.warm_start = warm_start_record(checkpoint, path)
        actor = self.actor_critic.actor
        fresh_log_std = actor.log_std.detach().clone()
        saved_critic = checkpoint.get("config", {}).get("model", {}).get("critic_kind", "mlp")
        if checkpoint["agent_count"] != self.env.agent_count or saved_critic != self.config.model.critic_kind:
            # Another team size or critic: each robot's actor is the same network on any team, but the critics see
            # the whole team (their inputs grow with it), so they start afresh and learn this team's values.
            check_compatible(policy_part(checkpoint), policy_layout(self.env.observation_layout), self.env.action_size,
                             model_config=self.config.model, actor_only=True)
            self.actor_critic.load_state_dict(
                {k: v for k, v in checkpoint["model"].items() if k.startswith(ACTOR_STATE_PREFIXES)}, strict=False
            )
            warmup = self.config.critic_warmup_iterations
            critics = (f"and learn alone for {warmup} iteration{'s' if warmup != 1 else ''}" if warmup
                       else "(runner.critic_warmup_iterations lets them learn before the actor does)")
            onto = (f"{self.env.agent_count} robots" if self.config.model.critic_kind == saved_critic
                    else f"the {self.config.model.critic_kind} critic's rows (one a robot)")
            print(f"decplm: --init {path}: its actor, trained with {checkpoint['agent_count']} robots and the {saved_critic} "
                  f"critic, on {onto}; the critics start afresh {critics}")
        else:
            check_compatible(checkpoint, self.env.observation_layout, self.env.action_size, self.env.agent_count, self.config.model)
            self.actor_critic.load_state_dict(checkpoint["model"])
        if noise == "config":
            with torch.no_grad():
                actor.log_std.copy_(fresh_log_std)
        actor.clamp_noise_()
        saved = checkpoint.get("curriculum")
        # The cf_init schedule goes on where a cf_init run left it; a cf+ run never annealed (its counter only counts
        # iterations), so a cf_init run from its weights starts the schedule at the first rate.
        saved_cf_init = bool((checkpoint.get("plm") or {}).get("variant", {}).get("cf_init", False))
        if saved is not None and saved_cf_init:
            self.curriculum.anneal_stage = int(saved["anneal_stage"])
            self.curriculum.stage_iterations = int(saved["stage_iterations"])


def warm_start_record(checkpoint: dict[str, Any], path: Path | str) -> dict[str, Any]:
    """What a run warm-started (``--init``) from ``path`` records in its checkpoints as ``warm_start``: the file
    (path and SHA-256), the commit and iteration it was saved at, its team size, its curriculum's phase and
    switches, and the record of its own warm start (``warm_start``, None for a run from a fresh policy), so a
    fine-tuned checkpoint carries its whole lineage: ``decplm.train.plm.lineage`` lists it."""
    return {"source": str(path), "sha256": file_sha256(path), **_run_summary(checkpoint),
            "warm_start": checkpoint.get("warm_start")}


def lineage(checkpoint: dict[str, Any]) -> list[dict[str, Any]]:
    """The runs behind ``checkpoint``, oldest first: each warm start's record (:func:`warm_start_record`, without
    its nested ``warm_start``), then the checkpoint's own run (``source`` None: its phase, switches, iteration)."""
    runs = [{"source": None, "sha256": None, **_run_summary(checkpoint)}]
    record = checkpoint.get("warm_start")
    while record is not None:
        runs.append({key: value for key, value in record.items() if key != "warm_start"})
        record = record.get("warm_start")
    return runs[::-1]


def _run_summary(checkpoint: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint's place in its run: commit, iteration, team size, curriculum phase and switches."""
    curriculum = checkpoint.get("curriculum") or {}
    return {"git_commit": checkpoint.get("git_commit"), "iteration": checkpoint.get("iteration"),
            "agent_count": checkpoint.get("agent_count"), "phase": curriculum.get("phase"),
            "switches": [list(switch) for switch in curriculum.get("switches", [])]}


ACTOR_STATE_PREFIXES = ("actor.", "policy_normalizer.")
"""The parts of a checkpoint's ``model`` state that are each robot's own policy (the rest: the critics and the
value normalizer, which see the whole team)."""


def policy_layout(layout: ObservationLayout) -> ObservationLayout:
    """``layout`` with its policy group only: what an actor's inputs are, on any team size."""
    return ObservationLayout({POLICY: layout.groups[POLICY]})


def policy_part(checkpoint: dict) -> dict:
    """A checkpoint as its actor alone: the observation layout's policy group, no agent count."""
    layout = ObservationLayout.from_dict(checkpoint["observation_layout"])
    return {**checkpoint, "observation_layout": policy_layout(layout).to_dict()}


def _noise_per_action(values: float | tuple[float, ...], action_size: int, name: str) -> tuple[float, ...]:
    """A noise setting (one value, one per action of a robot, or one per action) as one value per action of the
    actor: the centralized baseline's joint action gets each robot's share alike."""
    values = tuple(values) if isinstance(values, (tuple, list)) else (float(values),)
    if action_size % len(values) == 0:  # one value, one per action, or one per action of a robot
        return values * (action_size // len(values))
    raise DecplmError(f"{name} has {len(values)} values for {action_size} actions: give one, or one per action")


def train_plm(
    env: VecEnv,
    config: PLMTrainingConfig,
    run_dir: Path | str,
    resume: bool | Path | str = False,
    init: Path | str | None = None,
    low_level: dict[str, Any] | None = None,
    init_noise: str = "checkpoint",
    time_limit_s: float | None = None,
    time_limit_start: float | None = None,
) -> PLMRunner:
    """Train the high-level policy; the library entry point behind ``decplm train plm``.

    Args:
        env: the PLM environment with the curriculum hooks, already wrapped for ``config.baseline``
            (:func:`decplm.train.plm_task.make_plm_training_env` builds it).
        config: the run's configuration.
        run_dir: output folder (``plm_config.json``, ``config.json``, TensorBoard events, checkpoints/).
        resume: False to start fresh; True to continue from ``run_dir/checkpoints/last.pt`` if it exists; a
            path to continue from that checkpoint (iteration counter, optimizer, curriculum state).
        init: a checkpoint to take the networks from (ignored when resuming from a checkpoint).
        init_noise: with ``init``, keep the checkpoint's exploration noise (``"checkpoint"``) or restart it at
            ``config``'s ``init_noise_std`` (``"config"``); see :meth:`PLMRunner.initialize_from`.
        low_level: the bundle of the low-level policy ``env`` runs, saved in every checkpoint (see
            :class:`PLMRunner`).
        time_limit_s: stop before this many seconds [s] have passed since ``time_limit_start``, with ``last.pt``
            saved (curriculum state included) for ``resume=True`` to continue at the next iteration; see
            :func:`decplm.train.runner.train`. None: no limit.
        time_limit_start: the :func:`decplm.time_limit.clock` reading the limit counts from; default: this call.

    Returns:
        The runner after training.
    """
    started = clock()
    run_dir = Path(run_dir)
    checkpoint_path = resume_checkpoint(run_dir, resume)
    _seed_all(config.seed)  # before the networks are built: the same initialization on every process
    runner = PLMRunner(env, config, run_dir, low_level=low_level)
    runner.time_limit = make_time_limit(time_limit_s, time_limit_start, started)
    if runner.distributed.enabled:
        # The networks are alike on every process; the rollouts and minibatches drawn from here differ.
        _seed_all(process_seed(config.seed, runner.distributed.rank))
    if checkpoint_path is not None:
        runner.load(checkpoint_path)
    elif init is not None:
        runner.initialize_from(init, noise=init_noise)
    run_dir.mkdir(parents=True, exist_ok=True)
    if runner.distributed.is_main:
        (run_dir / "config.json").write_text(json.dumps(config.runner.to_dict(), indent=2) + "\n")
        (run_dir / "plm_config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")
    runner.learn()
    return runner


SUCCESS_WEIGHTS: dict[str, str] = {
    "pinch_contact_share": "pinch_contact_count",
    "lift_success_share": "lift_success_count",
    "lift_raised_height": "lift_success_count",
    "lift_commanded_height": "lift_success_count",
}
"""Each success measure of :meth:`CurriculumEnv.success_metrics` that is a mean over checks, and the count of checks
it stands on: what pooling weighs it by (over parts of a mixed run, over processes)."""


def success_weights(metrics: dict[str, float]) -> dict[str, str]:
    """The measures of ``metrics`` to pool and their counts: :data:`SUCCESS_WEIGHTS` where present, and any other
    ``<name>_share`` beside a ``<name>_count``."""
    weights = {name: count for name, count in SUCCESS_WEIGHTS.items() if name in metrics and count in metrics}
    weights.update({name: f"{name[:-6]}_count" for name in metrics
                    if name.endswith("_share") and name not in weights and f"{name[:-6]}_count" in metrics})
    return weights


def pool_success_metrics(each: list[dict[str, float]]) -> dict[str, float]:
    """Success measures of several sets of worlds as one: each count summed, each measure count-weighted over the
    sets where it was measured (NaN where none was). The sets must report the same measures."""
    weights = success_weights(each[0])
    pooled = {count: float(sum(metrics[count] for metrics in each)) for count in sorted(set(weights.values()))}
    for name, count in weights.items():
        weighed = [(metrics[name], metrics[count]) for metrics in each if metrics[count] > 0 and math.isfinite(metrics[name])]
        total = sum(n for _, n in weighed)
        pooled[name] = sum(value * n for value, n in weighed) / total if total > 0 else math.nan
    return pooled


def _success_over_processes(metrics: dict[str, float], device: torch.device) -> dict[str, float]:
    """The success measures (:func:`success_weights`) pooled over the processes, count-weighted, so every process sees
    the same success and switches curriculum phase at the same iteration."""
    weights = success_weights(metrics)
    names, counts = list(weights), sorted(set(weights.values()))
    values = [float(metrics[name]) * float(metrics[weights[name]])
              if metrics[weights[name]] > 0 and math.isfinite(metrics[name]) else 0.0 for name in names]
    values += [float(metrics[count]) for count in counts]
    pooled = all_reduce_sum_(torch.tensor(values, dtype=torch.float64, device=device)).tolist()
    out = dict(metrics)
    out.update(zip(counts, pooled[len(names):]))
    for name, total in zip(names, pooled[: len(names)]):
        out[name] = total / out[weights[name]] if out[weights[name]] > 0 else math.nan
    return out


# ----------------------------------------------------------------------------------------------------
# deployment: the shared actor on any team size
# ----------------------------------------------------------------------------------------------------


class PLMActor(nn.Module):
    """The trained shared actor with its observation normalizer: ``(..., robot, 66) -> (..., robot, 9)``.

    It sees one robot's local observation at a time, so it runs on any number of robots.
    """

    def __init__(self, normalizer: nn.Module, mean_net: nn.Module):
        super().__init__()
        self.normalizer = normalizer
        self.mean_net = mean_net

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        """Deterministic actions (the Gaussian's mean) for raw ``policy`` observations."""
        return self.mean_net(self.normalizer(observations))


def load_plm_actor(path: Path | str, policy_terms: tuple[ObservationTerm, ...], action_size: int) -> PLMActor:
    """The shared actor of a PLM checkpoint, checked against an environment's per-robot observation.

    Only the ``policy`` group must match: the critics (whose input grows with the team) are not needed.

    Raises:
        CheckpointMismatchError: the policy group or the action size differs (e.g. a centralized checkpoint).
    """
    from decplm.train.checkpoint import actor_critic_from_checkpoint

    checkpoint = load_checkpoint(path)
    saved = ObservationLayout.from_dict(checkpoint["observation_layout"])
    problems = policy_layout(saved).differences(ObservationLayout({POLICY: tuple(policy_terms)}))
    if checkpoint["action_size"] != action_size:
        problems.append(f"action size: checkpoint has {checkpoint['action_size']}, environment has {action_size}")
    if problems:
        raise CheckpointMismatchError(f"{path} does not fit this team's robots: " + "; ".join(problems))
    actor_critic = actor_critic_from_checkpoint(checkpoint)
    normalizer = actor_critic.policy_normalizer
    if not isinstance(normalizer, RunningMeanStd):
        normalizer = nn.Identity()
    return PLMActor(normalizer, actor_critic.actor.mean_net).eval()


__all__ = [
    "BASELINES",
    "AnnealingConfig",
    "CentralizedTeamEnv",
    "CurriculumConfig",
    "CurriculumEnv",
    "CurriculumState",
    "LocalCriticEnv",
    "PLMActor",
    "PLMRunner",
    "PLMTrainingConfig",
    "SuccessConfig",
    "Variant",
    "advance_curriculum",
    "contact_frame_observation",
    "default_plm_runner_config",
    "load_plm_actor",
    "train_plm",
    "wrap_for_baseline",
]
