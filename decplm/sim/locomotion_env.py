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
from decplm.kernels.observations import add_observation_noise
from decplm.kernels.state import gather_body_poses, gather_body_velocities, gather_joint_values
from decplm.kernels.terminations import TerminationConfig, detect_unstable_worlds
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


class LocomotionEnv:
    """``world_count`` single-robot worlds for the low-level policy; implements :class:`~decplm.sim.torch_bridge.WarpEnv`.

    Args:
        config: environment configuration.
        device: Warp device (default: CUDA if present, else CPU).

    Attributes:
        actions: ``(world, 1, 12)`` float, written by the caller before :meth:`step`.
        observations: ``"policy"`` ``(world, 1, 54)`` (with noise), ``"critic"`` ``(world, 1, 59)``.
        final_observations: same groups, the last observation of worlds that ended in the last step.
        reward: ``(world, 1)`` float; reward_terms ``(world, 1, term)``, names in :attr:`reward_term_names`.
        terminated, truncated: ``(world,)`` bool.
        commands: ``(world, 1)`` vec3 active velocity commands.
        episode_stats: ``fell``, ``lin_vel_error`` [m/s], ``ang_vel_error`` [rad/s], ``steps``, ``(world,)``.
    """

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
        self._nominal_body_mass = model.body_mass.numpy().copy()
        self._nominal_body_inertia = model.body_inertia.numpy().copy()
        self._write_dynamics()
        self.solver.notify_model_changed(newton.ModelFlags.SHAPE_PROPERTIES | newton.ModelFlags.BODY_INERTIAL_PROPERTIES)
        self.state_0, self.state_1 = model.state(), model.state()
        self.control = model.control()
        newton.eval_fk(model, model.joint_q, model.joint_qd, self.state_0)

        # -- constants -------------------------------------------------------------------------------------
        dev = self.device
        nominal = nominal_joint_angles(ARM_FOLDED).astype(np.float32)
        self.nominal_joint_positions = wp.array(nominal, dtype=float, device=dev)
        dof = self._joint_qd_local
        ke, kd, limit = (a.numpy()[dof[:12]] for a in (model.joint_target_ke, model.joint_target_kd, model.joint_effort_limit))
        self.leg_stiffness = wp.array(ke, dtype=float, device=dev)
        self.leg_damping = wp.array(kd, dtype=float, device=dev)
        self.leg_effort_limit = wp.array(limit, dtype=float, device=dev)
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
        self.actions = z((W, R, L.ACTION_SIZE))
        self.last_actions = z((W, R, L.ACTION_SIZE))
        self.leg_targets = z((W, R, 12))
        self.leg_torques = z((W, R, 12))
        self.base_poses = z((W, R), wp.transform)
        self.base_velocities = z((W, R), wp.spatial_vector)
        self.joint_positions = z((W, R, 18))
        self.joint_velocities = z((W, R, 18))
        self.previous_joint_velocities = z((W, R, 18))
        self.commands = z((W, R), wp.vec3)
        self.foot_contact = z((W, R, 4), wp.int32)
        self.air_time = z((W, R, 4))
        self.last_air_time = z((W, R, 4))
        self.first_contact = z((W, R, 4), wp.int32)
        self.arm_goals = z((W, R, 6))
        self.arm_targets = z((W, R, 6))
        self.pad_forces = z((W, R), wp.vec3)
        self.applied_pad_forces = z((W, R), wp.vec3)
        self.pinch_loaded = z((W, R), wp.int32)
        self.pinch_goals = z((W, R, 6))
        self.pinch_targets = z((W, R, 6))
        self.pinch_load = z((W, R), wp.vec3)
        self.pinch_load_scale = z((W, R))
        self.push_velocities = z((W, R), wp.vec3)
        self.no_push = z((W, R), wp.vec3)
        self.lin_vel_error_sum = z((W, R))
        self.ang_vel_error_sum = z((W, R))
        self.reward = z((W, R))
        self.reward_terms = z((W, R, L.TERM_COUNT))
        self.terminated = z(W, wp.bool)
        self.truncated = z(W, wp.bool)
        self.reset_mask = z(W, wp.int32)
        self.no_reset = z(W, wp.int32)
        self.solver_reset_mask = z(W + 1, wp.bool)
        self.fk_mask = self.solver_reset_mask[:W]
        self.unstable = z(W, wp.int32)
        self.episode_step = z(W, wp.int32)
        self.step_counter = z(1, wp.int32)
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

    def _write_dynamics(self) -> None:
        W, d = self.world_count, self.config.dynamics
        mu = self.model.shape_material_mu.numpy()
        friction = self._host_rng.uniform(*d.friction_range, size=W).astype(np.float32)
        robot_shapes = W * self._shapes_per_world  # replicated shapes come first, the ground plane last
        mu[:robot_shapes] = np.repeat(friction, self._shapes_per_world)
        self.model.shape_material_mu.assign(mu)
        mass = self._nominal_body_mass.copy()
        inertia = self._nominal_body_inertia.copy()
        base = np.arange(W) * self._bodies_per_world + self._base_local
        offset = self._host_rng.uniform(*d.base_mass_offset_range, size=W)
        scale = (mass[base] + offset) / mass[base]
        mass[base] *= scale
        inertia[base] *= scale[:, None, None]
        self.model.body_mass.assign(mass.astype(np.float32))
        self.model.body_inv_mass.assign((1.0 / mass).astype(np.float32))
        self.model.body_inertia.assign(inertia.astype(np.float32))
        self.model.body_inv_inertia.assign(np.linalg.inv(inertia).astype(np.float32))
        self.friction = friction
        self.base_mass_offset = offset.astype(np.float32)

    def randomize_dynamics(self) -> None:
        """Draw new per-world friction and base mass (host work; call between rollouts, not inside a graph)."""
        import newton

        self._write_dynamics()
        self.solver.notify_model_changed(newton.ModelFlags.SHAPE_PROPERTIES | newton.ModelFlags.BODY_INERTIAL_PROPERTIES)

    def set_command_config(self, commands: L.VelocityCommandConfig) -> None:
        """Change the command distribution in place (a captured graph stays valid); takes effect at the next draw."""
        self.command_parameters.assign(commands.parameters(self.config.control_dt))

    # -- the step ----------------------------------------------------------------------------------------

    def _gather(self) -> None:
        s = self.state_0
        gather_body_poses(s.body_q, self.base_body, self.base_poses)
        gather_body_velocities(s.body_qd, self.base_body, self.base_velocities)
        gather_joint_values(s.joint_q, self.joint_q_start, self.joint_positions)
        gather_joint_values(s.joint_qd, self.joint_qd_start, self.joint_velocities)

    def _assemble(self, policy: wp.array, critic: wp.array) -> None:
        L.assemble_locomotion_observations(
            self.base_poses, self.base_velocities, self.joint_positions, self.joint_velocities,
            self.nominal_joint_positions, self.commands, self.last_actions, self.foot_contact, policy, critic,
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
            self.reset_mask, self.nominal_joint_positions, self.standing_height + c.initial_base_clearance,
            c.initial_position_range, c.initial_yaw_range, c.initial_joint_noise, seeds["reset"], self.step_counter,
            self.root_q_start, self.root_qd_start, self.joint_q_start, self.joint_qd_start, s.joint_q, s.joint_qd,
        )
        # Clears MuJoCo's warm start and applied forces of the reset worlds only (joint state is ours).
        self.solver.reset(s, world_mask=self.solver_reset_mask, flags=newton.StateFlags(0))
        newton.eval_fk(self.model, s.joint_q, s.joint_qd, s, mask=self.fk_mask)
        L.reset_foot_state(self.reset_mask, self.air_time, self.last_air_time, self.first_contact)
        L.update_last_actions(self.actions, self.reset_mask, self.last_actions)
        L.sample_velocity_commands(self.reset_mask, self.episode_step, self.command_parameters, seeds["commands"], self.step_counter, self.commands)
        L.update_arm_disturbance(
            self.reset_mask, self.arm_nominal, self.arm_lower, self.arm_upper, c.arm, c.control_dt, seeds["arm"],
            self.step_counter, self.arm_goals, self.arm_targets, advance_others,
        )
        L.update_pinch_load(
            self.reset_mask, self.arm_nominal, self.arm_lower, self.arm_upper, self.pinch_arm_pose, c.pinch_load, c.arm,
            c.control_dt, seeds["pinch"], self.step_counter, self.pinch_loaded, self.pinch_goals, self.pinch_load,
            self.pinch_load_scale, self.pinch_targets, self.arm_targets, advance_others,
        )
        L.update_pushes(
            self.reset_mask, c.pushes, c.control_dt, seeds["pushes"], self.step_counter, self.pad_forces,
            self.push_velocities, advance_others,
        )
        self._gather()
        wp.copy(self.previous_joint_velocities, self.joint_velocities)
        self._assemble(self.clean_policy_observations, self.observations["critic"])
        add_observation_noise(
            self.clean_policy_observations, self.noise_std, seeds["noise"], self.step_counter, self.observations["policy"]
        )

    def _step_body(self) -> None:
        c = self.config
        L.apply_locomotion_actions(
            self.actions, self.arm_targets, self.nominal_joint_positions, c.action_scale, c.action_clip,
            self.joint_q_start, self.leg_targets, self.control.joint_target_q,
        )
        L.compose_pad_forces(self.pad_forces, self.pinch_load, self.pinch_load_scale, self.base_poses, self.applied_pad_forces)
        pad = self.applied_pad_forces
        L.apply_pushes(pad, self.push_velocities, self.pad_body, self.root_qd_start, self.state_0.body_f, self.state_0.joint_qd)
        L.apply_pushes(pad, self.no_push, self.pad_body, self.root_qd_start, self.state_1.body_f, self.state_1.joint_qd)
        for _ in range(c.substeps):
            self.solver.step(self.state_0, self.state_1, self.control, None, c.physics_dt)
            self.state_0, self.state_1 = self.state_1, self.state_0
        L.advance_step_counter(self.step_counter)
        self._gather()
        L.update_foot_contacts(
            self.state_0.body_q, self.foot_body, c.feet, c.control_dt, self.foot_contact, self.air_time,
            self.last_air_time, self.first_contact,
        )
        L.estimate_leg_torques(
            self.leg_targets, self.joint_positions, self.joint_velocities, self.leg_stiffness, self.leg_damping,
            self.leg_effort_limit, self.leg_torques,
        )
        L.compute_locomotion_reward_terms(
            self.base_poses, self.base_velocities, self.commands, self.joint_velocities, self.previous_joint_velocities,
            self.leg_torques, self.actions, self.last_actions, self.last_air_time, self.first_contact, self.foot_contact,
            self.joint_positions, self.nominal_joint_positions, self.reward_weights, c.rewards, c.control_dt, self.reward_terms, self.reward, self.lin_vel_error_sum,
            self.ang_vel_error_sum,
        )
        L.update_last_actions(self.actions, self.no_reset, self.last_actions)
        detect_unstable_worlds(
            self.state_0.body_q, self.state_0.body_qd, self.model.body_world, self.world_origin, self._unstable_config, self.unstable
        )
        L.compute_locomotion_terminations(
            self.base_poses, self.trunk_offset, self.trunk_half_extents, self.unstable, self.episode_step,
            c.terminations, c.control_dt, self.lin_vel_error_sum, self.ang_vel_error_sum, self.terminated,
            self.truncated, self.reset_mask, self.solver_reset_mask, self.episode_stats["fell"],
            self.episode_stats["lin_vel_error"], self.episode_stats["ang_vel_error"], self.episode_stats["steps"],
        )
        self._assemble(self.final_observations["policy"], self.final_observations["critic"])
        self._reset_phase()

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
        self.reset_mask.assign(mask.astype(np.int32))
        self.solver_reset_mask.assign(np.append(mask, False))
        keep = ~mask
        for array in (self.episode_step,):
            array.assign(array.numpy() * keep)
        for array in (self.lin_vel_error_sum, self.ang_vel_error_sum):
            array.assign(array.numpy() * keep[:, None])
        self.terminated.assign(np.zeros(self.world_count, dtype=bool))
        self.truncated.assign(np.zeros(self.world_count, dtype=bool))
        self._reset_phase(advance_others=False)
        self.reset_mask.zero_()


# ----------------------------------------------------------------------------------------------------
# evaluation
# ----------------------------------------------------------------------------------------------------


LOCOMOTION_EVAL_CONDITIONS = ("undisturbed", "disturbed", "pinch_load")
"""The conditions ``decplm eval locomotion`` reports, each by name in its JSON:

* ``undisturbed``: the arm folded and still, no pad forces, no kicks, no pinch load (issue 5's tracking targets);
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
    return results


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
        first = results[sets[0][0]]
        report[condition] = {**first, "command_sets": results}
    return report
