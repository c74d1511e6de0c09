"""The multi-robot pinch-lift-move environment: ``world_count`` worlds × N robots around one payload each.

One control step (50 Hz) is a list of stages, each a short method of :class:`PLMEnv` over its grouped state
(:data:`decplm.sim.plm_state.STATE_GROUPS`), all on the device with buffers made once (no host sync, capturable):

1. ``_act``: high-level actions (+ action noise) → arm joint targets (offsets around each robot's arm reference
   pose) and a base velocity command; the low-level controller turns the base command into 12 leg targets; a robot
   lost mid-carry (``robot_loss_time``) gets no arm effort and a zero base command;
2. ``_simulate``: four physics substeps at 200 Hz (joint PD inside MuJoCo-Warp), with constant disturbance wrenches;
3. ``_sense``: contact sensing (pad ↔ payload forces), clocks, state gathers, commands, target payload pose;
4. ``_reward``: reward terms; ``_terminate``: terminations, the termination penalty and the instability detector;
5. ``_reset``: the last observation of worlds that end, then per-world resets of ended (or unstable) worlds;
6. ``_observe``: observations of the new state (with noise).

Model properties that MuJoCo-Warp must re-derive constants for (payload mass, friction) are randomized per
world by :meth:`PLMEnv.randomize_model`, outside the step (between rollouts), not inside the captured graph.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import warp as wp

from decplm.errors import DecplmError
from decplm.kernels import (
    actuation,
    arm_ik,
    commands,
    observations,
    randomization,
    resets,
    rewards,
    robot_loss,
    state,
    terminations,
)
from decplm.kernels.action_layout import ACTION_SIZE, ARM_ACTIONS, BASE_ACTIONS  # noqa: F401 (the env's action layout)
from decplm.kernels.commands import CommandSampling, CommandTimeline
from decplm.kernels.observations import ObservationConfig, ObservationNoiseConfig
from decplm.kernels.randomization import RandomizationConfig
from decplm.kernels.rewards import TERM_COUNT, TERM_NAMES, RewardConfig
from decplm.kernels.solver_statistics import count_solver_iterations, solver_iteration_summary
from decplm.kernels.terminations import TerminationConfig
from decplm.sim.grouped_state import GroupedState
from decplm.sim.module_preload import preload_step_modules
from decplm.sim.plm_state import (
    STATE_GROUPS,
    ActuationState,
    ArmReferenceState,
    EpisodeState,
    RandomizedState,
    RewardState,
    SensedContacts,
    TaskState,
    TeamState,
)
from decplm.sim.saved_state import (
    array_layouts,
    assign_arrays,
    carried_arrays,
    check_state,
    host_copies,
    model_sizes,
    refuse,
)
from decplm.sim.scene import LoadedScene, SolverConfig, control_substeps, load_scene
from decplm.usd.contacts import balanced_squeeze_shares, friction_hold_force
from decplm.usd.robot import GO2_FOOT_OFFSET, LEG_NAMES, PAD_OFFSET, leg_points_in_base, nominal_leg_angles

# Nothing differentiates through these kernels: no adjoint code to generate and compile (a cold start compiles
# every module of the step).
wp.set_module_options({"enable_backward": False})

MOVING_LINKS = 19
"""Links of a robot that move (base, 12 leg links, 6 arm links; the arm base is welded to the trunk)."""
PHASE_EPISODE_LENGTH = {1: 7.0, 2: 14.0, 3: 14.0}


@dataclass(frozen=True)
class PLMEnvConfig:
    """Everything that shapes the pinch-lift-move environment."""

    world_count: int = 2
    """Parallel worlds."""
    device: str | None = None
    """Warp device (``cpu``, ``cuda:0``); default: the GPU when present."""
    seed: int = 0
    """Seed of every random stream (noise, commands, resets, randomization)."""
    phase: int = 3
    """Curriculum phase: 1 pinch, 2 pinch + lift, 3 pinch + lift + move."""
    rewards: RewardConfig = field(default_factory=RewardConfig)
    """Reward terms, weights, windows, phases; ``use_constellation`` picks const+ / const−."""
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    """cf+ (default) or cf_init, and the contact-frame update rate."""
    noise: ObservationNoiseConfig = field(default_factory=ObservationNoiseConfig)
    """Per-channel observation noise."""
    observation_noise: bool = True
    """Add observation noise to the actor's inputs."""
    critic_payload_state: bool = True
    """Append the payload's state (its pose in the target payload pose's frame, its linear and angular velocity:
    13 numbers, :data:`decplm.kernels.observations.PRIVILEGED_FIELDS`) to every critic observation, after the
    robots' inputs. ``False`` is the paper's critic, which "observes both local inputs available to the actor and the
    local inputs of all other robots" (its Sec. V, Training Approach) and nothing else. It changes the critic group's size, so a checkpoint
    resumes or warm-starts only under the value it was trained with; the actor is the same either way."""
    timeline: CommandTimeline = field(default_factory=CommandTimeline)
    """When height and move commands become active."""
    sampling: CommandSampling = field(default_factory=CommandSampling)
    """Command ranges for phases 2 and 3."""
    terminations: TerminationConfig = field(default_factory=TerminationConfig)
    """Drop and fall thresholds (the episode length is the phase's)."""
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    """Domain randomization ranges."""
    randomize: bool = True
    """Apply domain randomization (disturbance wrenches, start offsets, action noise, model properties)."""
    arm_action_scale: float = 0.5
    """Arm joint offset per unit action [rad]."""
    arm_lift_reference: float = 0.0
    """Lift reference [m]; 0 (the default, the paper's setting) turns it off. When positive, the arm pose the
    actions are offsets from follows the command: from the contact pose at the target payload height's rest to an
    arm pose that puts the pad this many metres straight higher (inverse kinematics per contact set, on the host
    when the environment is built: :func:`decplm.usd.scene.plan_arm_lift`), in proportion to the target height
    (the ramp of :attr:`CommandTimeline.lift_rate`), up to ``LIFT_REFERENCE_MAX_FRACTION`` times it. The zero action
    then raises both pads with the command. Why: a straight 10-20 cm lift needs the arm's joints to move 0.3-0.9 rad
    from the contact pose, one to two action units against a policy noise of 0.1, a move that phase-2 training
    without a reference does not find; the reference uses only what each robot observes (its command and
    ``t_sync``), so execution stays decentralized. On its own it does not make the lift learnable: over 415 phase-2
    iterations of 32 worlds the pads rise but slide off
    (evidence: git show 54c4be5:docs/results/plm_phase2_cpu_probe.md)."""
    arm_squeeze_reference: float = 0.0
    """Squeeze reference [m]; 0 (the default, the paper's setting) turns it off. When positive, the arm pose the
    actions are offsets from pushes the pad this many metres past its contact pose along the pad's normal (into the
    payload), ramped in linearly over the :attr:`arm_squeeze_ramp` seconds that end at the lift start
    (:attr:`CommandTimeline.lift_start_time`) and held after; with :attr:`arm_lift_reference` the lifted pose keeps
    the squeeze. The zero action's pad goal then moves as the scripted controller's does (:mod:`decplm.sim.scripted`,
    3 cm past the surface) before it rises. Why: a lift needs the pads to press the payload hard enough that friction
    carries its weight while the arm pose changes, and with the lift reference alone a phase-1 pinch's pads rise but
    slide off. Like the lift reference it uses only each robot's own ``t_sync``. It is a static pose in the base
    frame, so it squeezes less where the base stands off its nominal pose: with zero actions on a 2 kg box,
    randomization on, 8 worlds, 3 cm presses 13 N per pad at the lift start and 6 cm 26 N; the scripted controller,
    which re-solves its IK from the base it sees, presses 43-88 N at 3 cm. The policy's offsets are left to close
    that gap (evidence: git show 54c4be5:docs/results/plm_phase2_cpu_probe.md)."""
    arm_squeeze_ramp: float = 1.0
    """Seconds [s] over which the squeeze reference ramps in, ending at the lift start."""
    arm_reference_ik: bool = False
    """Replace the arm pose the actions offset by an inverse-kinematics solution toward the contact frame the robot is
    shown (``bT_cf``, as the cf+/cf_init schedule holds it, before its observation noise), pushed in by the ramped
    :attr:`arm_squeeze_reference` and raised with the target payload height: the scripted controller's goal
    (:mod:`decplm.sim.scripted`), solved on the device inside the step by :mod:`decplm.kernels.arm_ik`
    (``ARM_IK_ITERATIONS`` Gauss-Newton steps a control step, warm-started). Until the squeeze starts the goal follows
    the shown frame, at the height it was shown at the first step; from then on it holds that frame fixed in the base
    frame. Where the frame is refreshed every step (``cf+``) more acts on top. The base command gets
    :attr:`arm_reference_base_hold_gain` times how far the shown frame has moved off the held one along its normal (v_x, v_y: the
    pad's push drives the base back, and the base walks back in), ``arm_ik.BASE_YAW_GAIN`` times how far the frame's
    normal has turned (w_z: the push off the base's axis turns the base), and the velocity that the payload's command
    asks of a base held to the shown frame (:attr:`arm_reference_feedforward`, off), all added to the actions'. The goal
    rises by ``arm_ik.HEIGHT_GAIN`` times the payload's shortfall against the target (the arm's sag under the load).
    The zero action then reaches, squeezes, lifts and holds from what each robot is shown and its command, so
    execution stays decentralized. Off by default (the paper's setting); it replaces the static squeeze and lift
    references (:attr:`arm_lift_reference` is then unused). With zero actions (6 cm squeeze, 32 worlds with
    randomization and phase 2's U(0.1, 2) kg payloads, 30 s, the training bank, on the CPU; an episode that ends
    before a check fails it): contact at 4 s 1.00, lift within 3 cm at 6 s 0.76 (0.57 without the heading hold and
    with the base hold following the frame along the payload's face too; 0.05 for a goal that follows the shown
    frame, which chases the retreating base to the shoulder's limit until the wrist's rolls let the pinch
    slide). ``tests/test_arm_ik.py`` holds the lift to at least 8 cm in every world."""
    arm_reference_base_hold_gain: float = arm_ik.BASE_HOLD_GAIN
    """The IK reference's base hold [1/s] (:data:`decplm.kernels.arm_ik.BASE_HOLD_GAIN`, whose value is the default):
    the base command per metre the shown frame has drifted along its normal. 0 turns it off, for a low level that
    leans into the pinch's load by itself (one fine-tuned under
    :class:`~decplm.kernels.locomotion_disturbances.PinchLoadConfig`): the hold's steady command makes such a low
    level step, and each step opens the pinch (evidence: git show 54c4be5:docs/results/loco_pinch_load.md)."""
    arm_reference_feedforward: float = arm_ik.BASE_FEEDFORWARD
    """Share [-] of the carry's base velocity the IK reference adds to the base command
    (:data:`decplm.kernels.arm_ik.BASE_FEEDFORWARD`, whose value, off, is the default)."""
    arm_reference_tangential_hold_gain: float = arm_ik.BASE_HOLD_TANGENTIAL_GAIN
    """The IK reference's base hold along the payload's face [1/s]: the base command per metre the shown frame has
    drifted across its normal (:data:`decplm.kernels.arm_ik.BASE_HOLD_TANGENTIAL_GAIN`, whose value, off, is the
    default). With the base hold off, nothing else keeps a base where it stood on its frame: on the pinch-load low
    level, 10 robots' bases slid 10-49 cm along the box's faces and ran into their neighbours
    (``docs/results/sweep_reference_carry_cpu/``)."""
    arm_reference_grip_gain: float = 0.0
    """The IK reference's grip loop [m/(N s)]; 0 (the default, as the shipped team trained) turns it off. From the lift
    start, each robot pushes its pad goal deeper while its pad presses the payload less than its load asks, and backs
    it off while it presses more: ``max(`` :attr:`arm_reference_grip_floor` ``,`` :attr:`arm_reference_grip_margin`
    ``× the pad's tangential force)``, the goal moving this many metres a second per newton short
    (:func:`decplm.kernels.arm_ik.grip_depth`). A fixed squeeze presses about the same whatever the payload weighs
    and however many robots share it (40-65 N a pad from 2 to 7 robots and 2 to 20 kg in the shipped team's
    sweep, ``docs/results/high_level/``): too little to lift 10 kg with 2 or 3 robots, 8-11 times what friction
    needs on the 2 kg box with 4-7. Each robot senses only its own pad, as a wrist force sensor or the arm's joint
    torques would, so execution stays decentralized. Needs :attr:`arm_reference_ik`."""
    arm_reference_grip_margin: float = arm_ik.GRIP_MARGIN
    """The grip loop's normal force per newton of the pad's tangential load [-] (:data:`decplm.kernels.arm_ik.GRIP_MARGIN`)."""
    arm_reference_grip_floor: float = arm_ik.GRIP_FLOOR
    """The grip loop's least normal force [N] (:data:`decplm.kernels.arm_ik.GRIP_FLOOR`)."""
    base_command_limits: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """Limits of the base command sent to the low-level policy (|v_x|, |v_y| [m/s], |w_z| [rad/s])."""
    contact_force_threshold: float = 1.0
    """Pad normal force [N] above which a pad counts as touching the payload."""
    substeps: int | None = None
    """Physics substeps per control step; None (the default): the control step (``1 / observation.control_rate``,
    0.02 s) over :attr:`SolverConfig.physics_dt`, 4 at the default 200 Hz. Always even (the captured step swaps
    Newton's two states once a substep and must end on the one it started from), and ``substeps × physics_dt`` is the
    control step: a physics step that does not divide it so is refused, since it would change the policies' 50 Hz."""
    solver: SolverConfig = field(default_factory=SolverConfig)
    """MuJoCo-Warp settings (see its docstrings for the pinch choices)."""
    capture_graph: bool = True
    """Capture the step as a graph after one warm-up step (CUDA, and the CPU in Warp >= 1.19)."""
    stagger_episodes: bool = False
    """At :meth:`PLMEnv.reset` (every world at once: the start of a run, a resume, a phase switch) cut each world's
    first episode short at its own time, uniform in (one control step, the episode length], so the worlds do not stay
    in lockstep: without it every world reaches, squeezes and lifts in the same iterations for many episodes
    (rsl_rl's ``init_at_random_ep_len`` does the same by starting the clock at random, which this task's timeline
    does not allow). The cut ends as a time-out (``truncated``, bootstrapped), and its episode is left out of the
    episode statistics (``episode_counted``). Training turns it on; evaluation leaves it off."""
    detect_robot_collisions: bool = False
    """Sense contacts between different robots of a world (``robot_collision``); costs a second contact sensor
    of (robots × 19 bodies)² entries per world, so evaluation turns it on and training leaves it off."""
    robot_collision_threshold: float = 1.0
    """Contact force [N] between two robots' bodies above which they count as colliding."""
    measure_robot_gaps: bool = False
    """Measure each robot's least distance to another robot's leg segments every step (``reward_state.robot_gap``)
    even while the ``robot_clearance`` term, which needs it, is off: evaluation turns it on to report how close
    teams come (eight segments against eight per pair of robots, a small kernel)."""
    simulate_physics: bool = True
    """Run the solver; ``False`` only for benchmarks that time everything else in the step."""
    robot_loss_time: float | None = None
    """Episode time [s] at which one robot of each world, drawn per episode (seeded), is lost (:mod:`decplm.kernels.robot_loss`):
    from that control step on its arm exerts no effort and its base is commanded to stand, until the episode ends; its
    fall ends nothing and is no robot failure, and no other robot is told. None (the default): no robot is lost."""
    solver_statistics: bool = False
    """Count the solver's iterations at every substep, on the device (:meth:`PLMEnv.solver_iterations`): each
    world's, and the worst world's, which is what a batched GPU solve waits for. Off: the step launches nothing for
    it (the benchmarks turn it on)."""
    preload_modules: bool | None = None
    """Before the first reset, compile every Warp module the step launches on several threads at once
    (:func:`decplm.sim.module_preload.preload_step_modules`) instead of one by one at its first launch; None: on
    CUDA, where a fresh kernel cache otherwise compiles for minutes before the first step."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "substeps", control_substeps(self.solver.physics_dt, 1.0 / self.observation.control_rate, self.substeps))
        if self.phase not in PHASE_EPISODE_LENGTH:
            raise DecplmError(f"phase must be 1, 2 or 3, got {self.phase}")
        if self.world_count < 1:
            raise DecplmError(f"world_count must be at least 1, got {self.world_count}")
        if not 0.0 <= self.arm_lift_reference <= 0.5:
            raise DecplmError(f"arm_lift_reference must be 0 (off) or a lift up to 0.5 m, got {self.arm_lift_reference}")
        if not 0.0 <= self.arm_squeeze_reference <= SQUEEZE_REFERENCE_MAX:
            raise DecplmError(
                f"arm_squeeze_reference must be 0 (off) or a squeeze up to {SQUEEZE_REFERENCE_MAX} m, got {self.arm_squeeze_reference}"
            )
        for name in ("arm_reference_base_hold_gain", "arm_reference_feedforward", "arm_reference_tangential_hold_gain",
                     "arm_reference_grip_gain", "arm_reference_grip_margin", "arm_reference_grip_floor"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0.0):
                raise DecplmError(f"{name} must be a finite number >= 0, got {getattr(self, name)}")
        if self.arm_reference_grip_gain > 0 and not self.arm_reference_ik:
            raise DecplmError("arm_reference_grip_gain needs the IK arm reference (arm_reference_ik)")
        if self.robot_loss_time is not None and not (math.isfinite(self.robot_loss_time) and 0.0 <= self.robot_loss_time < self.episode_length):
            raise DecplmError(
                f"robot_loss_time must be a time in the {self.episode_length:g} s episode (0 <= t < {self.episode_length:g} s), got {self.robot_loss_time}"
            )
        if not 0.0 < self.arm_squeeze_ramp <= self.timeline.lift_start_time:
            raise DecplmError(
                f"arm_squeeze_ramp must be positive and at most the lift start ({self.timeline.lift_start_time} s), got {self.arm_squeeze_ramp}"
            )

    @property
    def control_dt(self) -> float:
        return self.solver.physics_dt * self.substeps

    @property
    def episode_length(self) -> float:
        return PHASE_EPISODE_LENGTH[self.phase]


LIFT_REFERENCE_MAX_FRACTION = 1.5
"""How far past its planned pose the lift reference may extrapolate (a 0.3 m command on a 0.2 m reference)."""
ARM_IK_ITERATIONS = 8
"""Gauss-Newton steps of the IK reference per control step (warm-started from the last step's solution)."""
SQUEEZE_REFERENCE_MAX = 0.1
"""Largest squeeze reference [m] accepted: past a few centimetres the pads only push the payload away."""
ARM_REFERENCE_FIELDS = (
    "arm_lift_reference", "arm_squeeze_reference", "arm_squeeze_ramp", "arm_reference_ik", "arm_reference_base_hold_gain",
    "arm_reference_feedforward", "arm_reference_tangential_hold_gain", "arm_reference_grip_gain", "arm_reference_grip_margin",
    "arm_reference_grip_floor",
)
"""The :class:`PLMEnvConfig` fields that change what a high-level action means: a policy must be evaluated, exported
and deployed with the values it was trained with (:func:`decplm.sim.policy_sources.evaluation_context` reads them
back)."""


def arm_reference_settings(overrides: dict) -> dict:
    """``{field: value}`` for every :data:`ARM_REFERENCE_FIELDS` entry, of the field's type (float, or bool for
    ``arm_reference_ik``): its value in ``overrides`` (a run's env overrides, an ONNX sidecar), else
    :class:`PLMEnvConfig`'s default."""
    defaults = PLMEnvConfig.__dataclass_fields__
    return {name: type(defaults[name].default)(overrides.get(name, defaults[name].default)) for name in ARM_REFERENCE_FIELDS}


STATE_FORMAT = 1
"""Layout version of :meth:`PLMEnv.state_dict` (:meth:`PLMEnv.load_state_dict` reads this one only)."""
UNSAVED_BUFFERS = frozenset({
    # The step's input (the caller writes the actions before each step) and what every step writes before anything
    # reads it: the last step's outputs.
    "actions", "noisy_actions", "joint_targets", "previous_payload_velocities", "previous_joint_velocities", "joint_torques",
    "pad_normal_force", "in_contact", "reward_terms", "reward", "payload_dropped", "robot_fallen", "unstable", "terminated",
    "truncated", "episode_counted", "solver_reset_mask",
    # What PLMEnv.load_state_dict derives again: the team's state (gathered from Newton's), the contact-frame commands
    # (observed), the phase's reward tables (set_phase) and the friction-hold force (from the model).
    "base_poses", "base_velocities", "pad_poses", "payload_poses", "payload_velocities", "joint_positions",
    "joint_velocities", "contact_frame_commands", "term_weights", "term_windows", "pad_hold_force",
})
"""Buffers of the grouped state (:data:`~decplm.sim.plm_state.STATE_GROUPS`) that :meth:`PLMEnv.state_dict` leaves out."""
CURRICULUM_OBSERVATION_FIELDS = ("contact_frame_update_rate", "cf_init", "cf_init_world_share")
"""The :class:`ObservationConfig` fields the training curriculum changes between steps (:meth:`PLMEnv.set_observation`)."""


@dataclass(frozen=True)
class ContactSetBank:
    """Contact sets a world may start an episode with, and each robot's arm poses for them.

    Shapes: ``(set, robot, 4, 4)`` for the transforms, ``(set, robot, 6)`` for the arm poses.
    """

    pl_T_cf: np.ndarray
    cf_T_base: np.ndarray
    arm_contact_pose: np.ndarray
    arm_ready_pose: np.ndarray

    @classmethod
    def from_scene(cls, scene: LoadedScene) -> ContactSetBank:
        d = scene.description
        return cls(d.pl_T_cf[None], d.cf_T_base[None], d.arm_contact_pose[None], d.arm_ready_pose[None])


class LowLevelController(Protocol):
    """Turns base velocity commands into leg joint targets, on the device, inside the step.

    A controller that carries arrays from one step to the next (its last actions, an observation history) also has
    ``state_buffers() -> dict[str, wp.array]`` naming them: :meth:`PLMEnv.state_dict` saves them and
    :meth:`PLMEnv.load_state_dict` restores them in place."""

    def compute(self, env: PLMEnv) -> None:
        """Write ``env.actuation.leg_targets`` ``(world, robot, 12)`` from ``env.actuation.base_commands`` and
        ``env.team`` (the gathered robot state)."""
        ...


class StandInLocomotion:
    """Holds the nominal stance whatever the base command: the interface of the low-level policy without it."""

    def compute(self, env: PLMEnv) -> None:
        return None  # env.actuation.leg_targets was filled with the nominal stance once


def _transforms(matrices: np.ndarray) -> np.ndarray:
    """(..., 4, 4) matrices → (..., 7) (p, quaternion xyzw) for wp.transform arrays."""
    from scipy.spatial.transform import Rotation

    flat = matrices.reshape(-1, 4, 4)
    quat = Rotation.from_matrix(flat[:, :3, :3]).as_quat()
    return np.concatenate([flat[:, :3, 3], quat], axis=1).reshape(*matrices.shape[:-2], 7).astype(np.float32)


def robot_pair_tables(
    robot_bodies: np.ndarray, sensing_indices, counterpart_indices, width: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The robot contact sensor's tables, from its rows and their (ragged) columns.

    Args:
        robot_bodies: ``(world, robot, link)`` body index of each robot link the sensor covers.
        sensing_indices: ``(row,)`` the body of each sensor row (each one of ``robot_bodies``).
        counterpart_indices: per row, the bodies of its columns (at most ``width``; the rest are padding).
        width: columns of the sensor's force matrix.

    Returns:
        ``other`` ``(row, width)``: 1 where the column is a body of another robot than the row's (0 for padding);
        ``row_world`` and ``row_robot`` ``(row,)``: the row's world and robot; ``column_robot`` ``(row, width)``: the
        column's robot, 0 where the column is no robot's. All int32.
    """
    bodies = np.asarray(robot_bodies, dtype=np.int64)
    world_count, robot_count = bodies.shape[:2]
    size = int(bodies.max()) + 1
    robot_of = np.full(size, -1, dtype=np.int64)
    world_of = np.full(size, -1, dtype=np.int64)
    robot_of[bodies] = np.arange(robot_count)[None, :, None]
    world_of[bodies] = np.arange(world_count)[:, None, None]
    sensing = np.asarray(sensing_indices, dtype=np.int64)
    if np.any((sensing < 0) | (sensing >= size)) or np.any(robot_of[np.clip(sensing, 0, size - 1)] < 0):
        raise DecplmError("the robot contact sensor has a row that is no robot's body")
    row_world, row_robot = world_of[sensing], robot_of[sensing]
    other = np.zeros((len(sensing), width), dtype=np.int32)
    column_robot = np.zeros((len(sensing), width), dtype=np.int32)
    # Newton gives the rows of one world the same list: each list is read once, for all its rows together.
    groups: dict[int, tuple[Any, list[int]]] = {}
    for row, columns in enumerate(counterpart_indices):
        groups.setdefault(id(columns), (columns, []))[1].append(row)
    for columns, rows in groups.values():
        columns = np.asarray(columns, dtype=np.int64).reshape(-1)
        known = (columns >= 0) & (columns < size)
        owners = np.where(known, robot_of[np.clip(columns, 0, size - 1)], -1)
        rows = np.asarray(rows)
        other[rows, : len(owners)] = (owners >= 0) & (owners != row_robot[rows][:, None])
        column_robot[rows, : len(owners)] = np.maximum(owners, 0)
    return other, row_world.astype(np.int32), row_robot.astype(np.int32), column_robot


class PLMEnv(GroupedState):
    """Pinch-lift-move on Newton + MuJoCo-Warp; implements :class:`decplm.sim.torch_bridge.WarpEnv`.

    Its buffers are grouped by what they hold (:data:`decplm.sim.plm_state.STATE_GROUPS`: ``team``,
    ``actuation``, ``arm_reference``, ``task``, ``sensed``, ``reward_state``, ``episode``, ``randomized``), and
    :meth:`step` runs the stages over them. Every buffer can also be read by its own name (``env.actions`` is
    ``env.actuation.actions``). :meth:`state_dict` and :meth:`load_state_dict` carry its episodes over to another env
    of the same config (a resumed training run's), which then steps on exactly as this one would.
    """

    state_groups = STATE_GROUPS

    def __init__(
        self,
        scene: str | Path | LoadedScene,
        config: PLMEnvConfig = PLMEnvConfig(),
        contact_sets: ContactSetBank | None = None,
        low_level: LowLevelController | None = None,
    ):
        import newton
        from newton.sensors import SensorContact

        self.config = config
        if isinstance(scene, LoadedScene):
            self.scene = scene
        else:
            device = config.device or ("cuda:0" if wp.is_cuda_available() else "cpu")
            self.scene = load_scene(scene, config.world_count, device, config.solver)
        scene = self.scene
        self.model = scene.model
        self.device = self.model.device
        self.world_count = scene.world_count
        self.agent_count = scene.robot_count
        self.robot_count = scene.robot_count
        self.action_size = ACTION_SIZE
        self.low_level = low_level or StandInLocomotion()
        W, R, dev = self.world_count, self.robot_count, self.device
        self.bank = contact_sets or ContactSetBank.from_scene(scene)
        if self.bank.pl_T_cf.shape[1] != R:
            raise DecplmError(f"contact-set bank is for {self.bank.pl_T_cf.shape[1]} robots, the scene has {R}")

        # --- Newton objects ------------------------------------------------------------------------------
        self.state_0, self.state_1 = self.model.state(), self.model.state()
        self.control = self.model.control()
        wp.copy(self.control.joint_target_q, self.model.joint_target_q)
        self.solver = scene.solver
        pad_shapes = [int(i) for i in scene.pad_shape.ravel()]
        payload_shapes = [int(i) for i in scene.payload_shapes.ravel()]
        self.payload_roll_axis = scene.payload_roll_axis()  # what the drop check lets it roll about (a log's length)
        self.contact_sensor = SensorContact(
            self.model, sensing_shapes=pad_shapes, counterpart_shapes=payload_shapes, request_contact_attributes=False
        )
        self.collision = newton.CollisionPipeline(self.model, rigid_contact_max=self.solver.get_max_contact_count(), soft_contact_max=0)
        self.contacts = self.collision.contacts()
        self.observables = self.solver.observables(kinds=self.contact_sensor.solver_observable_kinds, contacts=self.contacts)
        self.robot_bodies = self._robot_body_table()
        self.robot_sensor = None
        if config.detect_robot_collisions and scene.robot_count > 1:
            self._make_robot_collision_sensor(SensorContact)

        # --- index arrays ---------------------------------------------------------------------------------
        q_index, qd_index = scene.joint_q_index, scene.joint_qd_index
        if not (np.all(np.diff(q_index, axis=2) == 1) and np.all(np.diff(qd_index, axis=2) == 1)):
            raise DecplmError("each robot's 18 joint coordinates must be contiguous in Newton's arrays")
        as_i32 = lambda a: wp.array(np.ascontiguousarray(a, dtype=np.int32), dtype=wp.int32, device=dev)
        self.base_body = as_i32(scene.base_body)
        self.pad_body = as_i32(scene.pad_body)
        self.payload_body = as_i32(scene.payload_body)
        self.joint_q_start = as_i32(q_index[:, :, 0])
        self.joint_qd_start = as_i32(qd_index[:, :, 0])
        self.root_q_start = as_i32(scene.root_q_index)
        self.payload_q_start = as_i32(scene.payload_q_index)
        # Free joints have 7 coordinates and 6 dofs; derive dof starts from Newton's own tables.
        q_start = self.model.joint_q_start.numpy()
        qd_start = self.model.joint_qd_start.numpy()
        coord_to_dof = {int(q): int(d) for q, d in zip(q_start[:-1], qd_start[:-1])}
        self.root_qd_start = as_i32(np.vectorize(coord_to_dof.get)(scene.root_q_index))
        self.payload_qd_start = as_i32(np.vectorize(coord_to_dof.get)(scene.payload_q_index))

        self._robot_dof_index = np.asarray(qd_index, dtype=np.int64)
        gather = lambda flat: np.stack([flat[qd_index[w]] for w in range(W)]).astype(np.float32)
        as_f32 = lambda a: wp.array(np.ascontiguousarray(a, dtype=np.float32), dtype=float, device=dev)
        lower, upper = self.model.joint_limit_lower.numpy(), self.model.joint_limit_upper.numpy()
        self.joint_lower = as_f32(gather(lower))
        self.joint_upper = as_f32(gather(upper))
        self.joint_stiffness = as_f32(gather(self.model.joint_target_ke.numpy()))
        self.joint_damping = as_f32(gather(self.model.joint_target_kd.numpy()))
        self.joint_effort = as_f32(gather(self.model.joint_effort_limit.numpy()))
        nominal = np.concatenate([nominal_leg_angles(), np.zeros(6)]).astype(np.float32)
        self.nominal_joint_positions = as_f32(nominal)
        # Feet and knees in the base frame at the nominal stance: how close two robots' starts may come.
        self.leg_points = wp.array(leg_points_in_base(self._links(), nominal.astype(float)), dtype=wp.vec3, device=dev)
        self.nominal_legs = as_f32(nominal[:12])
        # Thighs then calves of every robot: the leg segments the robot_clearance term measures between robots.
        self.leg_bodies = as_i32(self._leg_body_table())
        self.measures_robot_gaps = (config.rewards.uses_robot_gaps() or config.measure_robot_gaps) and self.robot_count > 1

        # --- contact-set bank on the device -------------------------------------------------------------
        self.bank_pl_T_cf = wp.array(_transforms(self.bank.pl_T_cf), dtype=wp.transform, device=dev)
        self.bank_cf_T_base = wp.array(_transforms(self.bank.cf_T_base), dtype=wp.transform, device=dev)
        self.bank_arm_contact = as_f32(self.bank.arm_contact_pose)
        self.bank_arm_ready = as_f32(self.bank.arm_ready_pose)
        # Each robot's share of the squeeze, so the squeezes balance in the plane (an unopposed pad pushes at the floor).
        sets = self.bank.pl_T_cf.shape[0]
        self._squeeze_shares = (np.stack([balanced_squeeze_shares(self.bank.pl_T_cf[k, :, :3, 0]) for k in range(sets)])
                                if config.arm_squeeze_reference > 0 else np.ones(self.bank.pl_T_cf.shape[:2]))
        self.bank_squeeze_share = as_f32(self._squeeze_shares)
        static = not config.arm_reference_ik  # the IK reference replaces the static squeeze and lift poses
        squeezed = static and config.arm_squeeze_reference > 0
        self.bank_arm_squeeze = as_f32(self._reference_poses(0.0)) if squeezed else self.bank_arm_contact
        lifted = static and config.arm_lift_reference > 0
        self.bank_arm_lift = as_f32(self._reference_poses(config.arm_lift_reference)) if lifted else self.bank_arm_squeeze
        if config.arm_reference_ik:
            from decplm.usd.robot import PAD_OFFSET as pad_offset

            mount, origins, axes = arm_ik.arm_chain(self._links())
            self.arm_ik_chain = (wp.vec3(*mount), wp.array(origins, dtype=wp.vec3, device=dev), wp.array(axes, dtype=int, device=dev))
            self.arm_ik_pad_offset = float(pad_offset)
        rest = scene.description.payload_rest_height
        self.payload_rest_pose = wp.transform(wp.vec3(0.0, 0.0, rest), wp.quat_identity())
        self.payload_rest_height = as_f32(np.full(W, rest))

        # --- buffers (made once), grouped by the stages that write them ---------------------------------------
        z = lambda shape, dtype=float: wp.zeros(shape, dtype=dtype, device=dev)
        self.team = TeamState(
            base_poses=z((W, R), wp.transform), base_velocities=z((W, R), wp.spatial_vector), pad_poses=z((W, R), wp.transform),
            payload_poses=z(W, wp.transform), payload_velocities=z(W, wp.spatial_vector), previous_payload_velocities=z(W, wp.spatial_vector),
            joint_positions=z((W, R, 18)), joint_velocities=z((W, R, 18)), previous_joint_velocities=z((W, R, 18)), joint_torques=z((W, R, 18)),
        )
        self.actuation = ActuationState(
            actions=z((W, R, ACTION_SIZE)), noisy_actions=z((W, R, ACTION_SIZE)), action_noise=z((W, R, ACTION_SIZE)),
            previous_actions=z((W, R, ACTION_SIZE)),
            leg_targets=as_f32(np.broadcast_to(nominal[:12], (W, R, 12))), joint_targets=z((W, R, 18)), base_commands=z((W, R), wp.vec3),
            robot_lost=z((W, R), wp.int32),
        )
        self.arm_reference = ArmReferenceState(
            arm_contact_pose=z((W, R, 6)), arm_ready_pose=z((W, R, 6)), arm_squeeze_pose=z((W, R, 6)), arm_lift_pose=z((W, R, 6)),
            squeeze_share=z((W, R)), squeeze_fraction=z(W), lift_fraction=z(W), arm_ik_solution=z((W, R, 6)),
            arm_ik_hold=z((W, R), wp.transform), arm_ik_lift=z((W, R), wp.vec2), arm_ik_grip=z((W, R)), base_reference=z((W, R), wp.vec3),
        )
        self.task = TaskState(
            payload_T_contact_frame=z((W, R), wp.transform), contact_frame_T_base=z((W, R), wp.transform),
            held_contact_frames=z((W, R), wp.transform), held_world_contact_frames=z((W, R), wp.transform),
            payload_commands=z(W, wp.vec4), active_commands=z(W, wp.vec4),
            contact_frame_commands=z((W, R), wp.vec4), target_payload_poses=z(W, wp.transform),
        )
        self.sensed = SensedContacts(
            pad_forces=z((W, R), wp.vec3), pad_normal_force=z((W, R)), in_contact=z((W, R), wp.int32),
            contact_established=z((W, R), wp.int32), robot_collision=z(W, wp.int32),
        )
        self.reward_state = RewardState(
            term_weights=z(TERM_COUNT), term_windows=z(TERM_COUNT, wp.vec2), reward_terms=z((W, R, TERM_COUNT)), reward=z((W, R)),
            pad_hold_force=z(W), robot_gap=wp.full((W, R), rewards.NO_OTHER_ROBOT_GAP, dtype=float, device=dev),
        )
        self.episode = EpisodeState(
            episode_time=z(W), episode_step=z(W, wp.int32), step_counter=z(1, wp.int32), payload_dropped=z(W, wp.int32),
            robot_fallen=z((W, R), wp.int32), unstable=z(W, wp.int32), unstable_count=z(1, wp.int32), terminated=z(W, wp.int32),
            truncated=z(W, wp.int32), stagger_limit=z(W), episode_counted=z(W, wp.int32), solver_limit_steps=z(W),
            reset_mask=z(W, wp.int32), forced_reset=z(W, wp.int32), solver_reset_mask=z(W + 1, wp.bool),
            lost_robot=wp.full(W, robot_loss.NO_LOSS, dtype=wp.int32, device=dev),
            robot_loss_time=wp.full(W, float(robot_loss.NO_LOSS), dtype=float, device=dev),
        )
        self.randomized = RandomizedState(
            rand_payload_mass=z(W), rand_friction=z(W), payload_force=z(W, wp.vec3), payload_torque=z(W, wp.vec3),
            link_mass_scale=z((W, R, MOVING_LINKS)), base_com=z((W, R), wp.vec3), pd_gain_scale=z((W, R), wp.vec2),
            base_force=z((W, R), wp.vec3), base_torque=z((W, R), wp.vec3), initial_pose_offset=z((W, R), wp.vec3),
        )
        self.reward_term_names = TERM_NAMES
        self.world_origin = z(W, wp.vec3)
        actor_size = observations.ACTOR_OBSERVATION_SIZE
        critic_size = observations.critic_observation_size(R, config.critic_payload_state)
        self.clean_actor_observations = z((W, R, actor_size))
        self.observations = {"policy": z((W, R, actor_size)), "critic": z((W, R, critic_size))}
        self.final_observations = {"policy": z((W, R, actor_size)), "critic": z((W, R, critic_size))}
        self.episode_stats = {"payload_dropped": z(W), "robot_fallen": z(W), "unstable": z(W), "solver_iteration_limit": z(W)}
        self.observation_fields = {
            "policy": tuple((f.name, f.size) for f in observations.actor_observation_layout()),
            "critic": tuple((f.name, f.size) for f in observations.critic_observation_layout(R, config.critic_payload_state)),
        }
        self.channel_std = as_f32(config.noise.channel_std() if config.observation_noise else np.zeros(actor_size))
        self.body_world = self.model.body_world
        self.articulation_mask = z(self.model.articulation_count, wp.bool)
        self._stagger_draws = 0
        self._model_draws: dict[str, np.ndarray] = {}
        """What the model's randomized properties were last written from (:meth:`randomize_model`, :meth:`set_payload_mass`):
        ``payload_mass`` ``(world,)`` [kg], ``pad_friction`` ``(world,)``, ``link_mass_scale`` ``(world, robot, 19)``,
        ``base_com`` ``(world, robot, 3)`` [m], ``pd_gain_scale`` ``(world, robot, 2)``; a saved state carries it, since
        worlds reset after the last write have drawn the next values already (``randomized``)."""
        self.termination_config = replace(config.terminations, episode_length=config.episode_length)
        self.arm_actuators = self._arm_actuator_table() if config.robot_loss_time is not None else None
        self._notify_graphs: dict[int, Any] = {}  # model-change flags -> their recorded graph (None: not capturable)
        self._notify_seen: set[int] = set()
        self.robot_loss_times = wp.full(W, float(config.robot_loss_time if config.robot_loss_time is not None else robot_loss.NO_LOSS),
                                        dtype=float, device=dev)
        """``(world,)`` float, the episode time [s] at which each world's next episodes lose a robot (negative: none);
        :attr:`PLMEnvConfig.robot_loss_time` in every world unless :meth:`set_robot_loss_times` says otherwise."""
        self.randomization_config = config.randomization.for_phase(config.phase)
        self._payload_mass0 = float(self.model.body_mass.numpy()[scene.payload_body[0]])
        self.payload_mass_range_override: tuple[float, float] | None = None
        """Where :meth:`randomize_model` maps each world's sampled payload mass in phases 2 and 3 (``None``: the
        sampled mass as it is); set by :meth:`set_payload_mass_range`."""
        self._payload_inertia0 = self.model.body_inertia.numpy()[scene.payload_body[0]].copy()
        self._payload_inv_inertia0 = np.linalg.inv(self._payload_inertia0.astype(np.float64))
        self._pad_mu0 = float(self.model.shape_material_mu.numpy()[scene.pad_shape[0, 0]])
        self.set_phase(config.phase)
        self.graph = None
        # decplm.kernels.solver_statistics' totals and the running worst of a substep
        self._solver_iteration_totals = z(3) if config.solver_statistics else None
        self._solver_iteration_worst = z(1, wp.int32) if config.solver_statistics else None
        if config.preload_modules if config.preload_modules is not None else self.device.is_cuda:
            # A dry pass of the step launches nothing; the reset below writes every world's state anew.
            preload_step_modules(self._step, self.device)
        self.reset()
        self.randomize_model()

    # -------------------------------------------------------------------------------------------------------
    # public API
    # -------------------------------------------------------------------------------------------------------
    def set_phase(self, phase: int) -> None:
        """Switch the curriculum phase (reward tables, episode length, payload mass). Host call, between steps."""
        if phase not in PHASE_EPISODE_LENGTH:
            raise DecplmError(f"phase must be 1, 2 or 3, got {phase}")
        self.phase = phase
        rewards.write_reward_term_tables(self.config.rewards, phase, self.reward_state.term_weights, self.reward_state.term_windows)
        self.termination_config = replace(self.config.terminations, episode_length=PHASE_EPISODE_LENGTH[phase])
        self.randomization_config = self.config.randomization.for_phase(phase)
        self.graph = None  # scalar kernel arguments changed: recapture

    def set_payload_mass_range(self, mass_range: tuple[float, float] | None) -> None:
        """Map the payload masses :meth:`randomize_model` writes in phases 2 and 3 into ``mass_range`` [kg]
        (``None``: back to the configured range). Each world keeps its own draw: its place within the configured
        range becomes its place within this one, so the mass of a running episode moves only as the range does.
        Host call; takes effect at the next :meth:`randomize_model`."""
        if mass_range is not None:
            low, high = (float(v) for v in mass_range)
            if not 0.0 < low <= high:
                raise DecplmError(f"a payload mass range needs 0 < low <= high [kg], got {mass_range}")
            mass_range = (low, high)
        self.payload_mass_range_override = mass_range

    def set_observation(self, observation: ObservationConfig) -> None:
        """Switch how the contact frame is shown (cf+ / cf_init, update rate). Host call, between steps; the step
        is recaptured because the observation kernels take these as scalar arguments."""
        self.config = replace(self.config, observation=observation)
        self.graph = None

    def reset(self) -> None:
        """Start a new episode in every world."""
        self.episode.reset_mask.fill_(1)
        self.episode.solver_reset_mask.fill_(True)
        self._reset_masked_worlds()
        if self.config.stagger_episodes:
            rng = np.random.default_rng((self.config.seed, 9, self._stagger_draws))
            self._stagger_draws += 1
            dt, length = self.config.control_dt, self.termination_config.episode_length
            self.episode.stagger_limit.assign(rng.uniform(dt, length, self.world_count).astype(np.float32))
        self._observe()

    def reset_worlds(self, mask: np.ndarray) -> None:
        """Start new episodes in the worlds where ``mask`` (``(world,)`` bool) is set, touching no other."""
        mask = np.asarray(mask, dtype=bool)
        self.episode.reset_mask.assign(mask.astype(np.int32))
        self.episode.solver_reset_mask.assign(np.append(mask, False))
        self._reset_masked_worlds()
        self._observe()

    # -------------------------------------------------------------------------------------------------------
    # saving and restoring
    # -------------------------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything the next steps read of this env, so that an env built with the same config continues them
        exactly as this one would (:meth:`load_state_dict`; a resumed training run continues its episodes with it).
        A host call between steps (it synchronizes); the values are NumPy arrays and plain Python values.

        It holds: every buffer of the grouped state but :data:`UNSAVED_BUFFERS`; Newton's joint coordinates and
        velocities (its bodies' poses and velocities are their forward kinematics, and each substep writes the solver's
        ``qpos``/``qvel`` from them); MuJoCo-Warp's carried arrays (:data:`~decplm.sim.saved_state.SOLVER_CARRIED`);
        what the model's randomized properties were last written from (payload masses, pad friction, link masses, base centres of mass, PD gains: worlds reset since
        then have drawn their next values already); the low-level controller's buffers (its ``state_buffers()``, where
        it has them); what the host calls between steps set (phase, the contact-frame observation mode, the payload-mass
        range, the robot-loss times, the staggered starts' draw counter); and the env's signature (world and robot
        counts, payload, model sizes), which :meth:`load_state_dict` checks. The random streams are counter-based:
        ``step_counter`` is their state. About 1 kB a robot and 0.25 kB a world (``tests/test_plm_env.py`` bounds it).
        """
        return {
            "format": STATE_FORMAT,
            "signature": self._state_signature(),
            **host_copies(self._saved_arrays()),
            "model": {name: value.copy() for name, value in self._model_draws.items()},
            "phase": int(self.phase),
            "observation": {name: getattr(self.config.observation, name) for name in CURRICULUM_OBSERVATION_FIELDS},
            "payload_mass_range": None if self.payload_mass_range_override is None else list(self.payload_mass_range_override),
            "stagger_draws": int(self._stagger_draws),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state_dict`'s state: restore it, re-write the model's randomized properties from it
        (MuJoCo-Warp re-derives its constants as after :meth:`randomize_model`), and derive the team's state and the
        observations again, so that ``observations`` are the saved env's. The last step's outputs (reward,
        terminations, final observations, episode statistics) are not restored: the next step writes them. A host
        call between steps. The state is checked whole before anything is written: a refused one changes nothing.

        Raises:
            DecplmError: the state is of another layout version, or for another env (world count, robot count,
                payload, model sizes, buffer shapes, the low-level controller's buffers): the message names what differs.
        """
        import newton

        self._check_state(state)
        # Host-side settings first: set_phase and set_observation drop the captured graph (their scalars change).
        self.set_phase(int(state["phase"]))
        self.set_observation(replace(self.config.observation, **state["observation"]))
        mass_range = state["payload_mass_range"]
        self.set_payload_mass_range(None if mass_range is None else tuple(float(v) for v in mass_range))
        self._stagger_draws = int(state["stagger_draws"])
        # The model before the solver's data: the notification may work in that data.
        model = state["model"]
        self._write_robot_inertia(randomized=True, scale=model["link_mass_scale"], offset=model["base_com"])
        self._write_joint_gains(randomized=True, scale=model["pd_gain_scale"])
        self._write_payload_mass(np.asarray(model["payload_mass"]))
        self._write_pad_friction(model["pad_friction"])
        self._notify_model_written()
        assign_arrays(self._saved_arrays(), state)
        newton.eval_fk(self.model, self.state_0.joint_q, self.state_0.joint_qd, self.state_0)
        self._gather()
        self._observe()

    def _state_signature(self) -> dict[str, Any]:
        """What an env state must have been saved from: world and robot counts, payload, model sizes."""
        model, description = self.model, self.scene.description
        return {
            "world_count": int(self.world_count), "robot_count": int(self.robot_count), "payload": str(description.payload_kind),
            "payload_mass": float(description.payload_mass), **model_sizes(model),
        }

    def _saved_arrays(self) -> dict[str, dict[str, wp.array]]:
        """Part of the state → name → the device array it saves: each state group's buffers but
        :data:`UNSAVED_BUFFERS` (part ``"<group>"``), ``"newton"``, ``"solver"``, ``"low_level"`` and ``"host_set"``."""
        parts = carried_arrays(self, UNSAVED_BUFFERS)
        low_level = getattr(self.low_level, "state_buffers", None)
        parts["low_level"] = low_level() if low_level is not None else {}
        parts["host_set"] = {"robot_loss_times": self.robot_loss_times}
        return parts

    def _check_state(self, state: Any) -> None:
        """Raise :class:`DecplmError` naming every way ``state`` does not fit this env."""
        W, R = self.world_count, self.robot_count
        layouts = {
            **array_layouts(self._saved_arrays()),
            "model.payload_mass": ((W,), np.dtype(np.float64)), "model.pad_friction": ((W,), np.dtype(np.float32)),
            "model.link_mass_scale": ((W, R, MOVING_LINKS), np.dtype(np.float32)), "model.base_com": ((W, R, 3), np.dtype(np.float32)),
            "model.pd_gain_scale": ((W, R, 2), np.dtype(np.float32)),
        }
        problems = check_state(state, kind="PLMEnv", state_format=STATE_FORMAT, signature=self._state_signature(), layouts=layouts,
                               keys=("model", "phase", "observation", "payload_mass_range", "stagger_draws"))
        if state["phase"] not in PHASE_EPISODE_LENGTH or set(state["observation"]) != set(CURRICULUM_OBSERVATION_FIELDS):
            problems.append(f"phase and observation: saved {state['phase']!r} and {sorted(state['observation'])}")
        unknown = sorted(set(state.get("low_level") or {}) - set(self._saved_arrays()["low_level"]))
        if unknown:
            problems.append(f"low_level: saved {unknown}, which this env's low-level controller does not keep")
        refuse(problems)

    def step(self) -> None:
        """One control step for every world (reads ``self.actuation.actions``). Captured as a graph after the first call
        on devices that allow it."""
        if self.graph is not None:
            wp.capture_launch(self.graph)
            return
        if self._can_capture() and getattr(self, "_warm", False):
            with wp.ScopedCapture(device=self.device) as cap:
                self._step()
            self.graph = cap.graph
            wp.capture_launch(self.graph)
            return
        self._step()
        self._warm = True

    def step_uncaptured(self) -> None:
        """The step's device work launched as it is, whatever :attr:`graph` holds: what :meth:`step` records as
        its graph, for a caller recording several environments' steps as one
        (:class:`decplm.sim.torch_bridge.MixedPLMTrainingEnv`). Call it after :meth:`step` has recorded its own."""
        self._step()

    def _can_capture(self) -> bool:
        """Whether host calls may be recorded as graphs here: Warp 1.19 captures graphs on the CPU too (about 10x
        faster there); CUDA needs the mempool (for the allocations a capture makes)."""
        return self.config.capture_graph and (self.device.is_cpu or wp.is_mempool_enabled(self.device))

    def _notify_model_changed(self, flags: int) -> None:
        """``solver.notify_model_changed(flags)``, from its second call for these flags on a graph recorded then.

        The notification is a fixed sequence of device work over the model's arrays (an inertial change alone
        re-derives MuJoCo's constants in some 1,500 kernel launches), which a graph replays without the host's
        launch overhead, with the same results (tests: every MuJoCo-Warp model array alike after a replay and after
        the eager call). Should a capture fail, the flags are notified eagerly from then on."""
        flags = int(flags)
        graph = self._notify_graphs.get(flags)
        if graph is not None:
            wp.capture_launch(graph)
            return
        if flags not in self._notify_graphs and flags in self._notify_seen and self._can_capture():
            try:
                with wp.ScopedCapture(device=self.device) as capture:
                    self.solver.notify_model_changed(flags)
            except Exception as error:  # noqa: BLE001 (any failure to record: a host sync inside, say; eager from now on,
                # where a real fault raises again)
                warnings.warn(f"the model-change notification ({flags}) could not be captured as a graph ({error}); "
                              "it runs eagerly", RuntimeWarning, stacklevel=2)
                self._notify_graphs[flags] = None
            else:
                self._notify_graphs[flags] = capture.graph
                wp.capture_launch(capture.graph)
                return
        self.solver.notify_model_changed(flags)
        self._notify_seen.add(flags)

    def randomize_model(self) -> None:
        """Write the per-world payload mass (the phase's: 100 kg in phase 1, U(0.1, 2) kg after when randomizing,
        or where :meth:`set_payload_mass_range` maps it, else the scene's), pad friction, robot link masses, base centres of mass and joint PD gains into the model
        and let MuJoCo-Warp re-derive its constants.

        A host call between rollouts (it synchronizes): these properties cannot change inside a captured step.
        """
        if self.phase == 1:
            masses = np.full(self.world_count, self.randomization_config.pinch_payload_mass)
        elif self.config.randomize:
            masses = self.randomized.rand_payload_mass.numpy().astype(np.float64)
            if self.payload_mass_range_override is not None:
                low, high = self.randomization_config.payload_mass_range
                fraction = (masses - low) / (high - low) if high > low else np.full_like(masses, 0.5)
                new_low, new_high = self.payload_mass_range_override
                masses = new_low + np.clip(fraction, 0.0, 1.0) * (new_high - new_low)
        else:
            masses = np.full(self.world_count, self._payload_mass0)
        randomized = self.config.randomize
        self._write_robot_inertia(randomized=randomized)
        self._write_joint_gains(randomized=randomized)
        self._write_payload_mass(masses)
        self._write_pad_friction(self.randomized.rand_friction.numpy() if randomized else np.full(self.world_count, self._pad_mu0))
        self._notify_model_written()

    def _notify_model_written(self) -> None:
        """After the model writes of :meth:`randomize_model` (or a restored state's): MuJoCo-Warp re-derives its
        constants, and the friction-hold force follows the new masses and friction."""
        import newton

        flags = newton.ModelFlags
        self._notify_model_changed(flags.JOINT_DOF_FORCE_PROPERTIES | flags.BODY_INERTIAL_PROPERTIES | flags.SHAPE_PROPERTIES)
        self._write_pad_hold_force()

    def _write_pad_friction(self, friction: np.ndarray) -> None:
        """Each world's pad friction coefficient [-] ``(world,)`` into the model only; the caller notifies the solver."""
        friction = np.asarray(friction, dtype=np.float32)
        mu = self.model.shape_material_mu.numpy()
        mu[self.scene.pad_shape] = friction[:, None]
        self.model.shape_material_mu.assign(mu)
        self._model_draws["pad_friction"] = friction.copy()

    def _write_pad_hold_force(self) -> None:
        """Each world's friction-hold force per pad, ``M g / (μ N)`` [N], from the model's payload mass and pad and
        payload friction (MuJoCo takes a pair's larger coefficient; a payload of several shapes its lowest), into
        ``reward_state.pad_hold_force`` (host call, where those change)."""
        mu = self.model.shape_material_mu.numpy().astype(np.float64)
        payload_mu = mu[self.scene.payload_shapes].reshape(self.world_count, -1).min(axis=1)
        pair_mu = np.maximum(mu[self.scene.pad_shape], payload_mu[:, None]).mean(axis=1)
        mass = self.model.body_mass.numpy().astype(np.float64)[self.scene.payload_body]
        hold = friction_hold_force(mass, self.robot_count, pair_mu)
        self.reward_state.pad_hold_force.assign(hold.astype(np.float32))

    def _write_joint_gains(self, randomized: bool, scale: np.ndarray | None = None) -> None:
        """Every robot's 18 joint PD gains (stiffness and damping, × the sampled per-robot factors), or the
        authored gains when not randomizing, into the model (the solver's actuators) and into the copies the
        torque estimate of the rewards reads. The caller notifies the solver.

        ``scale``: ``(world, robot, 2)`` the factors to write instead (a restored state's)."""
        dofs = self._robot_dof_index  # (world, robot, 18)
        if not hasattr(self, "_joint_ke0"):
            self._joint_ke0 = self.model.joint_target_ke.numpy().astype(np.float64)
            self._joint_kd0 = self.model.joint_target_kd.numpy().astype(np.float64)
        if scale is None:
            scale = self.randomized.pd_gain_scale.numpy() if randomized else np.ones((*dofs.shape[:2], 2), dtype=np.float32)
        self._model_draws["pd_gain_scale"] = np.array(scale, dtype=np.float32)
        scale = np.asarray(scale).astype(np.float64)
        ke, kd = self._joint_ke0.copy(), self._joint_kd0.copy()
        ke[dofs] *= scale[..., 0:1]
        kd[dofs] *= scale[..., 1:2]
        self.model.joint_target_ke.assign(ke.astype(np.float32))
        self.model.joint_target_kd.assign(kd.astype(np.float32))
        self.joint_stiffness.assign(ke[dofs].astype(np.float32))
        self.joint_damping.assign(kd[dofs].astype(np.float32))

    def _write_robot_inertia(self, randomized: bool, scale: np.ndarray | None = None, offset: np.ndarray | None = None) -> None:
        """Robot link masses (× the sampled per-link scale, inertia scaled alike) and base centres of mass (+ the
        sampled offset, base frame), or the authored values when not randomizing. Written to the model only; the
        caller notifies the solver.

        ``scale`` ``(world, robot, 19)`` and ``offset`` ``(world, robot, 3)`` [m]: the values to write instead (a
        restored state's)."""
        bodies = self.robot_bodies
        if not hasattr(self, "_robot_mass0"):
            self._robot_mass0 = self.model.body_mass.numpy()[bodies].astype(np.float64)
            self._robot_inertia0 = self.model.body_inertia.numpy()[bodies].astype(np.float64)
            # A scaled inertia's inverse is the inverse scaled back: one batched inversion, not one per call (at
            # 4,096 worlds, 155,648 3x3 inversions took 136 ms of host time every rollout).
            self._robot_inv_inertia0 = np.linalg.inv(self._robot_inertia0)
            self._base_com0 = self.model.body_com.numpy()[self.scene.base_body].astype(np.float64)
        if scale is None:
            scale = self.randomized.link_mass_scale.numpy() if randomized else np.ones(bodies.shape, dtype=np.float32)
            offset = self.randomized.base_com.numpy() if randomized else np.zeros((*self.scene.base_body.shape, 3), dtype=np.float32)
        self._model_draws["link_mass_scale"] = np.array(scale, dtype=np.float32)
        self._model_draws["base_com"] = np.array(offset, dtype=np.float32)
        scale, offset = np.asarray(scale).astype(np.float64), np.asarray(offset).astype(np.float64)
        body_mass, inv_mass = self.model.body_mass.numpy(), self.model.body_inv_mass.numpy()
        inertia, inv_inertia = self.model.body_inertia.numpy(), self.model.body_inv_inertia.numpy()
        com = self.model.body_com.numpy()
        mass = self._robot_mass0 * scale
        body_mass[bodies] = mass
        inv_mass[bodies] = 1.0 / mass
        inertia[bodies] = self._robot_inertia0 * scale[..., None, None]
        inv_inertia[bodies] = self._robot_inv_inertia0 / scale[..., None, None]
        com[self.scene.base_body] = self._base_com0 + offset
        self.model.body_mass.assign(body_mass)
        self.model.body_inv_mass.assign(inv_mass)
        self.model.body_inertia.assign(inertia)
        self.model.body_inv_inertia.assign(inv_inertia)
        self.model.body_com.assign(com)

    def set_robot_loss_times(self, times: np.ndarray) -> None:
        """Set the episode time [s] at which each world loses a robot ``(world,)``, NaN for a world that loses none,
        from each world's next episode on (host call). Only in an env made with a :attr:`PLMEnvConfig.robot_loss_time`
        (which turns the loss on): a world's draw of its robot does not depend on the others' times.

        Raises:
            DecplmError: the env loses no robots, or a time that is neither NaN nor a time in the episode.
        """
        if self.config.robot_loss_time is None:
            raise DecplmError("set_robot_loss_times needs an env made with a robot_loss_time (the loss turned on)")
        times = np.asarray(times, dtype=np.float64)
        inside = np.isnan(times) | ((times >= 0.0) & (times < self.config.episode_length))
        if times.shape != (self.world_count,) or not inside.all():
            raise DecplmError(f"robot loss times must be {self.world_count} times in the {self.config.episode_length:g} s episode "
                              f"or NaN (none lost), got {times}")
        self.robot_loss_times.assign(np.where(np.isnan(times), float(robot_loss.NO_LOSS), times).astype(np.float32))

    def set_payload_mass(self, masses: np.ndarray) -> None:
        """Set each world's payload mass [kg] ``(world,)``, scaling its inertia with it (host call)."""
        import newton

        self._write_payload_mass(masses)
        self._notify_model_changed(newton.ModelFlags.BODY_INERTIAL_PROPERTIES)
        self._write_pad_hold_force()

    def _write_payload_mass(self, masses: np.ndarray) -> None:
        """Each world's payload mass [kg] and its scaled inertia into the model only; the caller notifies the solver."""
        masses = np.asarray(masses, dtype=np.float64)
        if masses.shape != (self.world_count,) or not np.all(masses > 0):
            raise DecplmError(f"payload masses must be {self.world_count} positive values, got {masses}")
        payload = self.scene.payload_body
        body_mass = self.model.body_mass.numpy()
        inv_mass = self.model.body_inv_mass.numpy()
        inertia = self.model.body_inertia.numpy()
        inv_inertia = self.model.body_inv_inertia.numpy()
        body_mass[payload] = masses
        inv_mass[payload] = 1.0 / masses
        ratio = (masses / self._payload_mass0)[:, None, None]
        inertia[payload] = self._payload_inertia0[None] * ratio
        inv_inertia[payload] = self._payload_inv_inertia0[None] / ratio
        self.model.body_mass.assign(body_mass)
        self.model.body_inv_mass.assign(inv_mass)
        self.model.body_inertia.assign(inertia)
        self.model.body_inv_inertia.assign(inv_inertia)
        self.payload_masses = masses
        self._model_draws["payload_mass"] = masses.copy()

    def _robot_body_table(self) -> np.ndarray:
        """``(world, robot, 19)`` body indices of each robot's moving links (all but the welded arm base), in the
        template's order; the robot's bodies are contiguous from its base."""
        labels = list(self.model.body_label)
        table = []
        for w in range(self.world_count):
            row = []
            for r, path in enumerate(self.scene.description.robot_paths):
                b, bodies = int(self.scene.base_body[w, r]), []
                while b < len(labels) and labels[b].startswith(path + "/"):
                    if not labels[b].endswith("/arm_base"):
                        bodies.append(b)
                    b += 1
                row.append(bodies)
            table.append(row)
        table = np.array(table, dtype=np.int64)
        if table.shape != (self.world_count, self.robot_count, MOVING_LINKS):
            raise DecplmError(f"expected {MOVING_LINKS} moving links per robot, found {table.shape[2]}")
        return table

    def _leg_body_table(self) -> np.ndarray:
        """``(world, robot, 8)`` body indices of each robot's four thighs then four calves (``LEG_NAMES`` order): their
        slots among a robot's moving links (:meth:`_robot_body_table`, the template's order), the same for every robot."""
        labels = list(self.model.body_label)
        wanted = [f"{leg}_{link}" for link in ("thigh", "calf") for leg in LEG_NAMES]
        names = lambda w, r: [labels[int(b)].rsplit("/", 1)[-1] for b in self.robot_bodies[w, r]]
        template = names(0, 0)
        missing = [name for name in wanted if name not in template]
        if missing:
            raise DecplmError(f"the robots have no leg links {missing}")
        slots = [template.index(name) for name in wanted]
        table = self.robot_bodies[:, :, slots]
        for w, r in {(w, r) for w in (0, self.world_count - 1) for r in range(self.robot_count)}:
            if [names(w, r)[k] for k in slots] != wanted:
                raise DecplmError(f"robot {r} of world {w} orders its links unlike robot 0 of world 0")
        return table

    def _make_robot_collision_sensor(self, SensorContact) -> None:
        """A sensor over every robot body (but the welded arm base) against the same bodies, and a mask of
        which (row, column) pairs belong to different robots."""
        rows = [int(b) for b in self.robot_bodies.reshape(-1)]
        self.robot_sensor = SensorContact(self.model, sensing_bodies=rows, counterpart_bodies=rows, request_contact_attributes=False, measure_total=False)
        tables = robot_pair_tables(self.robot_bodies, self.robot_sensor.sensing_indices, self.robot_sensor.counterpart_indices,
                                   self.robot_sensor.force_matrix.shape[1])
        self._robot_pair_mask, self._robot_row_world, self._robot_row_robot, self._robot_column_robot = (
            wp.array(table, dtype=wp.int32, device=self.device) for table in tables
        )

    def _arm_actuator_table(self) -> wp.array:
        """``(robot, 6)`` int32 the MuJoCo actuator that drives each robot's arm joints (the same in every world): what
        :func:`decplm.kernels.robot_loss.release_lost_robots` zeroes for a lost robot."""
        from newton import JointTargetMode

        if self.robot_count < 2:
            raise DecplmError(f"losing a robot needs a team of at least 2 robots; the scene has {self.robot_count}")
        solver = self.solver
        source, to_dof = solver.mjc_actuator_ctrl_source.numpy(), solver.mjc_actuator_to_newton_idx.numpy()
        gains = solver.mjw_model.actuator_gainprm
        if gains.shape[0] != self.world_count:
            raise DecplmError(f"the solver's actuator gains are for {gains.shape[0]} worlds, not one row per world ({self.world_count})")
        arm_dofs = self._robot_dof_index[0, :, 12:]  # world 0's: Newton's actuator map is of one world's dofs
        modes = self.model.joint_target_mode.numpy()[arm_dofs]
        if np.any(modes != int(JointTargetMode.POSITION)):
            raise DecplmError("losing a robot zeroes its arm's position actuators: every arm joint must be position-driven")
        position = {int(dof): a for a, dof in enumerate(to_dof) if source[a] == 0 and dof >= 0}
        missing = [int(d) for d in arm_dofs.ravel() if int(d) not in position]
        if missing:
            raise DecplmError(f"no MuJoCo actuator drives the arm dofs {missing[:3]}")
        table = np.vectorize(position.get)(arm_dofs).astype(np.int32)
        return wp.array(table, dtype=wp.int32, device=self.device)

    def _links(self):
        from decplm.usd.robot import RobotConfig, build_link_specs

        return build_link_specs(RobotConfig(arm_preset=self.scene.description.arm_preset))

    def _reference_poses(self, lift: float) -> np.ndarray:
        """``(set, robot, 6)`` the bank's arm poses with the pad raised by ``lift`` [m] and pushed
        ``arm_squeeze_reference`` past its contact pose (host IK)."""
        from decplm.usd.scene import plan_arm_lift

        links = self._links()
        contact = self.bank.arm_contact_pose
        squeezes = self.config.arm_squeeze_reference * self._squeeze_shares.reshape(-1)
        moved = [plan_arm_lift(links, pose, lift, float(squeeze)) for pose, squeeze in zip(contact.reshape(-1, 6), squeezes)]
        return np.asarray(moved).reshape(contact.shape)

    def step_physics_only(self) -> None:
        """The solver's substeps alone, with the targets as they are: the benchmarks' baseline."""
        for _ in range(self.config.substeps):
            self.state_0.clear_forces()
            self._solver_substep()

    def _solver_substep(self) -> None:
        """One physics substep (and, with :attr:`PLMEnvConfig.solver_statistics`, its iterations counted)."""
        self.solver.step(self.state_0, self.state_1, self.control, self.contacts, self.config.solver.physics_dt, observables=self.observables)
        self.state_0, self.state_1 = self.state_1, self.state_0
        if self._solver_iteration_totals is not None:
            count_solver_iterations(self.solver.mjw_data.solver_niter, self._solver_iteration_totals,
                                    self._solver_iteration_worst, self.device)

    def solver_iterations(self) -> dict[str, float] | None:
        """Since the last :meth:`reset_solver_iterations` (host read): ``mean`` iterations per world and substep,
        ``worst``, the worst world's per substep on average, and ``substeps``; None without
        :attr:`PLMEnvConfig.solver_statistics`."""
        if self._solver_iteration_totals is None:
            return None
        return solver_iteration_summary(self._solver_iteration_totals, self.world_count)

    def reset_solver_iterations(self) -> None:
        """Start :meth:`solver_iterations`' counts afresh."""
        if self._solver_iteration_totals is not None:
            self._solver_iteration_totals.zero_()
            self._solver_iteration_worst.zero_()

    @property
    def reward_term_weights(self) -> wp.array:
        """``(term,)`` float effective weight of each term in the current phase (``reward = Σ weight · term``);
        :attr:`reward_terms` holds the unweighted gated terms."""
        return self.reward_state.term_weights

    @property
    def unstable_world_count(self) -> int:
        """Worlds reset because their state went non-finite or exploded (host read)."""
        return int(self.episode.unstable_count.numpy()[0])

    # -------------------------------------------------------------------------------------------------------
    # the step
    # -------------------------------------------------------------------------------------------------------
    def _step(self) -> None:
        """One control step, as its stages (module docstring); each reads and writes the env's grouped state."""
        self._act()
        self._simulate()
        self._sense()
        self._reward()
        self._terminate()
        self._reset()
        self._observe()

    def _act(self) -> None:
        """Actions (with the action noise) → the low level's leg targets, arm joint targets around this step's arm
        reference and the base command, written into the solver's control."""
        cfg, act = self.config, self.actuation
        if cfg.randomize and self.randomization_config.action_noise_std > 0:
            randomization.add_action_noise(
                actions=act.actions, std=self.randomization_config.action_noise_std, seed=cfg.seed + 2,
                step_counter=self.episode.step_counter, noisy_actions=act.noisy_actions,
                correlation=self.randomization_config.action_noise_correlation, episode_step=self.episode.episode_step,
                noise=act.action_noise,
            )
        else:
            wp.copy(act.noisy_actions, act.actions)
        self.low_level.compute(self)  # leg targets from the last step's base command and the gathered state
        reference, squeeze_reference, lift_reference = self._arm_reference_poses()
        arm = self.arm_reference
        actuation.compose_joint_targets(
            actions=act.noisy_actions, arm_reference=reference, arm_squeeze_reference=squeeze_reference,
            arm_lift_reference=lift_reference, squeeze_fraction=arm.squeeze_fraction, lift_fraction=arm.lift_fraction,
            leg_targets=act.leg_targets, arm_action_scale=cfg.arm_action_scale, lower=self.joint_lower, upper=self.joint_upper,
            base_command_limits=cfg.base_command_limits, base_reference=arm.base_reference,
            joint_targets=act.joint_targets, base_commands=act.base_commands,
        )
        if cfg.robot_loss_time is not None:
            robot_loss.release_lost_robots(
                lost_robot=self.episode.lost_robot, robot_loss_time=self.episode.robot_loss_time, episode_time=self.episode.episode_time,
                time_slack=0.25 * cfg.control_dt, arm_actuators=self.arm_actuators, stiffness=self.joint_stiffness,
                damping=self.joint_damping, robot_lost=act.robot_lost, base_commands=act.base_commands,
                actuator_gain=self.solver.mjw_model.actuator_gainprm, actuator_bias=self.solver.mjw_model.actuator_biasprm,
            )
        actuation.scatter_joint_targets(act.joint_targets, q_start=self.joint_q_start, flat_targets=self.control.joint_target_q)

    def _arm_reference_poses(self) -> tuple[wp.array, wp.array, wp.array]:
        """This step's arm reference: the contact, squeeze and lift poses the actions are offsets from (blended by
        the squeeze and lift fractions), or the IK reference's solution for all three (it also writes the base
        reference)."""
        cfg, arm = self.config, self.arm_reference
        if cfg.arm_reference_ik:
            self._solve_arm_reference_ik()
            return arm.arm_ik_solution, arm.arm_ik_solution, arm.arm_ik_solution
        if cfg.arm_lift_reference > 0:
            actuation.compute_lift_fraction(
                target_payload_poses=self.task.target_payload_poses, payload_rest_height=self.payload_rest_height,
                reference_height=cfg.arm_lift_reference, max_fraction=LIFT_REFERENCE_MAX_FRACTION, fraction=arm.lift_fraction,
            )
        if cfg.arm_squeeze_reference > 0:
            actuation.compute_squeeze_fraction(
                episode_time=self.episode.episode_time, start_time=cfg.timeline.lift_start_time - cfg.arm_squeeze_ramp,
                ramp=cfg.arm_squeeze_ramp, fraction=arm.squeeze_fraction,
            )
        return arm.arm_contact_pose, arm.arm_squeeze_pose, arm.arm_lift_pose

    def _solve_arm_reference_ik(self) -> None:
        """``arm_reference_ik``: advance the IK reference toward the shown contact frame, and its base holds."""
        cfg, arm, task = self.config, self.arm_reference, self.task
        holds = cfg.observation.contact_frame_update_period == 1  # the holds read the shown frame's drift: fresh frames only
        arm_ik.solve_arm_ik(
            shown_contact_frames=task.held_contact_frames, contact_frame_commands=task.contact_frame_commands,
            episode_step=self.episode.episode_step, episode_time=self.episode.episode_time,
            target_payload_poses=task.target_payload_poses, payload_rest_height=self.payload_rest_height,
            arm_contact_pose=arm.arm_contact_pose, lower=self.joint_lower, upper=self.joint_upper, chain=self.arm_ik_chain,
            pad_offset=self.arm_ik_pad_offset, squeeze=cfg.arm_squeeze_reference, squeeze_share=arm.squeeze_share,
            squeeze_start=cfg.timeline.lift_start_time - cfg.arm_squeeze_ramp, squeeze_ramp=cfg.arm_squeeze_ramp,
            iterations=ARM_IK_ITERATIONS,
            base_hold_gain=cfg.arm_reference_base_hold_gain if holds else 0.0,
            base_yaw_gain=arm_ik.BASE_YAW_GAIN if holds else 0.0,
            tangential_gain=cfg.arm_reference_tangential_hold_gain if holds else 0.0,
            feedforward=cfg.arm_reference_feedforward if holds else 0.0,
            height_gain=arm_ik.HEIGHT_GAIN if holds else 0.0,
            hold=arm.arm_ik_hold, lift=arm.arm_ik_lift, solution=arm.arm_ik_solution, base_reference=arm.base_reference,
            grip=arm.arm_ik_grip, pad_forces=self.sensed.pad_forces, pad_poses=self.team.pad_poses,
            grip_gain=cfg.arm_reference_grip_gain, grip_margin=cfg.arm_reference_grip_margin, grip_floor=cfg.arm_reference_grip_floor,
            control_dt=cfg.control_dt,
        )

    def _simulate(self) -> None:
        """``substeps`` physics steps under the disturbance wrenches; counts the control steps whose last solve
        used all its iterations."""
        cfg, team = self.config, self.team
        wp.copy(team.previous_payload_velocities, team.payload_velocities)
        wp.copy(team.previous_joint_velocities, team.joint_velocities)
        for _ in range(cfg.substeps):
            self.state_0.clear_forces()
            if cfg.randomize:
                self._apply_disturbances()
            if cfg.simulate_physics:
                self._solver_substep()
        if cfg.simulate_physics:
            wp.launch(
                _count_solver_limit_kernel, dim=self.world_count,
                inputs=[self.solver.mjw_data.solver_niter, int(self.solver.mjw_model.opt.iterations)],
                outputs=[self.episode.solver_limit_steps], device=self.device,
            )

    def _apply_disturbances(self) -> None:
        """The randomized constant wrenches on payloads and bases, into ``state_0.body_f`` (one substep's)."""
        rc, drawn = self.randomization_config, self.randomized
        actuation.apply_external_wrenches(
            payload_body=self.payload_body, payload_force=drawn.payload_force, payload_torque=drawn.payload_torque,
            base_body=self.base_body, base_force=drawn.base_force, base_torque=drawn.base_torque, body_mass=self.model.body_mass,
            payload_wrench_ranges=(rc.payload_force, rc.payload_torque), payload_weight_limits=rc.payload_wrench_weight_limits,
            episode_time=self.episode.episode_time, payload_wrench_start=self.config.timeline.lift_start_time,
            body_f=self.state_0.body_f,
        )

    def _sense(self) -> None:
        """What the step measures and where the task stands: contact sensors, the clocks, the team's gathered state,
        pad contact, then the active payload command and the target payload pose it moves."""
        cfg, ep, sensed, task = self.config, self.episode, self.sensed, self.task
        self.contact_sensor.update(self.state_0, self.contacts, observables=self.observables)
        if self.robot_sensor is not None:
            self._sense_robot_collisions()
        wp.launch(
            resets.advance_clock_kernel, dim=self.world_count,
            inputs=[cfg.control_dt, ep.episode_time, ep.episode_step, ep.step_counter], device=self.device,
        )
        self._gather()
        actuation.sum_counterpart_forces(self.contact_sensor.force_matrix, robot_count=self.robot_count, pad_forces=sensed.pad_forces)
        actuation.compute_pad_contact(
            pad_forces=sensed.pad_forces, pad_poses=self.team.pad_poses, threshold=cfg.contact_force_threshold,
            normal_force=sensed.pad_normal_force, in_contact=sensed.in_contact,
        )
        ep.reset_mask.zero_()  # no world resets between here and the reset stage
        rewards.update_contact_established(reset_mask=ep.reset_mask, in_contact=sensed.in_contact, contact_established=sensed.contact_established)
        commands.compute_active_commands(task.payload_commands, episode_time=ep.episode_time, timeline=cfg.timeline, active_commands=task.active_commands)
        commands.integrate_target_payload_poses(
            active_commands=task.active_commands, payload_rest_height=self.payload_rest_height, dt=cfg.control_dt,
            target_payload_poses=task.target_payload_poses, lift_rate=cfg.timeline.lift_rate, payload_poses=self.team.payload_poses,
            lead_distance=cfg.timeline.target_lead_distance, lead_yaw=cfg.timeline.target_lead_yaw,
        )

    def _sense_robot_collisions(self) -> None:
        """``detect_robot_collisions``: flag the worlds where bodies of two different robots pressed each other."""
        self.robot_sensor.update(self.state_0, self.contacts, observables=self.observables)
        self.sensed.robot_collision.zero_()
        wp.launch(
            _robot_collision_kernel, dim=self.robot_sensor.force_matrix.shape,
            inputs=[self.robot_sensor.force_matrix, self._robot_pair_mask, self._robot_row_world, self._robot_row_robot,
                    self._robot_column_robot, self.actuation.robot_lost, self.config.robot_collision_threshold],
            outputs=[self.sensed.robot_collision], device=self.device,
        )

    def _reward(self) -> None:
        """Every reward term of every robot, weighted and summed (the PD torques they penalize estimated first)."""
        team, task, sensed, act, scores = self.team, self.task, self.sensed, self.actuation, self.reward_state
        actuation.estimate_pd_torques(
            joint_targets=act.joint_targets, joint_positions=team.joint_positions, joint_velocities=team.joint_velocities,
            stiffness=self.joint_stiffness, damping=self.joint_damping, effort_limit=self.joint_effort, torques=team.joint_torques,
        )
        if self.config.robot_loss_time is not None:
            robot_loss.zero_lost_arm_torques(robot_lost=act.robot_lost, torques=team.joint_torques)
        if self.measures_robot_gaps:
            rewards.compute_robot_gaps(self.state_0.body_q, self.leg_bodies, act.robot_lost, GO2_FOOT_OFFSET, scores.robot_gap)
        rewards.compute_reward_terms(
            pad_poses=team.pad_poses, base_poses=team.base_poses, payload_poses=team.payload_poses,
            target_payload_poses=task.target_payload_poses, payload_T_contact_frame=task.payload_T_contact_frame,
            contact_frame_T_base=task.contact_frame_T_base, in_contact=sensed.in_contact,
            contact_established=sensed.contact_established, pad_normal_force=sensed.pad_normal_force,
            pad_hold_force=scores.pad_hold_force, robot_gap=scores.robot_gap, joint_torques=team.joint_torques,
            joint_velocities=team.joint_velocities, previous_joint_velocities=team.previous_joint_velocities,
            actions=act.noisy_actions, previous_actions=act.previous_actions, payload_velocities=team.payload_velocities,
            previous_payload_velocities=team.previous_payload_velocities, active_commands=task.active_commands,
            episode_time=self.episode.episode_time, term_weights=scores.term_weights, term_windows=scores.term_windows,
            config=self.config.rewards, terms=scores.reward_terms, total=scores.reward,
        )

    def _terminate(self) -> None:
        """Drops, falls (a lost robot's excepted) and time-outs (a staggered first episode at its own limit), the
        termination penalty, and the instability detector, whose worlds end with no reward."""
        cfg, ep, scores, team = self.config, self.episode, self.reward_state, self.team
        terminations.compute_terminations(
            payload_poses=team.payload_poses, payload_rest_height=self.payload_rest_height, active_commands=self.task.active_commands,
            base_poses=team.base_poses, episode_time=ep.episode_time, config=self.termination_config,
            payload_dropped=ep.payload_dropped, robot_fallen=ep.robot_fallen, terminated=ep.terminated, truncated=ep.truncated,
            payload_roll_axis=self.payload_roll_axis, excused=self.actuation.robot_lost,  # a lost robot's fall ends nothing
        )
        wp.launch(
            _stagger_truncation_kernel, dim=self.world_count,
            inputs=[ep.episode_time, ep.stagger_limit, ep.terminated, 0.25 * cfg.control_dt], outputs=[ep.truncated], device=self.device,
        )
        rewards.apply_termination_penalty(
            terminated=ep.terminated, episode_time=ep.episode_time, episode_length=self.termination_config.episode_length,
            remaining_rate=cfg.rewards.termination_remaining_rate, term_weights=scores.term_weights, term_windows=scores.term_windows,
            terms=scores.reward_terms, total=scores.reward,
        )
        terminations.detect_unstable_worlds(
            body_q=self.state_0.body_q, body_qd=self.state_0.body_qd, body_world=self.body_world, world_origin=self.world_origin,
            config=self.termination_config, unstable=ep.unstable,
        )
        wp.launch(
            _sanitize_unstable_kernel, dim=(self.world_count, self.robot_count),
            inputs=[ep.unstable], outputs=[scores.reward, scores.reward_terms, ep.terminated, ep.truncated], device=self.device,
        )

    def _reset(self) -> None:
        """Keep the last observation and the statistics of every world (read where its episode ends now), then
        start new episodes in the worlds that ended, went unstable or were asked to reset."""
        ep, stats = self.episode, self.episode_stats
        wp.copy(self.actuation.previous_actions, self.actuation.noisy_actions)
        self._observe()
        wp.copy(self.final_observations["policy"], self.observations["policy"])
        wp.copy(self.final_observations["critic"], self.observations["critic"])
        wp.launch(
            _episode_stats_kernel, dim=self.world_count,
            inputs=[ep.payload_dropped, ep.robot_fallen, ep.unstable, ep.solver_limit_steps, ep.episode_step, ep.truncated, ep.stagger_limit],
            outputs=[stats["payload_dropped"], stats["robot_fallen"], stats["unstable"], stats["solver_iteration_limit"], ep.episode_counted],
            device=self.device,
        )
        wp.launch(
            resets.mask_from_flags_kernel, dim=self.world_count,
            inputs=[ep.terminated, ep.truncated, ep.unstable, ep.forced_reset],
            outputs=[ep.reset_mask, ep.solver_reset_mask, ep.unstable_count], device=self.device,
        )
        ep.forced_reset.zero_()
        self._reset_masked_worlds()

    def _gather(self) -> None:
        s, team = self.state_0, self.team
        state.gather_team_state(
            body_q=s.body_q, body_qd=s.body_qd, joint_q=s.joint_q, joint_qd=s.joint_qd, base_index=self.base_body,
            pad_index=self.pad_body, payload_index=self.payload_body, joint_q_start=self.joint_q_start,
            joint_qd_start=self.joint_qd_start, pad_offset=wp.transform(wp.vec3(PAD_OFFSET, 0.0, 0.0), wp.quat_identity()),
            base_poses=team.base_poses, base_velocities=team.base_velocities, pad_poses=team.pad_poses, payload_poses=team.payload_poses,
            payload_velocities=team.payload_velocities, joint_positions=team.joint_positions, joint_velocities=team.joint_velocities,
        )

    def _observe(self) -> None:
        """The actor observations (each robot's own, with noise) and the critic's, of the current state."""
        cfg, team, task = self.config, self.team, self.task
        commands.compute_contact_frame_commands(
            task.active_commands, payload_T_contact_frame=task.payload_T_contact_frame, contact_frame_commands=task.contact_frame_commands,
        )
        observations.update_held_contact_frame_poses(
            base_poses=team.base_poses, payload_poses=team.payload_poses, payload_T_contact_frame=task.payload_T_contact_frame,
            episode_step=self.episode.episode_step, config=cfg.observation, held_poses=task.held_contact_frames,
            held_world_poses=task.held_world_contact_frames, lift_start_time=cfg.timeline.lift_start_time,
        )
        observations.assemble_actor_observations(
            base_poses=team.base_poses, base_velocities=team.base_velocities, joint_positions=team.joint_positions,
            nominal_joint_positions=self.nominal_joint_positions, joint_velocities=team.joint_velocities,
            held_contact_frame_poses=task.held_contact_frames, contact_frame_commands=task.contact_frame_commands,
            episode_time=self.episode.episode_time, previous_actions=self.actuation.previous_actions, config=cfg.observation,
            observations=self.clean_actor_observations,
        )
        observations.add_observation_noise(
            self.clean_actor_observations, channel_std=self.channel_std, seed=cfg.seed + 1, step_counter=self.episode.step_counter,
            noisy_observations=self.observations["policy"],
        )
        observations.assemble_critic_observations(
            actor_observations=self.clean_actor_observations, payload_poses=team.payload_poses, target_payload_poses=task.target_payload_poses,
            payload_velocities=team.payload_velocities, critic_observations=self.observations["critic"],
            payload_state=cfg.critic_payload_state,
        )

    def _reset_masked_worlds(self) -> None:
        """New episodes in the worlds of ``episode.reset_mask``: fresh draws, contact set, state, clocks and command."""
        import newton

        cfg, dev, ep, task, arm, drawn = self.config, self.device, self.episode, self.task, self.arm_reference, self.randomized
        wp.launch(_clear_masked_kernel, dim=self.world_count, inputs=[ep.reset_mask], outputs=[ep.solver_limit_steps], device=dev)
        wp.launch(_clear_masked_kernel, dim=self.world_count, inputs=[ep.reset_mask], outputs=[ep.stagger_limit], device=dev)
        if cfg.randomize:
            randomization.sample_world_randomization(
                reset_mask=ep.reset_mask, seed=cfg.seed + 3, step_counter=ep.step_counter, config=self.randomization_config,
                payload_mass=drawn.rand_payload_mass, friction=drawn.rand_friction, payload_force=drawn.payload_force,
                payload_torque=drawn.payload_torque, link_mass_scale=drawn.link_mass_scale, base_com=drawn.base_com,
                pd_gain_scale=drawn.pd_gain_scale, base_force=drawn.base_force, base_torque=drawn.base_torque,
                initial_pose_offset=drawn.initial_pose_offset,
            )
        wp.launch(
            resets.select_contact_sets_kernel, dim=self.world_count,
            inputs=[ep.reset_mask, cfg.seed + 4, ep.step_counter, self.bank_pl_T_cf, self.bank_cf_T_base, self.bank_arm_contact,
                    self.bank_arm_ready, self.bank_arm_squeeze, self.bank_arm_lift, self.bank_squeeze_share],
            outputs=[task.payload_T_contact_frame, task.contact_frame_T_base, arm.arm_contact_pose, arm.arm_ready_pose,
                     arm.arm_squeeze_pose, arm.arm_lift_pose, arm.squeeze_share], device=dev,
        )
        if cfg.randomize and self.robot_count > 1:
            wp.launch(
                resets.clear_crowded_start_offsets_kernel, dim=self.world_count,
                inputs=[ep.reset_mask, self.payload_rest_pose, task.payload_T_contact_frame, task.contact_frame_T_base,
                        self.leg_points, self.randomization_config.start_clearance],
                outputs=[drawn.initial_pose_offset], device=dev,
            )
        if cfg.robot_loss_time is not None:
            robot_loss.choose_lost_robots(
                reset_mask=ep.reset_mask, seed=cfg.seed + 6, step_counter=ep.step_counter, loss_times=self.robot_loss_times,
                robot_count=self.robot_count, lost_robot=ep.lost_robot, robot_loss_time=ep.robot_loss_time,
            )
        self.solver.reset(self.state_0, world_mask=ep.solver_reset_mask)
        wp.launch(
            resets.reset_world_states_kernel, dim=self.world_count,
            inputs=[
                ep.reset_mask, self.payload_rest_pose, task.payload_T_contact_frame, task.contact_frame_T_base, drawn.initial_pose_offset,
                self.nominal_legs, arm.arm_ready_pose, self.root_q_start, self.joint_q_start, self.root_qd_start, self.joint_qd_start,
                self.payload_q_start, self.payload_qd_start,
            ],
            outputs=[self.state_0.joint_q, self.state_0.joint_qd], device=dev,
        )
        # Forward kinematics for the reset worlds' articulations only (other worlds keep their exact state).
        wp.launch(
            _articulation_mask_kernel, dim=self.model.articulation_count, inputs=[ep.reset_mask, self.model.articulation_world],
            outputs=[self.articulation_mask], device=dev,
        )
        newton.eval_fk(self.model, self.state_0.joint_q, self.state_0.joint_qd, self.state_0, mask=self.articulation_mask)
        wp.launch(
            resets.reset_episode_buffers_kernel, dim=self.world_count, inputs=[ep.reset_mask],
            outputs=[ep.episode_time, ep.episode_step, self.actuation.previous_actions, self.team.previous_joint_velocities], device=dev,
        )
        commands.sample_payload_commands(
            reset_mask=ep.reset_mask, seed=cfg.seed + 5, step_counter=ep.step_counter, phase=self.phase, sampling=cfg.sampling,
            commands=task.payload_commands,
        )
        self._gather()
        commands.reset_target_payload_poses(reset_mask=ep.reset_mask, payload_poses=self.team.payload_poses, target_payload_poses=task.target_payload_poses)
        commands.compute_active_commands(task.payload_commands, episode_time=ep.episode_time, timeline=cfg.timeline, active_commands=task.active_commands)
        wp.launch(
            _clear_contact_latch_kernel, dim=(self.world_count, self.robot_count), inputs=[ep.reset_mask],
            outputs=[self.sensed.contact_established, self.sensed.in_contact], device=dev,
        )


@wp.kernel
def _sanitize_unstable_kernel(
    unstable: wp.array(dtype=wp.int32),
    reward: wp.array2d(dtype=float),
    reward_terms: wp.array3d(dtype=float),
    terminated: wp.array(dtype=wp.int32),
    truncated: wp.array(dtype=wp.int32),
):
    # A world whose state went bad ends its episode with no reward: its NaNs never reach the batch.
    world, robot = wp.tid()
    if unstable[world] == 0 and wp.isfinite(reward[world, robot]):
        return
    reward[world, robot] = 0.0
    for k in range(reward_terms.shape[2]):
        reward_terms[world, robot, k] = 0.0
    terminated[world] = 1
    truncated[world] = 0


@wp.kernel
def _stagger_truncation_kernel(
    episode_time: wp.array(dtype=float), stagger_limit: wp.array(dtype=float), terminated: wp.array(dtype=wp.int32), eps: float,
    truncated: wp.array(dtype=wp.int32),
):
    # A world whose first episode is cut short (stagger_episodes) times out at its own limit, unless it ended anyway.
    world = wp.tid()
    limit = stagger_limit[world]
    if limit > 0.0 and terminated[world] == 0 and episode_time[world] >= limit - eps:
        truncated[world] = 1


@wp.kernel
def _count_solver_limit_kernel(solver_niter: wp.array(dtype=int), iterations: int, limit_steps: wp.array(dtype=float)):
    world = wp.tid()
    if solver_niter[world] >= iterations:
        limit_steps[world] = limit_steps[world] + 1.0


@wp.kernel
def _clear_masked_kernel(reset_mask: wp.array(dtype=wp.int32), values: wp.array(dtype=float)):
    world = wp.tid()
    if reset_mask[world] != 0:
        values[world] = 0.0


@wp.kernel
def _episode_stats_kernel(
    payload_dropped: wp.array(dtype=wp.int32),
    robot_fallen: wp.array2d(dtype=wp.int32),
    unstable: wp.array(dtype=wp.int32),
    solver_limit_steps: wp.array(dtype=float),
    episode_step: wp.array(dtype=wp.int32),
    truncated: wp.array(dtype=wp.int32),
    stagger_limit: wp.array(dtype=float),
    dropped_out: wp.array(dtype=float),
    fallen_out: wp.array(dtype=float),
    unstable_out: wp.array(dtype=float),
    solver_limit_out: wp.array(dtype=float),
    counted_out: wp.array(dtype=wp.int32),
):
    world = wp.tid()
    # A first episode cut short on purpose (stagger_episodes) says nothing about the policy: not counted.
    counted_out[world] = wp.where(truncated[world] != 0 and stagger_limit[world] > 0.0, 0, 1)
    dropped_out[world] = wp.where(payload_dropped[world] != 0, 1.0, 0.0)
    any_fallen = float(0.0)
    for robot in range(robot_fallen.shape[1]):
        if robot_fallen[world, robot] != 0:
            any_fallen = 1.0
    fallen_out[world] = any_fallen
    unstable_out[world] = wp.where(unstable[world] != 0, 1.0, 0.0)
    # Share of the episode's control steps at which the solver stopped at its iteration limit (not converged).
    solver_limit_out[world] = solver_limit_steps[world] / float(wp.max(episode_step[world], 1))


@wp.kernel
def _clear_contact_latch_kernel(reset_mask: wp.array(dtype=wp.int32), contact_established: wp.array2d(dtype=wp.int32), in_contact: wp.array2d(dtype=wp.int32)):
    world, robot = wp.tid()
    if reset_mask[world] != 0:
        contact_established[world, robot] = 0
        in_contact[world, robot] = 0


@wp.kernel
def _articulation_mask_kernel(reset_mask: wp.array(dtype=wp.int32), articulation_world: wp.array(dtype=wp.int32), mask: wp.array(dtype=wp.bool)):
    articulation = wp.tid()
    world = articulation_world[articulation]
    mask[articulation] = world >= 0 and reset_mask[world] != 0


@wp.kernel
def _robot_collision_kernel(
    force_matrix: wp.array2d(dtype=wp.vec3),
    pair_mask: wp.array2d(dtype=wp.int32),
    row_world: wp.array(dtype=wp.int32),
    row_robot: wp.array(dtype=wp.int32),
    column_robot: wp.array2d(dtype=wp.int32),
    robot_lost: wp.array2d(dtype=wp.int32),
    threshold: float,
    robot_collision: wp.array(dtype=wp.int32),
):
    row, column = wp.tid()
    if pair_mask[row, column] == 0:
        return
    world = row_world[row]
    # A lost robot's contacts (robot_loss_time) are no failure of the team: it stands where it let go.
    if robot_lost[world, row_robot[row]] != 0 or robot_lost[world, column_robot[row, column]] != 0:
        return
    if wp.length(force_matrix[row, column]) > threshold:
        robot_collision[world] = 1
