"""Reward terms (SPEC 4): one kernel writes every term into ``terms[world, robot, term]`` and their
weighted sum into ``total[world, robot]``.

Sign convention: each term holds the *signed*, unweighted reward as SPEC 4 writes it (``contact_constellation
= −d``, penalties ``−‖·‖²``, tracking rewards ``exp(−e²/σ²)``, binary terms ±1), and every weight is a
non-negative scale, so ``total = Σ_k weight_k · term_k``. A term outside its time window, outside its
training phases, or switched off by the ``const±`` choice is written as exactly 0.

Schedules live in two small device tables built from :class:`RewardConfig` (:func:`write_reward_term_tables`):
the effective weight of each term in the current phase, and each term's active window of episode time.
Changing phase rewrites those tables in place, so a captured CUDA graph stays valid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from decplm.kernels.commands import PHASES, CommandTimeline
from decplm.kernels.constellation import (
    ConstellationConfig,
    base_constellation_distance,
    base_target_pose,
    contact_constellation_distance,
)
from decplm.kernels.frames import projected_gravity, rotate_planar, rotation_angle, yaw_of_quat

# Nothing differentiates through these kernels: no adjoint code to generate and compile (a cold start compiles
# every module of the step).
wp.set_module_options({"enable_backward": False})

TERM_NAMES: tuple[str, ...] = (
    "contact_constellation",
    "base_constellation",
    "contact_position",
    "contact_orientation",
    "base_position",
    "base_orientation",
    "contact",
    "height_tracking",
    "linear_velocity_tracking",
    "yaw_rate_tracking",
    "joint_torques",
    "joint_velocities",
    "joint_accelerations",
    "action_rate",
    "leg_motion",
    "payload_levelness",
    "payload_acceleration",
    "outside_contact_region",
    "lost_contact",
    "pad_force",
    "pad_force_excess",
    "robot_clearance",
    "termination",
)
"""Stable term names, in buffer order; logged as ``reward/<name>``."""

TERM_COUNT = len(TERM_NAMES)
CONSTELLATION_TERMS = ("contact_constellation", "base_constellation")
"""Terms used by the ``const+`` variant only."""
SEPARATE_ERROR_TERMS = ("contact_position", "contact_orientation", "base_position", "base_orientation")
"""Terms used by the ``const−`` ablation only (position and orientation errors instead of constellations)."""

LEG_JOINT_COUNT = wp.constant(12)
"""Leg joints come first in the per-robot joint order (docs/conventions.md)."""

# Buffer indices, as Warp constants so the kernel can use them.
TERM_CONTACT_CONSTELLATION = wp.constant(TERM_NAMES.index("contact_constellation"))
TERM_BASE_CONSTELLATION = wp.constant(TERM_NAMES.index("base_constellation"))
TERM_CONTACT_POSITION = wp.constant(TERM_NAMES.index("contact_position"))
TERM_CONTACT_ORIENTATION = wp.constant(TERM_NAMES.index("contact_orientation"))
TERM_BASE_POSITION = wp.constant(TERM_NAMES.index("base_position"))
TERM_BASE_ORIENTATION = wp.constant(TERM_NAMES.index("base_orientation"))
TERM_CONTACT = wp.constant(TERM_NAMES.index("contact"))
TERM_HEIGHT_TRACKING = wp.constant(TERM_NAMES.index("height_tracking"))
TERM_LINEAR_VELOCITY_TRACKING = wp.constant(TERM_NAMES.index("linear_velocity_tracking"))
TERM_YAW_RATE_TRACKING = wp.constant(TERM_NAMES.index("yaw_rate_tracking"))
TERM_JOINT_TORQUES = wp.constant(TERM_NAMES.index("joint_torques"))
TERM_JOINT_VELOCITIES = wp.constant(TERM_NAMES.index("joint_velocities"))
TERM_JOINT_ACCELERATIONS = wp.constant(TERM_NAMES.index("joint_accelerations"))
TERM_ACTION_RATE = wp.constant(TERM_NAMES.index("action_rate"))
TERM_LEG_MOTION = wp.constant(TERM_NAMES.index("leg_motion"))
TERM_PAYLOAD_LEVELNESS = wp.constant(TERM_NAMES.index("payload_levelness"))
TERM_PAYLOAD_ACCELERATION = wp.constant(TERM_NAMES.index("payload_acceleration"))
TERM_OUTSIDE_CONTACT_REGION = wp.constant(TERM_NAMES.index("outside_contact_region"))
TERM_LOST_CONTACT = wp.constant(TERM_NAMES.index("lost_contact"))
TERM_PAD_FORCE = wp.constant(TERM_NAMES.index("pad_force"))
TERM_PAD_FORCE_EXCESS = wp.constant(TERM_NAMES.index("pad_force_excess"))
TERM_ROBOT_CLEARANCE = wp.constant(TERM_NAMES.index("robot_clearance"))
TERM_TERMINATION = wp.constant(TERM_NAMES.index("termination"))
LEG_SEGMENT_POINTS = wp.constant(8)
"""Per robot, the bodies whose frames bound its leg segments: the four thighs (frame at the hip's outboard end), then
the four calves (frame at the knee), in :data:`~decplm.usd.robot.LEG_NAMES` order: thigh ``i`` runs from its frame
to calf ``i``'s, calf ``i`` from its frame to its foot."""
NO_OTHER_ROBOT_GAP = wp.constant(1.0e9)
"""``robot_gap`` [m] where a world has no other robot."""

_TIMELINE = CommandTimeline()
_FOREVER = math.inf


@dataclass(frozen=True)
class RewardTerm:
    """Weight and schedule of one reward term."""

    weight: float
    """Non-negative scale [reward per unit of the term] (the term carries the sign)."""
    start_time: float = 0.0
    """Episode time [s] from which the term is active (inclusive)."""
    end_time: float = _FOREVER
    """Episode time [s] at which the term stops being active (exclusive); ``inf`` for never."""
    phases: tuple[int, ...] = PHASES
    """Training phases (1 pinch, 2 lift, 3 move) in which the term is on."""
    phase_scales: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """Extra factor [-] on ``weight`` in phases 1, 2, 3 (the phase-1 leg-motion penalty is heavier)."""

    def __post_init__(self) -> None:
        if self.weight < 0.0:
            raise ValueError("RewardTerm.weight must be >= 0; the term itself carries the sign")
        if not self.start_time <= self.end_time:
            raise ValueError("RewardTerm needs start_time <= end_time")
        if any(phase not in PHASES for phase in self.phases):
            raise ValueError(f"RewardTerm.phases must be drawn from {PHASES}")

    def weight_in_phase(self, phase: int) -> float:
        """Effective weight [-] in ``phase`` (0 when the term is off there)."""
        return self.weight * self.phase_scales[phase - 1] if phase in self.phases else 0.0


@dataclass(frozen=True)
class RewardConfig:
    """Every reward term's weight, active episode-time window and phases, and the terms' parameters.

    Default windows follow :class:`~decplm.kernels.commands.CommandTimeline`'s defaults (lift at 3 s,
    move at 5 s). Weights are starting points from the paper's description, to be tuned.
    """

    contact_constellation: RewardTerm = RewardTerm(5.0)
    """``−d(P_pad, P_cf)`` [m²]: pad contact constellation against the contact frame's."""
    base_constellation: RewardTerm = RewardTerm(2.0)
    """``−d(P_base, P_rigid)`` [m²]: base constellation against its rigid-attachment targets."""
    contact_position: RewardTerm = RewardTerm(5.0)
    """``const−`` only: ``−‖p_pad − p_cf‖²`` [m²]."""
    contact_orientation: RewardTerm = RewardTerm(1.0)
    """``const−`` only: ``−(1 − n_pad · n_cf)`` [-], misalignment of pad and contact normals (+x axes)."""
    base_position: RewardTerm = RewardTerm(2.0)
    """``const−`` only: ``−‖p_base − p_base*‖²`` [m²] against the rigid-attachment base pose."""
    base_orientation: RewardTerm = RewardTerm(0.5)
    """``const−`` only: ``−angle(q_base⁻¹ q_base*)²`` [rad²]."""
    contact: RewardTerm = RewardTerm(1.0, end_time=_TIMELINE.move_start_time)
    """``1`` while the pad touches the payload, else ``0`` [-] (contact formation)."""
    height_tracking: RewardTerm = RewardTerm(2.0, start_time=_TIMELINE.lift_start_time, phases=(2, 3))
    """``exp(−(z − z_target)² / σ_h²)`` [-], payload height against the target payload pose's, which rises from
    rest toward the active command ``h`` at :attr:`~decplm.kernels.commands.CommandTimeline.lift_rate`."""
    linear_velocity_tracking: RewardTerm = RewardTerm(2.0, start_time=_TIMELINE.move_start_time, phases=(3,))
    """``exp(−‖v_xy − v_cmd‖² / σ_v²)`` [-], payload planar velocity in its heading frame."""
    yaw_rate_tracking: RewardTerm = RewardTerm(1.0, start_time=_TIMELINE.move_start_time, phases=(3,))
    """``exp(−(ω_z − ω_cmd)² / σ_ω²)`` [-], payload yaw rate."""
    joint_torques: RewardTerm = RewardTerm(1.0e-4)
    """``−Σ τ_j²`` [N²·m²] over all 18 joints."""
    joint_velocities: RewardTerm = RewardTerm(1.0e-4)
    """``−Σ q̇_j²`` [rad²/s²] over all 18 joints."""
    joint_accelerations: RewardTerm = RewardTerm(2.5e-7)
    """``−Σ q̈_j²`` [rad²/s⁴], q̈ by finite difference over one control step."""
    action_rate: RewardTerm = RewardTerm(0.01)
    """``−Σ (a − a_prev)²`` [-] over the 9 high-level actions."""
    leg_motion: RewardTerm = RewardTerm(0.05, end_time=4.0, phases=(1, 2), phase_scales=(10.0, 1.0, 1.0))
    """``−Σ q̇_leg²`` [rad²/s²] over the 12 leg joints, while the arm alone should act (0–4 s)."""
    payload_levelness: RewardTerm = RewardTerm(1.0, phases=(2, 3))
    """``−‖g_xy‖²`` [-]: horizontal part of gravity's direction in the payload frame (0 when level)."""
    payload_acceleration: RewardTerm = RewardTerm(1.0e-3, start_time=_TIMELINE.lift_start_time, phases=(2, 3))
    """``−(‖a‖² + ‖α‖²)`` [m²/s⁴ + rad²/s⁴], payload linear and angular acceleration (finite difference)."""
    outside_contact_region: RewardTerm = RewardTerm(1.0)
    """``−1`` [-] while the pad touches the payload farther than ``contact_region_radius`` from its frame."""
    lost_contact: RewardTerm = RewardTerm(1.0)
    """``−1`` [-] while a pad that touched the payload earlier in the episode no longer does."""
    pad_force: RewardTerm = RewardTerm(0.0, start_time=_TIMELINE.lift_start_time, phases=(2, 3))
    """``min(F / F*, 1)`` [-] while the pad touches the payload, ``F`` its normal force [N] and ``F*``
    :attr:`pad_force_target`: the squeeze itself, which no other term sees (a pad that presses less stays where it
    was until it slips, so the contact terms notice only once it has let go). Off by default (weight 0, the paper has
    no such term). Why it exists: a team trained with the defaults (this term off) drops its logs in the move, when
    the pads' squeeze falls from about 47 N to 16-33 N and the payload sinks, and its arm actions are what keeps the
    squeeze up then: with them frozen from 5 s, its drops rise from 11 to 26 % of logs
    (evidence: git show 54c4be5:docs/results/plm_gpu_run4.md)."""
    pad_force_target: float = 50.0
    """Normal force [N] at which :attr:`pad_force` saturates: about the 47 N that the pads of a team trained without
    the term press on the logs it holds through the move (see :attr:`pad_force`)."""
    pad_force_excess: RewardTerm = RewardTerm(0.0, start_time=_TIMELINE.lift_start_time, phases=(2, 3))
    """``−max(F / (m · F_hold) − 1, 0)`` [-] while the pad touches the payload: how far its normal force ``F`` [N]
    exceeds :attr:`pad_force_excess_margin` (``m``) times the force each pad needs for friction alone to hold the
    payload's weight, ``F_hold = M g / (μ N)`` for that world's payload mass ``M``, pad-payload friction ``μ`` and team
    size ``N``. A squeeze far above ``F_hold`` holds the payload no better while its reaction pushes on every robot's
    base: a team trained without the term presses about 5× ``F_hold`` on the 2 kg log with 2 robots (59 N) and 7× on
    the 15 kg box with 10 (132 N). The term scales with each world's own mass, friction and team size, so it means the
    same on any payload and team. Off by default (weight 0, the paper has no such term)."""
    pad_force_excess_margin: float = 2.0
    """Multiple of the friction-hold force ``F_hold`` [-] a pad may press with before :attr:`pad_force_excess`
    penalizes it (the randomized friction, mass and the move's accelerations need some margin above 1)."""
    robot_clearance: RewardTerm = RewardTerm(0.0)
    """``−max(1 − g / g*, 0)`` [-]: how far the least distance ``g`` [m] between this robot's leg segments (thighs and
    calves, hip to knee to foot) and any other robot's of the world has fallen inside :attr:`robot_clearance_distance`
    ``g*`` (−1 when two segments cross). Evaluation counts two robots' bodies touching as a robot failure, and nothing
    else in the reward sees a neighbour: a team carrying a box with 10 robots keeps its pinch but brings neighbours'
    calves together during the move (7 of 8 CPU probe episodes of the team shipped before this term). The
    distance rises smoothly from the segments' centre lines, so the term warns before the shells (calf radius 13 mm,
    thigh 17 mm, foot 22 mm) touch. Off by default (weight 0, the paper has no such term)."""
    robot_clearance_distance: float = 0.06
    """Distance [m] between two robots' leg segments below which :attr:`robot_clearance` penalizes it. The leg shells
    touch at about 0.03-0.045 m; a pinch that stands still keeps more: with 10 robots on the 2 kg box, the zero action
    on the IK arm reference (``decplm eval plm --policy reference``, 8 CPU episodes) brings neighbours from 0.152 m
    at the start to 0.053-0.085 m, and none touch, where the shipped team, carrying, comes to 0.002-0.061 m. At 0.1 m
    the term would also penalize that standing pinch."""
    termination: RewardTerm = RewardTerm(20.0)
    """``−(1 + termination_remaining_rate · T_left)`` [-] on the step a world's episode ends by a drop or a fall
    (not a time-out), for every robot of it, ``T_left`` [s] being what remained of the episode. Written by
    :func:`apply_termination_penalty` after the terminations are known."""
    termination_remaining_rate: float = 5.0
    """Growth [1/s] of the termination penalty with the time left in the episode. Most terms are penalties, so
    ending an episode early spares a team the rest of them: a team whose pads have let go pays about 1.5-2 per
    robot and control step (``lost_contact`` 1, the contact constellation ~0.5, outside its region), 75-100 per
    second. A fixed penalty of 20 (the rate at 0) is what 10-13 steps of that cost, so from the lift on, knocking
    a 0.1-2 kg payload over (a drop ends the episode) pays far better than holding it, and a team trained under it
    loses its pinch that way: over 500 phase-2 iterations of 32 worlds, contact at 4 s falls 0.38 → 0.08 and 60-75 %
    of episodes end by a drop (evidence: git show 54c4be5:docs/results/plm_phase2_cpu_probe.md). At 5/s the penalty
    (weight 20) grows by 100 per second left, 2 per step: ending early never pays better than staying in contact's
    worst steady state."""

    use_constellation: bool = True
    """``True`` for ``const+`` (constellation terms), ``False`` for the ``const−`` ablation (separate errors)."""
    height_sigma: float = 0.05
    """Scale σ_h [m] of the height-tracking exponential."""
    linear_velocity_sigma: float = 0.3
    """Scale σ_v [m/s] of the velocity-tracking exponential. Why this wide: a team that stands still misses a
    command of the protocol's U(−0.4, 0.4) m/s per axis by 0.33 m/s RMS, where ``exp(−e²/σ_v²)`` at σ_v = 0.1 m/s
    is 2e-5 and flat, so nothing in it points a standing team toward moving: at 0.1 m/s a team's velocity term
    stays flat through 752 phase-3 iterations and it carries nothing (its error on the box, 0.218 m/s, is
    standing still's). At 0.3 m/s it is 0.30 there and steepest near it, and a team trained with it (and with more
    base-command noise, so the two are not separated) carries the log at 0.093 m/s after 696 phase-3 iterations
    (evidence: git show 54c4be5:docs/results/plm_gpu_run4.md). Isaac Lab's and legged_gym's locomotion tasks use
    0.5 m/s."""
    yaw_rate_sigma: float = 0.4
    """Scale σ_ω [rad/s] of the yaw-rate-tracking exponential; wider than 0.2 rad/s for the same reason as
    :attr:`linear_velocity_sigma`."""
    contact_region_radius: float = 0.05
    """Radius [m], in the contact frame's tangent plane, of the assigned contact region."""
    control_dt: float = 0.02
    """Control step [s] (50 Hz) used for the finite-difference accelerations."""
    constellation: ConstellationConfig = field(default_factory=ConstellationConfig)
    """Constellation geometry."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.pad_force_excess_margin) and self.pad_force_excess_margin > 0.0):
            raise ValueError(f"RewardConfig.pad_force_excess_margin must be a positive number, got {self.pad_force_excess_margin}")
        if not (math.isfinite(self.robot_clearance_distance) and self.robot_clearance_distance > 0.0):
            raise ValueError(f"RewardConfig.robot_clearance_distance must be a positive distance [m], got {self.robot_clearance_distance}")
        if not self.pad_force_target > 0.0:
            raise ValueError(f"RewardConfig.pad_force_target must be a positive force [N], got {self.pad_force_target}")

    def uses_robot_gaps(self) -> bool:
        """Whether :attr:`robot_clearance` is on in any phase (the env then measures ``robot_gap`` every step)."""
        return any(self.robot_clearance.weight_in_phase(phase) != 0.0 for phase in PHASES)

    def term(self, name: str) -> RewardTerm:
        """The :class:`RewardTerm` called ``name`` (one of :data:`TERM_NAMES`)."""
        return getattr(self, name)

    def uses_term(self, name: str) -> bool:
        """Whether the ``const±`` choice keeps ``name``."""
        if name in CONSTELLATION_TERMS:
            return self.use_constellation
        if name in SEPARATE_ERROR_TERMS:
            return not self.use_constellation
        return True

    def weights_in_phase(self, phase: int) -> np.ndarray:
        """``(term,)`` float32 effective weights in ``phase`` (0 for terms that are off)."""
        return np.array(
            [self.term(n).weight_in_phase(phase) if self.uses_term(n) else 0.0 for n in TERM_NAMES], dtype=np.float32
        )

    @property
    def windows(self) -> np.ndarray:
        """``(term, 2)`` float32 active windows ``[start, end)`` of episode time [s]."""
        return np.array([(self.term(n).start_time, self.term(n).end_time) for n in TERM_NAMES], dtype=np.float32)


# ----------------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------------


@wp.func
def gate(value: float, weight: float, window: wp.vec2, episode_time: float) -> float:
    """``value`` when the term is on (non-zero weight, inside its window), else exactly 0."""
    active = weight != 0.0 and episode_time >= window[0] and episode_time < window[1]
    return wp.where(active, value, 0.0)


@wp.func
def squared_sum(values: wp.array3d(dtype=float), world: int, robot: int, start: int, stop: int) -> float:
    total = float(0.0)
    for j in range(start, stop):
        total += values[world, robot, j] * values[world, robot, j]
    return total


@wp.func
def segment_distance(p0: wp.vec3, p1: wp.vec3, q0: wp.vec3, q1: wp.vec3) -> float:
    """Least distance [m] between segments ``p0 p1`` and ``q0 q1`` (either may be a point)."""
    d1 = p1 - p0
    d2 = q1 - q0
    r = p0 - q0
    a = wp.dot(d1, d1)
    e = wp.dot(d2, d2)
    f = wp.dot(d2, r)
    s = float(0.0)
    t = float(0.0)
    tiny = 1.0e-12
    if a <= tiny and e <= tiny:
        return wp.length(r)
    if a <= tiny:
        t = wp.clamp(f / e, 0.0, 1.0)
    else:
        c = wp.dot(d1, r)
        if e <= tiny:
            s = wp.clamp(-c / a, 0.0, 1.0)
        else:
            b = wp.dot(d1, d2)
            denominator = a * e - b * b
            if denominator > tiny:
                s = wp.clamp((b * f - c * e) / denominator, 0.0, 1.0)
            t = (b * s + f) / e
            if t < 0.0:
                t = 0.0
                s = wp.clamp(-c / a, 0.0, 1.0)
            elif t > 1.0:
                t = 1.0
                s = wp.clamp((b - c) / a, 0.0, 1.0)
    return wp.length(p0 + d1 * s - (q0 + d2 * t))


@wp.func
def leg_segment_end(body_q: wp.array(dtype=wp.transform), leg_bodies: wp.array3d(dtype=wp.int32), world: int, robot: int,
                    segment: int, foot_offset: wp.vec3) -> wp.vec3:
    """The far end of leg segment ``segment`` (0-3 thighs, 4-7 calves): the calf's frame, or the foot."""
    if segment < 4:
        return wp.transform_get_translation(body_q[leg_bodies[world, robot, segment + 4]])
    return wp.transform_point(body_q[leg_bodies[world, robot, segment]], foot_offset)


# ----------------------------------------------------------------------------------------------------
# kernels
# ----------------------------------------------------------------------------------------------------


@wp.kernel
def compute_robot_gaps_kernel(
    body_q: wp.array(dtype=wp.transform),
    leg_bodies: wp.array3d(dtype=wp.int32),
    robot_lost: wp.array2d(dtype=wp.int32),
    foot_offset: wp.vec3,
    robot_gap: wp.array2d(dtype=float),
):
    world, robot = wp.tid()
    gap = float(NO_OTHER_ROBOT_GAP)
    for other in range(leg_bodies.shape[1]):
        # A lost robot (robot_loss_time) stands where it let go: no neighbour the team must keep clear of, as its
        # contacts are no robot failure.
        if other == robot or robot_lost[world, other] != 0 or robot_lost[world, robot] != 0:
            continue
        for i in range(LEG_SEGMENT_POINTS):
            a0 = wp.transform_get_translation(body_q[leg_bodies[world, robot, i]])
            a1 = leg_segment_end(body_q, leg_bodies, world, robot, i, foot_offset)
            for j in range(LEG_SEGMENT_POINTS):
                b0 = wp.transform_get_translation(body_q[leg_bodies[world, other, j]])
                b1 = leg_segment_end(body_q, leg_bodies, world, other, j, foot_offset)
                gap = wp.min(gap, segment_distance(a0, a1, b0, b1))
    robot_gap[world, robot] = gap



@wp.kernel
def compute_reward_terms_kernel(
    pad_poses: wp.array2d(dtype=wp.transform),
    base_poses: wp.array2d(dtype=wp.transform),
    payload_poses: wp.array(dtype=wp.transform),
    target_payload_poses: wp.array(dtype=wp.transform),
    payload_T_contact_frame: wp.array2d(dtype=wp.transform),
    contact_frame_T_base: wp.array2d(dtype=wp.transform),
    in_contact: wp.array2d(dtype=wp.int32),
    contact_established: wp.array2d(dtype=wp.int32),
    pad_normal_force: wp.array2d(dtype=float),
    pad_hold_force: wp.array(dtype=float),
    robot_gap: wp.array2d(dtype=float),
    joint_torques: wp.array3d(dtype=float),
    joint_velocities: wp.array3d(dtype=float),
    previous_joint_velocities: wp.array3d(dtype=float),
    actions: wp.array3d(dtype=float),
    previous_actions: wp.array3d(dtype=float),
    payload_velocities: wp.array(dtype=wp.spatial_vector),
    previous_payload_velocities: wp.array(dtype=wp.spatial_vector),
    active_commands: wp.array(dtype=wp.vec4),
    episode_time: wp.array(dtype=float),
    term_weights: wp.array(dtype=float),
    term_windows: wp.array(dtype=wp.vec2),
    contact_point_count: int,
    contact_point_spacing: float,
    base_cube_edge: float,
    height_sigma: float,
    linear_velocity_sigma: float,
    yaw_rate_sigma: float,
    contact_region_radius: float,
    pad_force_target: float,
    pad_force_excess_margin: float,
    robot_clearance_distance: float,
    control_dt: float,
    terms: wp.array3d(dtype=float),
    total: wp.array2d(dtype=float),
):
    world, robot = wp.tid()
    t = episode_time[world]
    payload = payload_poses[world]
    pad = pad_poses[world, robot]
    base = base_poses[world, robot]
    contact_frame = wp.transform_multiply(payload, payload_T_contact_frame[world, robot])
    base_target = base_target_pose(
        target_payload_poses[world], payload_T_contact_frame[world, robot], contact_frame_T_base[world, robot]
    )
    touching = in_contact[world, robot] != 0

    # Contact and base alignment: constellations (const+) or separate errors (const−); the weight table
    # zeroes whichever set the config does not use.
    contact_constellation = -contact_constellation_distance(pad, contact_frame, contact_point_count, contact_point_spacing)
    base_constellation = -base_constellation_distance(base, base_target, base_cube_edge)
    pad_offset = wp.transform_get_translation(pad) - wp.transform_get_translation(contact_frame)
    pad_normal = wp.quat_rotate(wp.transform_get_rotation(pad), wp.vec3(1.0, 0.0, 0.0))
    frame_normal = wp.quat_rotate(wp.transform_get_rotation(contact_frame), wp.vec3(1.0, 0.0, 0.0))
    base_offset = wp.transform_get_translation(base) - wp.transform_get_translation(base_target)
    base_angle = rotation_angle(
        wp.quat_inverse(wp.transform_get_rotation(base)) * wp.transform_get_rotation(base_target)
    )

    # Payload tracking against the active command, in the payload heading frame.
    command = active_commands[world]
    payload_rotation = wp.transform_get_rotation(payload)
    velocity = payload_velocities[world]
    linear = wp.spatial_top(velocity)
    angular = wp.spatial_bottom(velocity)
    linear_heading = rotate_planar(-yaw_of_quat(payload_rotation), linear)
    # Height against the target payload height, which rises toward the commanded h at the timeline's lift rate.
    height_error = wp.transform_get_translation(payload)[2] - wp.transform_get_translation(target_payload_poses[world])[2]
    velocity_error_x = linear_heading[0] - command[0]
    velocity_error_y = linear_heading[1] - command[1]
    yaw_rate_error = angular[2] - command[2]
    previous = previous_payload_velocities[world]
    linear_acceleration = (linear - wp.spatial_top(previous)) / control_dt
    angular_acceleration = (angular - wp.spatial_bottom(previous)) / control_dt
    gravity = projected_gravity(payload_rotation)

    # Joint and action regularization.
    joint_count = joint_torques.shape[2]
    joint_acceleration_sq = float(0.0)
    for j in range(joint_count):
        acceleration = (joint_velocities[world, robot, j] - previous_joint_velocities[world, robot, j]) / control_dt
        joint_acceleration_sq += acceleration * acceleration
    action_rate_sq = float(0.0)
    for k in range(actions.shape[2]):
        change = actions[world, robot, k] - previous_actions[world, robot, k]
        action_rate_sq += change * change

    # Contact region: the pad's offset in the contact frame's tangent plane (its y and z).
    pad_local = wp.transform_point(wp.transform_inverse(contact_frame), wp.transform_get_translation(pad))
    tangential = wp.sqrt(pad_local[1] * pad_local[1] + pad_local[2] * pad_local[2])

    raw = wp.vector(dtype=float, length=TERM_COUNT)
    raw[TERM_CONTACT_CONSTELLATION] = contact_constellation
    raw[TERM_BASE_CONSTELLATION] = base_constellation
    raw[TERM_CONTACT_POSITION] = -wp.dot(pad_offset, pad_offset)
    raw[TERM_CONTACT_ORIENTATION] = -(1.0 - wp.dot(pad_normal, frame_normal))
    raw[TERM_BASE_POSITION] = -wp.dot(base_offset, base_offset)
    raw[TERM_BASE_ORIENTATION] = -base_angle * base_angle
    raw[TERM_CONTACT] = wp.where(touching, 1.0, 0.0)
    raw[TERM_HEIGHT_TRACKING] = wp.exp(-height_error * height_error / (height_sigma * height_sigma))
    raw[TERM_LINEAR_VELOCITY_TRACKING] = wp.exp(
        -(velocity_error_x * velocity_error_x + velocity_error_y * velocity_error_y)
        / (linear_velocity_sigma * linear_velocity_sigma)
    )
    raw[TERM_YAW_RATE_TRACKING] = wp.exp(-yaw_rate_error * yaw_rate_error / (yaw_rate_sigma * yaw_rate_sigma))
    raw[TERM_JOINT_TORQUES] = -squared_sum(joint_torques, world, robot, 0, joint_count)
    raw[TERM_JOINT_VELOCITIES] = -squared_sum(joint_velocities, world, robot, 0, joint_count)
    raw[TERM_JOINT_ACCELERATIONS] = -joint_acceleration_sq
    raw[TERM_ACTION_RATE] = -action_rate_sq
    raw[TERM_LEG_MOTION] = -squared_sum(joint_velocities, world, robot, 0, LEG_JOINT_COUNT)
    raw[TERM_PAYLOAD_LEVELNESS] = -(gravity[0] * gravity[0] + gravity[1] * gravity[1])
    raw[TERM_PAYLOAD_ACCELERATION] = -(
        wp.dot(linear_acceleration, linear_acceleration) + wp.dot(angular_acceleration, angular_acceleration)
    )
    raw[TERM_OUTSIDE_CONTACT_REGION] = wp.where(touching and tangential > contact_region_radius, -1.0, 0.0)
    raw[TERM_LOST_CONTACT] = wp.where(contact_established[world, robot] != 0 and not touching, -1.0, 0.0)
    raw[TERM_PAD_FORCE] = wp.where(touching, wp.min(pad_normal_force[world, robot] / pad_force_target, 1.0), 0.0)
    excess = pad_normal_force[world, robot] / (pad_force_excess_margin * pad_hold_force[world]) - 1.0
    raw[TERM_PAD_FORCE_EXCESS] = wp.where(touching, -wp.max(excess, 0.0), 0.0)
    raw[TERM_ROBOT_CLEARANCE] = -wp.max(1.0 - robot_gap[world, robot] / robot_clearance_distance, 0.0)
    raw[TERM_TERMINATION] = 0.0  # known only after the terminations: apply_termination_penalty writes it

    weighted_sum = float(0.0)
    for k in range(TERM_COUNT):
        weight = term_weights[k]
        value = gate(raw[k], weight, term_windows[k], t)
        terms[world, robot, k] = value
        weighted_sum += weight * value
    total[world, robot] = weighted_sum


@wp.kernel
def apply_termination_penalty_kernel(
    terminated: wp.array(dtype=wp.int32),
    episode_time: wp.array(dtype=float),
    episode_length: float,
    remaining_rate: float,
    term_weights: wp.array(dtype=float),
    term_windows: wp.array(dtype=wp.vec2),
    terms: wp.array3d(dtype=float),
    total: wp.array2d(dtype=float),
):
    world, robot = wp.tid()
    weight = term_weights[TERM_TERMINATION]
    time_left = wp.max(episode_length - episode_time[world], 0.0)
    raw = wp.where(terminated[world] != 0, -(1.0 + remaining_rate * time_left), 0.0)
    value = gate(raw, weight, term_windows[TERM_TERMINATION], episode_time[world])
    terms[world, robot, TERM_TERMINATION] = value
    total[world, robot] = total[world, robot] + weight * value


@wp.kernel
def update_contact_established_kernel(
    reset_mask: wp.array(dtype=wp.int32),
    in_contact: wp.array2d(dtype=wp.int32),
    contact_established: wp.array2d(dtype=wp.int32),
):
    world, robot = wp.tid()
    was = wp.where(reset_mask[world] != 0, 0, contact_established[world, robot])
    contact_established[world, robot] = wp.where(in_contact[world, robot] != 0, 1, was)


# ----------------------------------------------------------------------------------------------------
# launch wrappers
# ----------------------------------------------------------------------------------------------------


def write_reward_term_tables(config: RewardConfig, phase: int, term_weights: wp.array, term_windows: wp.array) -> None:
    """Fills the schedule tables for ``phase`` (a host-to-device copy: call on phase changes, not per step).

    Args:
        config: reward configuration.
        phase: training phase, one of :data:`~decplm.kernels.commands.PHASES`.
        term_weights: ``(term,)`` float output, effective weight per term (0 when off).
        term_windows: ``(term,)`` vec2 output, active window ``[start, end)`` [s] of episode time.
    """
    if phase not in PHASES:
        raise ValueError(f"phase must be one of {PHASES}, got {phase}")
    term_weights.assign(config.weights_in_phase(phase))
    term_windows.assign(config.windows)


def compute_reward_terms(
    pad_poses: wp.array,
    base_poses: wp.array,
    payload_poses: wp.array,
    target_payload_poses: wp.array,
    payload_T_contact_frame: wp.array,
    contact_frame_T_base: wp.array,
    in_contact: wp.array,
    contact_established: wp.array,
    pad_normal_force: wp.array,
    pad_hold_force: wp.array,
    robot_gap: wp.array,
    joint_torques: wp.array,
    joint_velocities: wp.array,
    previous_joint_velocities: wp.array,
    actions: wp.array,
    previous_actions: wp.array,
    payload_velocities: wp.array,
    previous_payload_velocities: wp.array,
    active_commands: wp.array,
    episode_time: wp.array,
    term_weights: wp.array,
    term_windows: wp.array,
    config: RewardConfig,
    terms: wp.array,
    total: wp.array,
) -> None:
    """Every reward term per robot and their weighted sum, in one launch.

    Args:
        pad_poses: ``(world, robot)`` transform, pad frame in the world [m, unit quaternion].
        base_poses: ``(world, robot)`` transform, robot base in the world.
        payload_poses: ``(world,)`` transform, payload root in the world.
        target_payload_poses: ``(world,)`` transform, integrated target payload pose (its height is what
            ``height_tracking`` follows: :func:`~decplm.kernels.commands.integrate_target_payload_poses`).
        payload_T_contact_frame: ``(world, robot)`` transform, ``plT_cf``.
        contact_frame_T_base: ``(world, robot)`` transform, nominal ``cfT_base``.
        in_contact: ``(world, robot)`` int32, 1 while the pad touches the payload.
        contact_established: ``(world, robot)`` int32, 1 once the pad has touched it this episode.
        pad_normal_force: ``(world, robot)`` float, the pad's normal force on the payload [N].
        pad_hold_force: ``(world,)`` float, the normal force [N] each pad needs for friction alone to hold the
            payload's weight (:attr:`RewardConfig.pad_force_excess`).
        robot_gap: ``(world, robot)`` float, the least distance [m] between the robot's leg segments and another
            robot's (:func:`compute_robot_gaps`; :data:`NO_OTHER_ROBOT_GAP` when not measured).
        joint_torques: ``(world, robot, joint)`` float applied joint torques [N·m].
        joint_velocities: ``(world, robot, joint)`` float [rad/s], legs first (12) then arm (6).
        previous_joint_velocities: ``(world, robot, joint)`` float, one control step earlier [rad/s].
        actions: ``(world, robot, action)`` float high-level actions [-].
        previous_actions: ``(world, robot, action)`` float, one control step earlier [-].
        payload_velocities: ``(world,)`` spatial_vector (COM linear [m/s], angular [rad/s]), world frame.
        previous_payload_velocities: ``(world,)`` spatial_vector, one control step earlier.
        active_commands: ``(world,)`` vec4 active payload command (v_x, v_y [m/s], w_z [rad/s], h [m]).
        episode_time: ``(world,)`` float time since the episode started [s].
        term_weights: ``(term,)`` float from :func:`write_reward_term_tables`.
        term_windows: ``(term,)`` vec2 from :func:`write_reward_term_tables`.
        config: parameters of the terms (sigmas, region radius, constellation geometry, control step).
        terms: ``(world, robot, term)`` float output, unweighted gated terms in :data:`TERM_NAMES` order.
        total: ``(world, robot)`` float output, ``Σ_k weight_k · terms[..., k]``.
    """
    if terms.shape[2] != TERM_COUNT:
        raise ValueError(f"terms needs {TERM_COUNT} entries per robot, has {terms.shape[2]}")
    geometry = config.constellation
    wp.launch(
        compute_reward_terms_kernel,
        dim=total.shape,
        inputs=[
            pad_poses,
            base_poses,
            payload_poses,
            target_payload_poses,
            payload_T_contact_frame,
            contact_frame_T_base,
            in_contact,
            contact_established,
            pad_normal_force,
            pad_hold_force,
            robot_gap,
            joint_torques,
            joint_velocities,
            previous_joint_velocities,
            actions,
            previous_actions,
            payload_velocities,
            previous_payload_velocities,
            active_commands,
            episode_time,
            term_weights,
            term_windows,
            geometry.contact_point_count,
            geometry.contact_point_spacing,
            geometry.base_cube_edge,
            config.height_sigma,
            config.linear_velocity_sigma,
            config.yaw_rate_sigma,
            config.contact_region_radius,
            config.pad_force_target,
            config.pad_force_excess_margin,
            config.robot_clearance_distance,
            config.control_dt,
        ],
        outputs=[terms, total],
        device=total.device,
    )


def compute_robot_gaps(body_q: wp.array, leg_bodies: wp.array, robot_lost: wp.array, foot_offset, robot_gap: wp.array) -> None:
    """Each robot's least distance to another robot of its world, between leg segments (the ``robot_clearance`` term).

    Args:
        body_q: ``(body,)`` transform, every body's pose in the world (Newton's ``State.body_q``).
        leg_bodies: ``(world, robot, 8)`` int32 body indices, :data:`LEG_SEGMENT_POINTS` order (thighs, then calves).
        robot_lost: ``(world, robot)`` int32, 1 for a lost robot (left out: its gap and the others' to it are not
            measured).
        foot_offset: the foot sphere's centre in the calf frame [m] (:data:`~decplm.usd.robot.GO2_FOOT_OFFSET`).
        robot_gap: ``(world, robot)`` float output [m], :data:`NO_OTHER_ROBOT_GAP` for a robot alone in its world
            (or lost, or whose others are all lost).
    """
    if leg_bodies.shape[2] != LEG_SEGMENT_POINTS:
        raise ValueError(f"leg_bodies needs {LEG_SEGMENT_POINTS} bodies per robot (4 thighs, 4 calves), has {leg_bodies.shape[2]}")
    wp.launch(compute_robot_gaps_kernel, dim=robot_gap.shape, inputs=[body_q, leg_bodies, robot_lost, wp.vec3(*foot_offset)],
              outputs=[robot_gap], device=robot_gap.device)


def apply_termination_penalty(
    terminated: wp.array,
    episode_time: wp.array,
    episode_length: float,
    remaining_rate: float,
    term_weights: wp.array,
    term_windows: wp.array,
    terms: wp.array,
    total: wp.array,
) -> None:
    """Writes the ``termination`` term (``−(1 + remaining_rate · T_left)`` where a world's episode ended by a drop
    or a fall) and adds its weighted value to ``total``; call after :func:`compute_reward_terms` and the
    terminations.

    Args:
        terminated: ``(world,)`` int32, 1 where the episode ended by a drop or a fall (time-outs excluded).
        episode_time: ``(world,)`` float [s], the time the episode has run, this step included.
        episode_length: [s] the phase's episode length; ``T_left = max(episode_length − episode_time, 0)``.
        remaining_rate: [1/s] :attr:`RewardConfig.termination_remaining_rate`.
        term_weights, term_windows: the tables of :func:`write_reward_term_tables`.
        terms: ``(world, robot, term)`` float, updated in place at the ``termination`` index.
        total: ``(world, robot)`` float, updated in place.
    """
    wp.launch(
        apply_termination_penalty_kernel,
        dim=total.shape,
        inputs=[terminated, episode_time, float(episode_length), float(remaining_rate), term_weights, term_windows],
        outputs=[terms, total],
        device=total.device,
    )


def update_contact_established(reset_mask: wp.array, in_contact: wp.array, contact_established: wp.array) -> None:
    """Latches "this pad has touched the payload this episode", cleared where a world resets.

    Args:
        reset_mask: ``(world,)`` int32, 1 where a world starts a new episode.
        in_contact: ``(world, robot)`` int32, 1 while the pad touches the payload.
        contact_established: ``(world, robot)`` int32, updated in place.
    """
    wp.launch(
        update_contact_established_kernel,
        dim=contact_established.shape,
        inputs=[reset_mask, in_contact],
        outputs=[contact_established],
        device=contact_established.device,
    )
