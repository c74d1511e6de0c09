"""The low-level locomotion environment: ``world_count`` Go2 + arm robots on flat ground, velocity tracking.

One robot per world (``agent_count == 1``), 50 Hz policy, 4 MuJoCo-Warp substeps at 200 Hz, joint PD in the
solver. The policy's 12 actions set the leg targets ``q* = q_nominal + 0.25 a``; the arm follows slowly moving
random targets and the pad is pushed by random forces, so the legs learn to stay up whatever the high level
later does with the arm. Observations, rewards, commands and episode ends are the kernels of
:mod:`decplm.kernels.locomotion`.

:meth:`LocomotionEnv.step` makes no host synchronisation and allocates nothing: after a first eager step it is
captured as a graph (a CUDA graph on the GPU, Warp's CPU graph on the CPU) and replayed. Worlds that end
(fall, time out, or a non-finite / exploding state) are reset inside the step, masked, without touching the
other worlds. Friction and base mass are randomized per world when the environment is built (Isaac Lab's
"startup" events); :meth:`LocomotionEnv.randomize_dynamics` draws them again.

:meth:`LocomotionEnv.state_dict` keeps the episodes in progress as host values, and
:meth:`LocomotionEnv.load_state_dict` continues them exactly in another env built with the same config (a resumed
``decplm train locomotion`` run does).
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import asdict, dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import warp as wp

from decplm.errors import DecplmError
from decplm.kernels import locomotion as L
from decplm.kernels.actuation import estimate_pd_torques
from decplm.kernels.observations import add_observation_noise
from decplm.kernels.state import gather_body_poses, gather_body_velocities, gather_joint_values
from decplm.kernels.terminations import TerminationConfig, detect_unstable_worlds
from decplm.sim import saved_state
from decplm.sim.grouped_state import GroupedState
from decplm.sim.locomotion_state import (
    STATE_GROUPS,
    ActuationState,
    DisturbanceState,
    EpisodeState,
    RewardState,
    RobotState,
)
from decplm.sim.scene import SolverConfig, default_device, import_usd_template, replicate_worlds
from decplm.usd.robot import ARM_FOLDED, JOINT_NAMES, LEG_NAMES, RobotConfig, nominal_joint_angles


@dataclass(frozen=True)
class ObservationNoiseConfig:
    """Observation noise as Isaac Lab's uniform half-ranges; applied as Gaussian noise of the same variance
    (std = half-range / √3), with the existing seeded noise kernel."""

    enabled: bool = True
    """Add noise to the actor observation (the critic's stays clean)."""
    base_lin_vel: float = 0.1
    """Half-range [m/s]."""
    base_ang_vel: float = 0.2
    """Half-range [rad/s]."""
    projected_gravity: float = 0.05
    """Half-range [-]."""
    velocity_command: float = 0.0
    """Half-range [m/s, rad/s]; the command is known."""
    leg_joint_pos: float = 0.01
    """Half-range [rad]."""
    leg_joint_vel: float = 1.5
    """Half-range [rad/s]."""
    last_leg_action: float = 0.0
    """Half-range [-]; the policy knows its action."""
    arm_joint_pos: float = 0.01
    """Half-range [rad]."""

    def channel_std(self) -> np.ndarray:
        """``(54,)`` float32 standard deviation per actor channel (zeros when disabled)."""
        std = np.zeros(L.OBSERVATION_SIZE, dtype=np.float32)
        if self.enabled:
            start = 0
            for name, size in L.OBSERVATION_FIELDS:
                std[start : start + size] = getattr(self, name) / math.sqrt(3.0)
                start += size
        return std


@dataclass(frozen=True)
class DynamicsRandomizationConfig:
    """Per-world dynamics drawn when the environment is built (and by ``randomize_dynamics``)."""

    friction_range: tuple[float, float] = (0.4, 1.0)
    """Friction coefficient [-] of every robot shape, per world (the ground's is the range's low end, and
    MuJoCo takes the larger of a pair, so the robot's value is the contact's)."""
    base_mass_offset_range: tuple[float, float] = (-1.0, 3.0)
    """Mass [kg] added to the trunk, per world (Isaac Lab Go2: U(−1, 3)); its inertia scales with it."""


@dataclass(frozen=True)
class LocomotionEnvConfig:
    """Everything the locomotion environment needs; defaults follow Isaac Lab's Go2 flat task."""

    world_count: int = 4096
    """Worlds simulated in parallel."""
    seed: int = 0
    """Seed of every random stream (commands, resets, disturbances, noise, dynamics)."""
    control_dt: float = 0.02
    """Policy step [s] (50 Hz)."""
    substeps: int = 4
    """Physics steps per policy step (200 Hz); even, so Newton's state pair swaps back every step."""
    action_scale: float = 0.25
    """Leg target offset [rad] per action unit (Isaac Lab Go2)."""
    action_clip: float = 100.0
    """Actions are clipped to ±this before scaling (rsl_rl's clip_actions default)."""
    arm_preset: str = "sim"
    """Arm actuator preset of the authored robot (``sim`` or ``d1``)."""
    initial_position_range: float = 0.5
    """Half-range [m] of the base's initial x and y."""
    initial_yaw_range: float = math.pi
    """Half-range [rad] of the base's initial yaw."""
    initial_joint_noise: float = 0.05
    """Half-range [rad] of the leg joints' initial offsets from nominal."""
    initial_base_clearance: float = 0.01
    """Height [m] above the nominal standing height at which a robot starts (it settles onto its feet)."""
    rewards: L.LocomotionRewardConfig = field(default_factory=L.LocomotionRewardConfig)
    """Reward weights and parameters."""
    commands: L.VelocityCommandConfig = field(default_factory=L.VelocityCommandConfig)
    """Velocity command sampling."""
    arm: L.ArmDisturbanceConfig = field(default_factory=L.ArmDisturbanceConfig)
    """Random arm motion."""
    pushes: L.PushConfig = field(default_factory=L.PushConfig)
    """Random pad forces and base kicks."""
    pinch_load: L.PinchLoadConfig = field(default_factory=L.PinchLoadConfig)
    """A pinch's steady load on the pad in a share of episodes (off by default)."""
    terminations: L.LocomotionTerminationConfig = field(default_factory=L.LocomotionTerminationConfig)
    """Episode ends."""
    feet: L.FootGeometry = field(default_factory=L.FootGeometry)
    """Foot contact geometry."""
    noise: ObservationNoiseConfig = field(default_factory=ObservationNoiseConfig)
    """Actor observation noise."""
    dynamics: DynamicsRandomizationConfig = field(default_factory=DynamicsRandomizationConfig)
    """Per-world friction and base mass."""
    solver: SolverConfig = field(
        default_factory=lambda: SolverConfig(
            cone="pyramidal", impratio=1.0, iterations=10, ls_iterations=20, enable_multiccd=False, njmax=160, nconmax=48
        )
    )
    """MuJoCo-Warp settings for feet on a plane: Isaac Lab's MuJoCo-Warp Go2 choices (pyramidal cone, impratio 1,
    20 line-search iterations; facts §3.2), one contact per pair. 2.8x faster on the CPU than the pinch scene's
    elliptic cone with impratio 100, which also ran out of iterations here."""
    capture_graph: bool = True
    """Capture ``step`` as a graph after a first eager step (CUDA graph on the GPU, CPU graph on the CPU)."""
    unstable_speed: float = 50.0
    """Body speed [m/s or rad/s] beyond which a world counts as exploding and is reset."""

    def __post_init__(self) -> None:
        if self.world_count < 1:
            raise DecplmError(f"world_count must be at least 1, got {self.world_count}")
        if self.substeps < 2 or self.substeps % 2:
            raise DecplmError(f"substeps must be even and >= 2, got {self.substeps}")

    @property
    def physics_dt(self) -> float:
        """Physics step [s]."""
        return self.control_dt / self.substeps

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly nested dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LocomotionEnvConfig:
        """Inverse of :meth:`to_dict` (missing keys keep their defaults)."""
        return _from_dict(cls, data)


def _from_dict(cls, data: dict[str, Any]):
    kwargs = {}
    for f in fields(cls):
        if f.name not in data:
            continue
        value = data[f.name]
        default = getattr(cls(), f.name) if cls is not LocomotionEnvConfig else getattr(LocomotionEnvConfig(world_count=1), f.name)
        if is_dataclass(default) and isinstance(value, dict):
            value = _from_dict(type(default), value)
        elif isinstance(default, tuple) and isinstance(value, list):
            value = tuple(value)
        kwargs[f.name] = value
    return cls(**kwargs)


def _seeds(seed: int) -> dict[str, int]:
    # One seed per random stream family, so no two kernels ever draw the same numbers.
    names = ("commands", "reset", "arm", "pushes", "noise", "pinch")  # new families go last: the others keep their seeds
    return {name: (seed * 7919 + 104729 * (k + 1)) % (2**31 - 1) for k, name in enumerate(names)}


STATE_FORMAT = 1
"""Layout version of :meth:`LocomotionEnv.state_dict` (:meth:`LocomotionEnv.load_state_dict` reads this one only)."""
UNSAVED_BUFFERS = frozenset({
    # The step's input (the caller writes the actions before each step) and what every step writes before anything
    # reads it: the last step's outputs (leg targets, applied pad forces, PD torques, touch-downs, rewards, the
    # unstable flags, terminations and the reset masks, fk_mask being a view of solver_reset_mask).
    "actions", "leg_targets", "applied_pad_forces", "leg_torques", "first_contact", "reward", "reward_terms", "unstable",
    "terminated", "truncated", "reset_mask", "solver_reset_mask", "fk_mask",
    # What LocomotionEnv.load_state_dict derives again: the robot's state (gathered from Newton's) and the last
    # control step's joint velocities (every step ends with them a copy of the gathered ones).
    "base_poses", "base_velocities", "joint_positions", "joint_velocities", "previous_joint_velocities",
})
"""Buffers of the grouped state (:data:`~decplm.sim.locomotion_state.STATE_GROUPS`) that :meth:`LocomotionEnv.state_dict`
leaves out. The rest carry from one step to the next (foot contacts, which the observation reads, and air times; last
actions and commands; the disturbances; the running tracking errors; the episode clock and the random streams'
``step_counter``) or are the constant zeros the step reads (``no_push``, ``no_reset``)."""


class LocomotionEnv(GroupedState):
    """``world_count`` single-robot worlds for the low-level policy; implements :class:`~decplm.sim.torch_bridge.WarpEnv`.

    Args:
        config: environment configuration.
        device: Warp device (default: CUDA if present, else CPU).

    Its buffers are grouped by what they hold (:data:`decplm.sim.locomotion_state.STATE_GROUPS`: ``robot``,
    ``actuation``, ``disturbances``, ``reward_state``, ``episode``), and :meth:`step` runs the stages over them. Every
    buffer can also be read by its own name (``env.actions`` is ``env.actuation.actions``).

    Attributes:
        actions: ``(world, 1, 12)`` float, written by the caller before :meth:`step`.
        observations: ``"policy"`` ``(world, 1, 54)`` (with noise), ``"critic"`` ``(world, 1, 59)``.
        final_observations: same groups, the last observation of worlds that ended in the last step.
        reward: ``(world, 1)`` float; reward_terms ``(world, 1, term)``, names in :attr:`reward_term_names`.
        terminated, truncated: ``(world,)`` bool.
        commands: ``(world, 1)`` vec3 active velocity commands.
        episode_stats: ``fell``, ``lin_vel_error`` [m/s], ``ang_vel_error`` [rad/s], ``steps``, ``(world,)``.
    """

    state_groups = STATE_GROUPS
    agent_count = 1
    action_size = L.ACTION_SIZE
    reward_term_names = L.TERM_NAMES
    observation_fields: ClassVar[dict[str, tuple[tuple[str, int], ...]]] = {"policy": L.OBSERVATION_FIELDS, "critic": L.CRITIC_FIELDS}

    def __init__(self, config: LocomotionEnvConfig = LocomotionEnvConfig(), device: str | None = None):
        import newton

        self.config = config
        self.device = wp.get_device(device or default_device())
        self.world_count = world_count = config.world_count
        self._seeds = _seeds(config.seed)

        # -- model ---------------------------------------------------------------------------------------
        robot_config = RobotConfig(arm_preset=config.arm_preset)
        with tempfile.TemporaryDirectory() as folder:
            from decplm.usd.robot import write_robot_usd

            template = import_usd_template(write_robot_usd(Path(folder) / "robot.usda", robot_config))
        # The ground's friction is the range's low end: MuJoCo takes a pair's larger value, so the feet's
        # per-world randomized friction decides the foot-ground contact.
        ground = replace(config.solver, ground_friction=config.dynamics.friction_range[0])
        self.model, self.solver, _ = replicate_worlds(template, world_count, self.device, ground)
        model = self.model
        self._layout_indices(template)
        self.standing_height = float(np.array(template.joint_q)[2])

        self._host_rng = np.random.default_rng(config.seed)
        self._dynamics_draws: dict[str, np.ndarray] = {}
        self._nominal_body_mass = model.body_mass.numpy().copy()
        self._nominal_body_inertia = model.body_inertia.numpy().copy()
        self._write_dynamics()
        self._notify_dynamics_written()
        self.state_0, self.state_1 = model.state(), model.state()
        self.control = model.control()
        newton.eval_fk(model, model.joint_q, model.joint_qd, self.state_0)

        # -- constants -------------------------------------------------------------------------------------
        dev = self.device
        nominal = nominal_joint_angles(ARM_FOLDED).astype(np.float32)
        self.nominal_joint_positions = wp.array(nominal, dtype=float, device=dev)
        dof = self._joint_qd_local
        ke, kd, limit = (a.numpy()[dof[:12]] for a in (model.joint_target_ke, model.joint_target_kd, model.joint_effort_limit))
        # Per (world, robot, leg joint), as the PLM env's gains are, for the one torque estimate both use.
        per_leg = lambda values: wp.array(np.broadcast_to(values, (world_count, 1, 12)).astype(np.float32), dtype=float, device=dev)
        self.leg_stiffness, self.leg_damping, self.leg_effort_limit = per_leg(ke), per_leg(kd), per_leg(limit)
        lower, upper = model.joint_limit_lower.numpy()[dof[12:]], model.joint_limit_upper.numpy()[dof[12:]]
        self.arm_nominal = wp.array(nominal[12:], dtype=float, device=dev)
        self.arm_lower = wp.array(lower, dtype=float, device=dev)
        self.arm_upper = wp.array(upper, dtype=float, device=dev)
        self.pinch_arm_pose = wp.array(np.asarray(config.pinch_load.arm_pose, dtype=np.float32), dtype=float, device=dev)
        self.reward_weights = wp.array(config.rewards.weights(), dtype=float, device=dev)
        self.command_parameters = wp.array(config.commands.parameters(config.control_dt), dtype=float, device=dev)
        self.noise_std = wp.array(config.noise.channel_std(), dtype=float, device=dev)
        self.world_origin = wp.zeros(world_count, dtype=wp.vec3, device=dev)
        self._unstable_config = TerminationConfig(max_body_speed=config.unstable_speed, max_body_distance=1.0e4)

        # -- buffers (made once) ---------------------------------------------------------------------------
        W, R = world_count, 1
        z = lambda shape, dtype=float: wp.zeros(shape, dtype=dtype, device=dev)
        self.robot = RobotState(
            base_poses=z((W, R), wp.transform), base_velocities=z((W, R), wp.spatial_vector),
            joint_positions=z((W, R, 18)), joint_velocities=z((W, R, 18)), previous_joint_velocities=z((W, R, 18)),
            leg_torques=z((W, R, 12)), foot_contact=z((W, R, 4), wp.int32), air_time=z((W, R, 4)),
            last_air_time=z((W, R, 4)), first_contact=z((W, R, 4), wp.int32),
        )
        self.actuation = ActuationState(
            actions=z((W, R, L.ACTION_SIZE)), last_actions=z((W, R, L.ACTION_SIZE)), leg_targets=z((W, R, 12)),
            commands=z((W, R), wp.vec3),
        )
        self.disturbances = DisturbanceState(
            arm_goals=z((W, R, 6)), arm_targets=z((W, R, 6)), pad_forces=z((W, R), wp.vec3),
            applied_pad_forces=z((W, R), wp.vec3), pinch_loaded=z((W, R), wp.int32), pinch_goals=z((W, R, 6)),
            pinch_targets=z((W, R, 6)), pinch_load=z((W, R), wp.vec3), pinch_load_scale=z((W, R)),
            push_velocities=z((W, R), wp.vec3), no_push=z((W, R), wp.vec3),
        )
        self.reward_state = RewardState(
            reward=z((W, R)), reward_terms=z((W, R, L.TERM_COUNT)), lin_vel_error_sum=z((W, R)),
            ang_vel_error_sum=z((W, R)),
        )
        self.episode = EpisodeState(
            episode_step=z(W, wp.int32), step_counter=z(1, wp.int32), unstable=z(W, wp.int32),
            terminated=z(W, wp.bool), truncated=z(W, wp.bool), reset_mask=z(W, wp.int32), no_reset=z(W, wp.int32),
            solver_reset_mask=(solver_reset_mask := z(W + 1, wp.bool)), fk_mask=solver_reset_mask[:W],
        )
        self.clean_policy_observations = z((W, R, L.OBSERVATION_SIZE))
        self.observations = {"policy": z((W, R, L.OBSERVATION_SIZE)), "critic": z((W, R, L.CRITIC_SIZE))}
        self.final_observations = {"policy": z((W, R, L.OBSERVATION_SIZE)), "critic": z((W, R, L.CRITIC_SIZE))}
        self.episode_stats = {name: z(W) for name in ("fell", "lin_vel_error", "ang_vel_error", "steps")}
        self._graph = None
        self._stepped = False

    # -- layout ------------------------------------------------------------------------------------------

    def _layout_indices(self, template) -> None:
        W = self.world_count
        labels = list(template.body_label)
        bodies = template.body_count
        local = {label: i for i, label in enumerate(labels)}
        world = np.arange(W)[:, None]
        as_wp = lambda a: wp.array(np.ascontiguousarray(a, dtype=np.int32), dtype=wp.int32, device=self.device)
        base = local["/Robot/base"]
        self.base_body = as_wp(world * bodies + base)
        self.pad_body = as_wp(world * bodies + local["/Robot/arm_link6"])
        calves = np.array([local[f"/Robot/{leg}_calf"] for leg in LEG_NAMES])
        self.foot_body = as_wp((world * bodies + calves[None, :]).reshape(W, 1, 4))
        joint_labels = {label: i for i, label in enumerate(template.joint_label)}
        q_start, qd_start = np.array(template.joint_q_start), np.array(template.joint_qd_start)
        ids = np.array([joint_labels[f"/Robot/joints/{name}"] for name in JOINT_NAMES])
        q_local, qd_local = q_start[ids], qd_start[ids]
        if not (np.array_equal(q_local, q_local[0] + np.arange(18)) and np.array_equal(qd_local, qd_local[0] + np.arange(18))):
            raise DecplmError("the robot's 18 joint coordinates are not contiguous in Newton's joint arrays")
        self._joint_qd_local = qd_local
        root = int(np.flatnonzero(np.array(template.joint_child) == base)[0])
        coords, dofs = template.joint_coord_count, template.joint_dof_count
        self.joint_q_start = as_wp(world * coords + q_local[0])
        self.joint_qd_start = as_wp(world * dofs + qd_local[0])
        self.root_q_start = as_wp(world * coords + q_start[root])
        self.root_qd_start = as_wp(world * dofs + qd_start[root])
        shape_labels = {label: i for i, label in enumerate(template.shape_label)}
        trunk = shape_labels["/Robot/base/trunk"]
        transform = np.array(template.shape_transform[trunk], dtype=np.float32)
        self.trunk_offset = wp.transform(wp.vec3(*transform[:3]), wp.quat(*transform[3:]))
        self.trunk_half_extents = tuple(float(v) for v in template.shape_scale[trunk])
        self._shapes_per_world = template.shape_count
        self._bodies_per_world = bodies
        self._base_local = base

    # -- dynamics randomization (host side, outside the step) -------------------------------------------------

    def _write_dynamics(self, friction: np.ndarray | None = None, base_mass_offset: np.ndarray | None = None) -> None:
        """Each world's friction [-] and base mass offset [kg] into the model: drawn from the host RNG (friction, then
        offset), or the ones given (a restored state's); the caller notifies the solver
        (:meth:`_notify_dynamics_written`). What it wrote is kept for :meth:`state_dict`.

        Args:
            friction: ``(world,)`` float32 friction coefficient of every robot shape, or None to draw it.
            base_mass_offset: ``(world,)`` float64 mass added to the trunk [kg], or None to draw it.
        """
        W, d = self.world_count, self.config.dynamics
        if friction is None:
            friction = self._host_rng.uniform(*d.friction_range, size=W).astype(np.float32)
        if base_mass_offset is None:
            base_mass_offset = self._host_rng.uniform(*d.base_mass_offset_range, size=W)
        friction, offset = np.array(friction, dtype=np.float32), np.array(base_mass_offset, dtype=np.float64)
        mu = self.model.shape_material_mu.numpy()
        robot_shapes = W * self._shapes_per_world  # replicated shapes come first, the ground plane last
        mu[:robot_shapes] = np.repeat(friction, self._shapes_per_world)
        self.model.shape_material_mu.assign(mu)
        mass = self._nominal_body_mass.copy()
        inertia = self._nominal_body_inertia.copy()
        base = np.arange(W) * self._bodies_per_world + self._base_local
        scale = (mass[base] + offset) / mass[base]
        mass[base] *= scale
        inertia[base] *= scale[:, None, None]
        self.model.body_mass.assign(mass.astype(np.float32))
        self.model.body_inv_mass.assign((1.0 / mass).astype(np.float32))
        self.model.body_inertia.assign(inertia.astype(np.float32))
        self.model.body_inv_inertia.assign(np.linalg.inv(inertia).astype(np.float32))
        self.friction = friction
        self.base_mass_offset = offset.astype(np.float32)
        self._dynamics_draws = {"friction": friction.copy(), "base_mass_offset": offset.copy()}

    def _notify_dynamics_written(self) -> None:
        """After :meth:`_write_dynamics`: MuJoCo-Warp re-derives its constants from the model's friction and masses."""
        import newton

        self.solver.notify_model_changed(newton.ModelFlags.SHAPE_PROPERTIES | newton.ModelFlags.BODY_INERTIAL_PROPERTIES)

    def randomize_dynamics(self) -> None:
        """Draw new per-world friction and base mass (host work; call between rollouts, not inside a graph)."""
        self._write_dynamics()
        self._notify_dynamics_written()

    def set_command_config(self, commands: L.VelocityCommandConfig) -> None:
        """Change the command distribution in place (a captured graph stays valid); takes effect at the next draw
        (:meth:`state_dict` keeps it)."""
        self.command_parameters.assign(commands.parameters(self.config.control_dt))

    # -- saving and restoring (host side, between steps) -------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """The episodes in progress, as :meth:`decplm.sim.plm_env.PLMEnv.state_dict` saves its own: what an env built
        with the same config needs to continue them exactly (:meth:`load_state_dict`), as NumPy arrays and plain values,
        taken between steps.

        Besides what every grouped env carries (:func:`decplm.sim.saved_state.carried_arrays`: the grouped state but
        :data:`UNSAVED_BUFFERS`, Newton's joint coordinates and velocities, MuJoCo-Warp's carried arrays), it holds
        what the model's randomized dynamics were last written from (``dynamics``: each world's friction and base mass
        offset); what the host sets between steps (the command distribution of :meth:`set_command_config`) and the
        host RNG :meth:`randomize_dynamics` draws from (``host_rng``, its bit generator's state); and the env's
        signature (world count, arm preset, model sizes), which :meth:`load_state_dict` checks. The kernels' random
        streams are counter-based: ``step_counter`` is their state. About 0.6 kB a world
        (``tests/test_locomotion_env.py`` bounds it).
        """
        return {
            "format": STATE_FORMAT,
            "signature": self._state_signature(),
            **saved_state.host_copies(self._saved_arrays()),
            "dynamics": {name: value.copy() for name, value in self._dynamics_draws.items()},
            "host_rng": self._host_rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state_dict`'s state: restore it, re-write the model's randomized dynamics from it
        (MuJoCo-Warp re-derives its constants as after :meth:`randomize_dynamics`), clear Newton's applied body forces,
        and derive the bodies (forward kinematics), the robot's state and the observations again, so that
        ``observations`` are the saved env's. The last step's outputs (reward, terminations, final observations,
        episode statistics) are not restored: the next step writes them. A host call between steps; a captured graph
        stays valid (every array is written in place). The state is checked whole before anything is written: a
        refused one changes nothing.

        Raises:
            DecplmError: the state is of another layout version, or for another env (world count, arm preset, model
                sizes, buffer shapes, another host RNG): the message names what differs.
        """
        import newton

        self._check_state(state)
        self._host_rng.bit_generator.state = state["host_rng"]
        # The model before the solver's data: the notification may work in that data.
        dynamics = state["dynamics"]
        self._write_dynamics(dynamics["friction"], dynamics["base_mass_offset"])
        self._notify_dynamics_written()
        saved_state.assign_arrays(self._saved_arrays(), state)
        # Every body's applied force is zero but the pad's, which the next step's act stage writes before the solver
        # reads it (in both states).
        for newton_state in (self.state_0, self.state_1):
            newton_state.body_f.zero_()
        newton.eval_fk(self.model, self.state_0.joint_q, self.state_0.joint_qd, self.state_0)
        self._observe()

    def _state_signature(self) -> dict[str, Any]:
        """What an env state must have been saved from: world count, arm preset, model sizes."""
        return {"world_count": int(self.world_count), "arm_preset": str(self.config.arm_preset), **saved_state.model_sizes(self.model)}

    def _saved_arrays(self) -> dict[str, dict[str, wp.array]]:
        """Part of the state → name → the device array it saves: each state group's buffers but
        :data:`UNSAVED_BUFFERS` (part ``"<group>"``), ``"newton"``, ``"solver"`` and ``"host_set"``."""
        parts = saved_state.carried_arrays(self, UNSAVED_BUFFERS)
        parts["host_set"] = {"command_parameters": self.command_parameters}
        return parts

    def _check_state(self, state: Any) -> None:
        """Raise :class:`DecplmError` naming every way ``state`` does not fit this env."""
        W = self.world_count
        layouts = {
            **saved_state.array_layouts(self._saved_arrays()),
            "dynamics.friction": ((W,), np.dtype(np.float32)), "dynamics.base_mass_offset": ((W,), np.dtype(np.float64)),
        }
        problems = saved_state.check_state(state, kind="LocomotionEnv", state_format=STATE_FORMAT, signature=self._state_signature(),
                               layouts=layouts, keys=("dynamics", "host_rng"))
        probe = type(self._host_rng.bit_generator)()
        try:  # on a generator of its own: a refused state leaves this env's as it was
            probe.state = state["host_rng"]
        except (TypeError, ValueError, KeyError) as error:
            problems.append(f"host_rng: saved {state['host_rng']!r} ({error}), this env draws from {type(probe).__name__}")
        saved_state.refuse(problems)

    # -- the step ----------------------------------------------------------------------------------------

    def _gather(self) -> None:
        s = self.state_0
        gather_body_poses(s.body_q, self.base_body, self.robot.base_poses)
        gather_body_velocities(s.body_qd, self.base_body, self.robot.base_velocities)
        gather_joint_values(s.joint_q, self.joint_q_start, self.robot.joint_positions)
        gather_joint_values(s.joint_qd, self.joint_qd_start, self.robot.joint_velocities)

    def _assemble(self, policy: wp.array, critic: wp.array) -> None:
        L.assemble_locomotion_observations(
            base_poses=self.robot.base_poses, base_velocities=self.robot.base_velocities, joint_positions=self.robot.joint_positions,
            joint_velocities=self.robot.joint_velocities, nominal_joint_positions=self.nominal_joint_positions, commands=self.actuation.commands,
            last_actions=self.actuation.last_actions, foot_contact=self.robot.foot_contact, observations=policy, critic_observations=critic,
        )

    def _reset_phase(self, advance_others: bool = True) -> None:
        """Resets the worlds flagged in ``reset_mask`` and prepares everything the next step reads.

        Args:
            advance_others: also advance the disturbances of the other worlds (the in-step call); False for a
                host-side masked reset between steps, which must leave the other worlds exactly as they were.
        """
        import newton

        c, seeds, s = self.config, self._seeds, self.state_0
        L.reset_robot_states(
            reset_mask=self.episode.reset_mask, nominal_joint_positions=self.nominal_joint_positions,
            base_height=self.standing_height + c.initial_base_clearance, position_range=c.initial_position_range,
            yaw_range=c.initial_yaw_range, joint_position_noise=c.initial_joint_noise, seed=seeds["reset"], step_counter=self.episode.step_counter,
            root_q_start=self.root_q_start, root_qd_start=self.root_qd_start, joint_q_start=self.joint_q_start,
            joint_qd_start=self.joint_qd_start, joint_q=s.joint_q, joint_qd=s.joint_qd,
        )
        # Clears MuJoCo's warm start and applied forces of the reset worlds only (joint state is ours).
        self.solver.reset(s, world_mask=self.episode.solver_reset_mask, flags=newton.StateFlags(0))
        newton.eval_fk(self.model, s.joint_q, s.joint_qd, s, mask=self.episode.fk_mask)
        L.reset_foot_state(self.episode.reset_mask, self.robot.air_time, self.robot.last_air_time, self.robot.first_contact)
        L.update_last_actions(self.actuation.actions, self.episode.reset_mask, self.actuation.last_actions)
        L.sample_velocity_commands(self.episode.reset_mask, self.episode.episode_step, self.command_parameters, seeds["commands"], self.episode.step_counter, self.actuation.commands)
        L.update_arm_disturbance(
            reset_mask=self.episode.reset_mask, arm_nominal=self.arm_nominal, arm_lower=self.arm_lower, arm_upper=self.arm_upper,
            config=c.arm, dt=c.control_dt, seed=seeds["arm"], step_counter=self.episode.step_counter,
            arm_goals=self.disturbances.arm_goals, arm_targets=self.disturbances.arm_targets, advance_others=advance_others,
        )
        L.update_pinch_load(
            reset_mask=self.episode.reset_mask, arm_nominal=self.arm_nominal, arm_lower=self.arm_lower, arm_upper=self.arm_upper,
            pose=self.pinch_arm_pose, config=c.pinch_load, arm_config=c.arm, dt=c.control_dt, seed=seeds["pinch"],
            step_counter=self.episode.step_counter, loaded=self.disturbances.pinch_loaded, goals=self.disturbances.pinch_goals, load=self.disturbances.pinch_load,
            scale=self.disturbances.pinch_load_scale, targets=self.disturbances.pinch_targets, arm_targets=self.disturbances.arm_targets, advance_others=advance_others,
        )
        L.update_pushes(
            reset_mask=self.episode.reset_mask, config=c.pushes, dt=c.control_dt, seed=seeds["pushes"], step_counter=self.episode.step_counter,
            pad_forces=self.disturbances.pad_forces, push_velocities=self.disturbances.push_velocities, advance_others=advance_others,
        )
        self._observe()

    def _observe(self) -> None:
        """The robot's state gathered from Newton's, and the observations of it, the actor's with this step's noise
        (the end of every reset phase, and of :meth:`load_state_dict`)."""
        self._gather()
        wp.copy(self.robot.previous_joint_velocities, self.robot.joint_velocities)
        self._assemble(self.clean_policy_observations, self.observations["critic"])
        add_observation_noise(
            self.clean_policy_observations, channel_std=self.noise_std, seed=self._seeds["noise"], step_counter=self.episode.step_counter,
            noisy_observations=self.observations["policy"],
        )

    def _step_body(self) -> None:
        """One policy step, as its stages: act, simulate, sense, reward, terminate, then reset and observe."""
        self._act()
        self._simulate()
        self._sense()
        self._reward()
        self._terminate()
        self._assemble(self.final_observations["policy"], self.final_observations["critic"])
        self._reset_phase()

    def _act(self) -> None:
        """Actions → leg targets (and the arm's disturbance targets) into the solver's control; the pad's
        disturbance force and push into both states' ``body_f`` / ``joint_qd``."""
        c = self.config
        L.apply_locomotion_actions(
            actions=self.actuation.actions, arm_targets=self.disturbances.arm_targets, nominal_joint_positions=self.nominal_joint_positions,
            action_scale=c.action_scale, action_clip=c.action_clip, joint_q_start=self.joint_q_start,
            leg_targets=self.actuation.leg_targets, joint_target_q=self.control.joint_target_q,
        )
        L.compose_pad_forces(
            pad_forces=self.disturbances.pad_forces, load=self.disturbances.pinch_load, scale=self.disturbances.pinch_load_scale, base_poses=self.robot.base_poses,
            applied=self.disturbances.applied_pad_forces,
        )
        pad = self.disturbances.applied_pad_forces
        L.apply_pushes(pad, self.disturbances.push_velocities, self.pad_body, self.root_qd_start, body_f=self.state_0.body_f, joint_qd=self.state_0.joint_qd)
        L.apply_pushes(pad, self.disturbances.no_push, self.pad_body, self.root_qd_start, body_f=self.state_1.body_f, joint_qd=self.state_1.joint_qd)

    def _simulate(self) -> None:
        """``substeps`` physics steps (the joint PD inside the solver)."""
        c = self.config
        for _ in range(c.substeps):
            self.solver.step(self.state_0, self.state_1, self.control, None, c.physics_dt)
            self.state_0, self.state_1 = self.state_1, self.state_0
        L.advance_step_counter(self.episode.step_counter)

    def _sense(self) -> None:
        """The robot state gathered from Newton's, foot contacts and air times, and the PD torques the legs applied."""
        c = self.config
        self._gather()
        L.update_foot_contacts(
            body_q=self.state_0.body_q, foot_body=self.foot_body, geometry=c.feet, dt=c.control_dt,
            foot_contact=self.robot.foot_contact, air_time=self.robot.air_time, last_air_time=self.robot.last_air_time, first_contact=self.robot.first_contact,
        )
        estimate_pd_torques(
            joint_targets=self.actuation.leg_targets, joint_positions=self.robot.joint_positions, joint_velocities=self.robot.joint_velocities,
            stiffness=self.leg_stiffness, damping=self.leg_damping, effort_limit=self.leg_effort_limit, torques=self.robot.leg_torques,
        )

    def _reward(self) -> None:
        """Every reward term, weighted and summed, and the episode's running tracking errors."""
        c = self.config
        L.compute_locomotion_reward_terms(
            base_poses=self.robot.base_poses, base_velocities=self.robot.base_velocities, commands=self.actuation.commands,
            joint_velocities=self.robot.joint_velocities, previous_joint_velocities=self.robot.previous_joint_velocities,
            leg_torques=self.robot.leg_torques, actions=self.actuation.actions, last_actions=self.actuation.last_actions, last_air_time=self.robot.last_air_time,
            first_contact=self.robot.first_contact, foot_contact=self.robot.foot_contact, joint_positions=self.robot.joint_positions,
            nominal_joint_positions=self.nominal_joint_positions, weights=self.reward_weights, config=c.rewards, dt=c.control_dt,
            terms=self.reward_state.reward_terms, total=self.reward_state.reward, lin_vel_error_sum=self.reward_state.lin_vel_error_sum, ang_vel_error_sum=self.reward_state.ang_vel_error_sum,
        )
        L.update_last_actions(self.actuation.actions, self.episode.no_reset, self.actuation.last_actions)

    def _terminate(self) -> None:
        """Falls, time-outs and unstable worlds; the reset masks and the statistics of the episodes that end."""
        c = self.config
        detect_unstable_worlds(
            body_q=self.state_0.body_q, body_qd=self.state_0.body_qd, body_world=self.model.body_world, world_origin=self.world_origin,
            config=self._unstable_config, unstable=self.episode.unstable,
        )
        L.compute_locomotion_terminations(
            base_poses=self.robot.base_poses, trunk_offset=self.trunk_offset, trunk_half_extents=self.trunk_half_extents,
            unstable=self.episode.unstable, episode_step=self.episode.episode_step, config=c.terminations, dt=c.control_dt,
            lin_vel_error_sum=self.reward_state.lin_vel_error_sum, ang_vel_error_sum=self.reward_state.ang_vel_error_sum,
            terminated=self.episode.terminated, truncated=self.episode.truncated, reset_mask=self.episode.reset_mask, solver_reset_mask=self.episode.solver_reset_mask,
            fell=self.episode_stats["fell"], episode_lin_vel_error=self.episode_stats["lin_vel_error"],
            episode_ang_vel_error=self.episode_stats["ang_vel_error"], episode_steps=self.episode_stats["steps"],
        )

    def step(self) -> None:
        """Advance every world by one policy step (``actions`` must be written first); resets ended worlds."""
        if self._graph is not None:
            wp.capture_launch(self._graph)
            return
        if self.config.capture_graph and self._stepped:
            with wp.ScopedCapture(device=self.device) as capture:
                self._step_body()
            self._graph = capture.graph
            wp.capture_launch(self._graph)
            return
        self._step_body()
        self._stepped = True

    def reset(self, world_mask: np.ndarray | None = None) -> None:
        """Start new episodes in the masked worlds (all when ``world_mask`` is None); others are untouched.

        Args:
            world_mask: ``(world,)`` bool, host side.
        """
        mask = np.ones(self.world_count, dtype=bool) if world_mask is None else np.asarray(world_mask, dtype=bool)
        if mask.shape != (self.world_count,):
            raise DecplmError(f"world_mask must have shape ({self.world_count},), got {mask.shape}")
        self.episode.reset_mask.assign(mask.astype(np.int32))
        self.episode.solver_reset_mask.assign(np.append(mask, False))
        keep = ~mask
        for array in (self.episode.episode_step,):
            array.assign(array.numpy() * keep)
        for array in (self.reward_state.lin_vel_error_sum, self.reward_state.ang_vel_error_sum):
            array.assign(array.numpy() * keep[:, None])
        self.episode.terminated.assign(np.zeros(self.world_count, dtype=bool))
        self.episode.truncated.assign(np.zeros(self.world_count, dtype=bool))
        self._reset_phase(advance_others=False)
        self.episode.reset_mask.zero_()


# ----------------------------------------------------------------------------------------------------
# evaluation
# ----------------------------------------------------------------------------------------------------


LOCOMOTION_EVAL_CONDITIONS = ("undisturbed", "disturbed", "pinch_load")
"""The conditions ``decplm eval locomotion`` reports, each by name in its JSON:

* ``undisturbed``: the arm folded and still, no pad forces, no kicks, no pinch load (where the ±0.4 tracking targets are met);
* ``disturbed``: the full disturbances training uses by default (:class:`ArmDisturbanceConfig`,
  :class:`PushConfig`: random arm motions, pad forces and base kicks), no pinch load;
* ``pinch_load``: those disturbances, and every robot-episode under a pinch's steady load (:class:`PinchLoadConfig`
  with probability 1), the load a low level meets under a carrying team.
"""


def evaluation_condition_config(config: LocomotionEnvConfig, condition: str) -> LocomotionEnvConfig:
    """``config`` with the disturbances of one of :data:`LOCOMOTION_EVAL_CONDITIONS` (everything else kept)."""
    if condition == "undisturbed":
        arm = replace(L.ArmDisturbanceConfig(), range_fraction=0.0, folded_probability=1.0)
        pushes = replace(L.PushConfig(), pad_force=0.0, push_velocity=0.0)
        pinch = replace(config.pinch_load, probability=0.0)
    elif condition == "disturbed":
        arm, pushes, pinch = L.ArmDisturbanceConfig(), L.PushConfig(), replace(config.pinch_load, probability=0.0)
    elif condition == "pinch_load":
        arm, pushes, pinch = L.ArmDisturbanceConfig(), L.PushConfig(), replace(config.pinch_load, probability=1.0)
    else:
        raise DecplmError(f"unknown locomotion evaluation condition {condition!r}: expected one of {', '.join(LOCOMOTION_EVAL_CONDITIONS)}")
    return replace(config, arm=arm, pushes=pushes, pinch_load=pinch)


@dataclass(frozen=True)
class LocomotionEvalConfig:
    """The locomotion evaluation protocol: fixed commands per episode, randomization and noise on."""

    episodes: int = 500
    """Episodes per command set."""
    command_sets: tuple[tuple[str, float], ...] = (("uniform_0.4", 0.4), ("uniform_1.0", 1.0))
    """(name, half-range): v_x, v_y [m/s] and w_z [rad/s] each ~ U(±half-range), held for the episode. The
    first set is the paper's protocol (SPEC §6)."""
    progress_bar: bool = True
    """Show a tqdm bar per command set."""
    record_episodes: bool = False
    """Also keep each episode's command, pinch load, length and fall (under ``records`` of each set's result), which
    :func:`decplm.sim.locomotion_diagnosis.fall_diagnosis` splits the falls by (``--diagnose-falls``)."""


def evaluate_locomotion(env: LocomotionEnv, policy: Any, config: LocomotionEvalConfig = LocomotionEvalConfig()) -> dict[str, dict[str, float]]:
    """Run the frozen policy on ``env`` and measure velocity tracking and falls, per command set.

    The policy (a :class:`decplm.sim.policy_weights.FrozenMLP` over ``(world, 1)``) reads the noisy policy
    observation and writes the env's actions, on the device. Each world records its episodes until
    ``config.episodes`` are recorded in all (worlds share them out evenly, so short falling episodes do not
    crowd out long ones). Errors are averaged over every step of an episode, from the standing start.

    Returns:
        set name -> ``lin_vel_error`` (RMS over x, y and steps [m/s]), ``ang_vel_error`` (RMS [rad/s]),
        ``fall_rate`` [%], ``episodes``.
    """
    from tqdm import tqdm

    from decplm.kernels.locomotion import VelocityCommandConfig

    W = env.world_count
    quota = np.full(W, config.episodes // W) + (np.arange(W) < config.episodes % W)
    results = {}
    for name, half_range in config.command_sets:
        env.set_command_config(VelocityCommandConfig(half_range, half_range, half_range, 0.0, math.inf))
        env.reset()
        recorded = np.zeros(W, dtype=np.int64)
        lin_sq = ang_sq = steps = falls = 0.0
        records: dict[str, list] = {"fell": [], "command": [], "pinch_loaded": [], "pinch_load": [], "seconds": []}
        # What each world's running episode holds fixed, read at its start (only when episodes end: no extra syncs).
        drawn = _episode_draws(env) if config.record_episodes else None
        progress = tqdm(total=int(quota.sum()), desc=f"eval {name}", unit="ep", disable=not config.progress_bar, dynamic_ncols=True)
        while (recorded < quota).any():
            policy.evaluate(env.observations["policy"], env.actions)
            env.step()
            ended = env.terminated.numpy() | env.truncated.numpy()
            take = ended & (recorded < quota)
            if take.any():
                n = env.episode_stats["steps"].numpy()[take].astype(np.float64)
                lin_sq += float((env.episode_stats["lin_vel_error"].numpy()[take].astype(np.float64) ** 2 * n).sum())
                ang_sq += float((env.episode_stats["ang_vel_error"].numpy()[take].astype(np.float64) ** 2 * n).sum())
                steps += float(n.sum())
                falls += float(env.episode_stats["fell"].numpy()[take].sum())
                if drawn is not None:
                    records["fell"].extend(env.episode_stats["fell"].numpy()[take] > 0)
                    records["seconds"].extend(n * env.config.control_dt)
                    for key in ("command", "pinch_loaded", "pinch_load"):
                        records[key].extend(drawn[key][take])
                    drawn = _episode_draws(env, drawn, ended)
                recorded += take
                progress.update(int(take.sum()))
        progress.close()
        total = int(quota.sum())
        results[name] = {
            "lin_vel_error": math.sqrt(lin_sq / steps),
            "ang_vel_error": math.sqrt(ang_sq / steps),
            "fall_rate": 100.0 * falls / total,
            "episodes": total,
        }
        if drawn is not None:
            results[name]["records"] = {key: np.asarray(values) for key, values in records.items()}
    return results


def _episode_draws(env: LocomotionEnv, previous: dict | None = None, started: np.ndarray | None = None) -> dict:
    """Each world's velocity command and pinch load of its running episode (host copies); with ``previous``, only
    the worlds in ``started`` (their new episodes) are read anew."""
    now = {"command": env.actuation.commands.numpy()[:, 0].copy(),
           "pinch_loaded": env.disturbances.pinch_loaded.numpy()[:, 0] > 0,
           "pinch_load": env.disturbances.pinch_load.numpy()[:, 0].copy()}
    if previous is None:
        return now
    return {key: np.where(started.reshape((-1,) + (1,) * (now[key].ndim - 1)), now[key], previous[key]) for key in now}


def evaluate_locomotion_conditions(
    env_config: LocomotionEnvConfig,
    weights: Any,
    conditions: tuple[str, ...] = LOCOMOTION_EVAL_CONDITIONS,
    config: LocomotionEvalConfig = LocomotionEvalConfig(),
    device: Any = None,
) -> dict[str, dict[str, Any]]:
    """Evaluate a frozen locomotion policy under each named condition (:data:`LOCOMOTION_EVAL_CONDITIONS`).

    ``undisturbed`` runs every command set of ``config``; the disturbed conditions run its first set (the paper's
    ±0.4) only. Each condition builds its own env from ``env_config`` (:func:`evaluation_condition_config`).

    Args:
        env_config: the env (world count, seed, noise, episode length) the conditions start from.
        weights: the policy's :class:`decplm.sim.policy_weights.MLPWeights`.
        conditions: which conditions to run, in order.
        config: episodes and command sets.
        device: Warp device.

    Returns:
        condition -> ``lin_vel_error`` [m/s], ``ang_vel_error`` [rad/s], ``fall_rate`` [%], ``episodes`` of its first
        command set, and ``command_sets`` (set name -> the same figures).
    """
    from decplm.sim.policy_weights import FrozenMLP

    report = {}
    for condition in conditions:
        env = LocomotionEnv(evaluation_condition_config(env_config, condition), device=device)
        policy = FrozenMLP(weights, env.world_count, 1, env.device)
        sets = config.command_sets if condition == "undisturbed" else config.command_sets[:1]
        results = evaluate_locomotion(env, policy, replace(config, command_sets=sets))
        records = {name: row.pop("records", None) for name, row in results.items()}
        first = results[sets[0][0]]
        report[condition] = {**first, "command_sets": results}
        if config.record_episodes:
            from decplm.sim.locomotion_diagnosis import fall_diagnosis

            pinch = env.config.pinch_load
            report[condition]["falls"] = fall_diagnosis(records[sets[0][0]], sets[0][1], {"back": pinch.back, "down": pinch.down})
    return report


def forward_distance(
    weights: Any,
    speed: float = 0.3,
    seconds: float = 3.0,
    world_count: int = 4,
    seed: int = 3,
    env_config: LocomotionEnvConfig | None = None,
    device: Any = "cpu",
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Does a locomotion policy walk? Commanded ``speed`` forward for ``seconds``, how each robot does.

    The env is ``env_config`` (default: the defaults) under the ``undisturbed`` condition (arm folded, no pad forces,
    pushes or pinch load, so the distance measures walking alone), with ``world_count`` worlds and ``seed``:
    friction, mass and observation noise as the config has them.

    Args:
        weights: the policy's :class:`decplm.sim.policy_weights.MLPWeights`, or the path of a locomotion checkpoint
            (or of a high-level one: its bundled low level).
        speed: forward command [m/s] (0: stand).
        seconds: how long [s].

    Returns:
        ``(world,)`` each: the distance [m] its base covered along its starting heading; whether it fell; its mean
        base height [m] over the second half (a crouching gait shows there); its four hips' mean
        |angle − nominal| [rad] over the second half (a splayed stance shows there).
    """
    from decplm.kernels.locomotion import VelocityCommandConfig
    from decplm.sim.policy_weights import FrozenMLP, mlp_weights_from_state_dict

    if isinstance(weights, (str, Path)):  # a locomotion checkpoint, or a high-level one's bundled low level
        from decplm.sim.low_level import low_level_bundle

        bundle = low_level_bundle(weights)
        weights = mlp_weights_from_state_dict(bundle["model"], activation=bundle["config"]["model"].get("activation", "elu"))
    config = replace(env_config or LocomotionEnvConfig(), world_count=world_count, seed=seed)
    env = LocomotionEnv(evaluation_condition_config(config, "undisturbed"), device=device)
    policy = FrozenMLP(weights, world_count, 1, env.device)
    env.set_command_config(VelocityCommandConfig(0.0, 0.0, 0.0, 0.0, math.inf))
    env.reset()
    env.commands.assign(np.tile(np.array([speed, 0.0, 0.0], dtype=np.float32), (world_count, 1, 1)))
    start = env.base_poses.numpy()[:, 0].copy()
    qx, qy, qz, qw = start[:, 3], start[:, 4], start[:, 5], start[:, 6]
    heading = np.stack([1 - 2 * (qy**2 + qz**2), 2 * (qx * qy + qz * qw)], axis=1)
    heading /= np.linalg.norm(heading, axis=1, keepdims=True)
    fell = np.zeros(world_count, dtype=bool)
    steps = round(seconds / env.config.control_dt)
    heights, hips = [], []
    nominal_hips = env.nominal_joint_positions.numpy()[0:12:3]
    for step in range(steps):
        policy.evaluate(env.observations["policy"], env.actions)
        env.step()
        fell |= env.terminated.numpy().astype(bool)
        if 2 * step >= steps:
            heights.append(env.base_poses.numpy()[:, 0, 2].copy())
            hips.append(np.abs(env.joint_positions.numpy()[:, 0, 0:12:3] - nominal_hips).mean(axis=1))
    end = env.base_poses.numpy()[:, 0]
    return ((end[:, :2] - start[:, :2]) * heading).sum(axis=1), fell, np.mean(heights, axis=0), np.mean(hips, axis=0)


def walk_check(weights: Any, env_config: LocomotionEnvConfig | None = None, world_count: int = 4, seed: int = 3,
               device: Any = "cpu", speed: float = 0.3, seconds: float = 3.0) -> dict[str, Any]:
    """``decplm eval locomotion --walk-check``: :func:`forward_distance` commanded ``speed`` forward and commanded to
    stand, as JSON: ``{"forward": {...}, "stand": {...}}``, each with per-world ``distance`` [m], ``fell``,
    ``base_height`` [m] and ``hip_offset`` [rad], and ``speed`` [m/s], ``seconds`` [s], ``worlds``, ``seed``."""
    out: dict[str, Any] = {"speed": speed, "seconds": seconds, "worlds": world_count, "seed": seed}
    for name, command in (("forward", speed), ("stand", 0.0)):
        distance, fell, height, hips = forward_distance(weights, command, seconds, world_count, seed, env_config, device)
        out[name] = {"distance": [round(float(v), 3) for v in distance], "fell": fell.tolist(),
                     "base_height": [round(float(v), 3) for v in height], "hip_offset": [round(float(v), 3) for v in hips]}
    return out
