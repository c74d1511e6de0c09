"""The pinch-lift-move environment's state, grouped by what it holds and which stage of the step writes it.

Each group is a frozen dataclass of device arrays made once when the environment is built
(:class:`decplm.sim.plm_env.PLMEnv`); the step's stages (``_act``, ``_simulate``, ``_sense``, ``_reward``,
``_terminate``, ``_reset``, ``_observe``) read and write them. Shapes are ``(world, robot, ...)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp


@dataclass(frozen=True)
class TeamState:
    """What the step reads of the team's physical state, gathered from Newton's after the substeps and at resets
    (:func:`decplm.kernels.state.gather_team_state`), and what it derives from it."""

    base_poses: wp.array
    """``(world, robot)`` transform of each base, world frame [m, unit quaternion]."""
    base_velocities: wp.array
    """``(world, robot)`` spatial_vector of each base: COM linear [m/s], angular [rad/s], world frame."""
    pad_poses: wp.array
    """``(world, robot)`` transform of each pad frame (+x its outward normal), world frame."""
    payload_poses: wp.array
    """``(world,)`` transform of each payload, world frame."""
    payload_velocities: wp.array
    """``(world,)`` spatial_vector of each payload [m/s, rad/s]."""
    previous_payload_velocities: wp.array
    """``(world,)`` spatial_vector, one control step earlier (the payload-acceleration term)."""
    joint_positions: wp.array
    """``(world, robot, 18)`` float joint angles [rad], 12 legs then 6 arm joints."""
    joint_velocities: wp.array
    """``(world, robot, 18)`` float joint velocities [rad/s]."""
    previous_joint_velocities: wp.array
    """``(world, robot, 18)`` float, one control step earlier (the joint-acceleration term)."""
    joint_torques: wp.array
    """``(world, robot, 18)`` float PD torques the solver applied, recomputed from the targets [N·m]."""


@dataclass(frozen=True)
class ActuationState:
    """The act stage's arrays: high-level actions in, joint targets and base commands out."""

    actions: wp.array
    """``(world, robot, ACTION_SIZE)`` float high-level actions [-], written by the caller before each step."""
    noisy_actions: wp.array
    """``(world, robot, ACTION_SIZE)`` float the actions with the randomized action noise: what the robots execute."""
    action_noise: wp.array
    """``(world, robot, ACTION_SIZE)`` float the action noise of this step, the state of its AR(1) process
    (:attr:`decplm.kernels.randomization.RandomizationConfig.action_noise_correlation`)."""
    previous_actions: wp.array
    """``(world, robot, ACTION_SIZE)`` float the executed actions of the last control step [-]."""
    leg_targets: wp.array
    """``(world, robot, 12)`` float leg joint targets from the low-level controller [rad]."""
    joint_targets: wp.array
    """``(world, robot, 18)`` float joint targets sent to the solver's PD [rad]."""
    base_commands: wp.array
    """``(world, robot)`` vec3 base command (v_x, v_y [m/s], w_z [rad/s]) for the low-level controller."""
    robot_lost: wp.array
    """``(world, robot)`` int32, 1 for the robot lost at this control step (``PLMEnvConfig.robot_loss_time``): its
    arm pushes nothing and its base command is zero (:mod:`decplm.kernels.robot_loss`)."""


@dataclass(frozen=True)
class ArmReferenceState:
    """The arm pose the arm actions are offsets from, per world's contact set, and what moves it in the episode."""

    arm_contact_pose: wp.array
    """``(world, robot, 6)`` float arm pose at the contact set's contact [rad]."""
    arm_ready_pose: wp.array
    """``(world, robot, 6)`` float arm pose an episode starts in [rad]."""
    arm_squeeze_pose: wp.array
    """``(world, robot, 6)`` float static squeeze reference pose [rad] (the contact pose when it is off)."""
    arm_lift_pose: wp.array
    """``(world, robot, 6)`` float static lift reference pose [rad] (the squeeze pose when it is off)."""
    squeeze_share: wp.array
    """``(world, robot)`` float each robot's share of the squeeze [-]."""
    squeeze_fraction: wp.array
    """``(world,)`` float how far the squeeze reference has ramped in [-]."""
    lift_fraction: wp.array
    """``(world,)`` float how far the lift reference has gone [-]."""
    arm_ik_solution: wp.array
    """``(world, robot, 6)`` float the IK reference's arm pose [rad] (``arm_reference_ik``)."""
    arm_ik_hold: wp.array
    """``(world, robot)`` transform the contact frame the IK reference holds."""
    arm_ik_lift: wp.array
    """``(world, robot)`` vec2 the IK reference's lift hold (frame height at the squeeze start [m], goal offset [m])."""
    arm_ik_grip: wp.array
    """``(world, robot)`` float the IK reference's grip loop depth past the squeeze [m] (``arm_reference_grip_gain``)."""
    base_reference: wp.array
    """``(world, robot)`` vec3 base command the IK reference adds to the actions' [m/s, m/s, rad/s]."""


@dataclass(frozen=True)
class TaskState:
    """The task each world is given: its contact set, the payload command and the target payload pose."""

    payload_T_contact_frame: wp.array
    """``(world, robot)`` transform of each contact frame in the payload frame."""
    contact_frame_T_base: wp.array
    """``(world, robot)`` transform of each base in its contact frame."""
    held_contact_frames: wp.array
    """``(world, robot)`` transform the contact frame each robot is shown (cf+ / cf_init schedule), base frame."""
    held_world_contact_frames: wp.array
    """``(world, robot)`` transform of each contact frame in the world at its last refresh (the ``odometry`` and ``lift`` holds)."""
    payload_commands: wp.array
    """``(world,)`` vec4 the episode's payload command (v_x, v_y [m/s], w_z [rad/s], height [m])."""
    active_commands: wp.array
    """``(world,)`` vec4 the part of it active at the episode time."""
    contact_frame_commands: wp.array
    """``(world, robot)`` vec4 the active command in each contact frame."""
    target_payload_poses: wp.array
    """``(world,)`` transform the target payload pose the command integrates."""


@dataclass(frozen=True)
class SensedContacts:
    """What the sense stage measures of the contacts."""

    pad_forces: wp.array
    """``(world, robot)`` vec3 contact force on each pad from the payload, world frame [N]."""
    pad_normal_force: wp.array
    """``(world, robot)`` float pad normal force [N]."""
    in_contact: wp.array
    """``(world, robot)`` int32, 1 while the pad presses the payload past ``contact_force_threshold``."""
    contact_established: wp.array
    """``(world, robot)`` int32, 1 once the pad has touched in this episode."""
    robot_collision: wp.array
    """``(world,)`` int32, 1 where two robots' bodies touched in the step (``detect_robot_collisions``)."""


@dataclass(frozen=True)
class RewardState:
    """The reward stage's tables and results."""

    term_weights: wp.array
    """``(term,)`` float each term's weight in the current phase."""
    term_windows: wp.array
    """``(term,)`` vec2 each term's window of episode time [s]."""
    reward_terms: wp.array
    """``(world, robot, term)`` float the unweighted gated terms."""
    reward: wp.array
    """``(world, robot)`` float ``Σ weight · term``."""
    pad_hold_force: wp.array
    """``(world,)`` float the normal force [N] each pad needs for friction alone to hold the world's payload,
    ``M g / (μ N)`` (the ``pad_force_excess`` term), rewritten where the payload mass or the pad friction changes."""
    robot_gap: wp.array
    """``(world, robot)`` float the least distance [m] between the robot's leg segments and another robot's of its
    world, measured each step while the ``robot_clearance`` term is on (else ``NO_OTHER_ROBOT_GAP``)."""


@dataclass(frozen=True)
class EpisodeState:
    """Clocks, the terminate stage's flags and the reset stage's masks."""

    episode_time: wp.array
    """``(world,)`` float time since the episode started [s]."""
    episode_step: wp.array
    """``(world,)`` int32 control steps since the episode started."""
    step_counter: wp.array
    """``(1,)`` int32 control steps since the env was made (the random streams' counter)."""
    payload_dropped: wp.array
    """``(world,)`` int32, 1 where the payload tipped or fell short of its height."""
    robot_fallen: wp.array
    """``(world, robot)`` int32, 1 where the robot fell."""
    unstable: wp.array
    """``(world,)`` int32, 1 where the state went non-finite or exploded."""
    unstable_count: wp.array
    """``(1,)`` int32 worlds reset because they were unstable."""
    terminated: wp.array
    """``(world,)`` int32, 1 where the episode ended for a reason."""
    truncated: wp.array
    """``(world,)`` int32, 1 where it timed out (bootstrapped)."""
    stagger_limit: wp.array
    """``(world,)`` float: when the world's current episode is cut short [s] (0: it runs its full length); set by
    :meth:`PLMEnv.reset` under ``stagger_episodes``, cleared when the world resets."""
    episode_counted: wp.array
    """``(world,)`` int32, meaningful where an episode ended in the last step: 1 if it counts in the episode
    statistics, 0 for a first episode cut short by ``stagger_episodes``."""
    solver_limit_steps: wp.array
    """``(world,)`` float control steps of the episode whose last substep's solve used all its iterations."""
    reset_mask: wp.array
    """``(world,)`` int32, 1 where a world starts a new episode in this step."""
    forced_reset: wp.array
    """``(world,)`` int32, 1 where the caller asks for a reset at the next step."""
    solver_reset_mask: wp.array
    """``(world + 1,)`` bool the reset mask as the solver takes it."""
    lost_robot: wp.array
    """``(world,)`` int32 the robot this episode loses (``PLMEnvConfig.robot_loss_time``), drawn at the reset; −1: none."""
    robot_loss_time: wp.array
    """``(world,)`` float the episode time [s] it is lost at; −1: no loss."""


@dataclass(frozen=True)
class RandomizedState:
    """Each world's draws of the domain randomization (:func:`decplm.kernels.randomization.sample_world_randomization`)."""

    rand_payload_mass: wp.array
    """``(world,)`` float sampled payload mass [kg] (phases 2 and 3)."""
    rand_friction: wp.array
    """``(world,)`` float sampled pad friction [-]."""
    payload_force: wp.array
    """``(world,)`` vec3 constant disturbance force on the payload [N]."""
    payload_torque: wp.array
    """``(world,)`` vec3 constant disturbance torque on the payload [N·m]."""
    link_mass_scale: wp.array
    """``(world, robot, 19)`` float scale of each moving link's mass [-]."""
    base_com: wp.array
    """``(world, robot)`` vec3 offset of the base's centre of mass, base frame [m]."""
    pd_gain_scale: wp.array
    """``(world, robot)`` vec2 scale of the joint stiffness and damping [-]."""
    base_force: wp.array
    """``(world, robot)`` vec3 constant disturbance force on each base [N]."""
    base_torque: wp.array
    """``(world, robot)`` vec3 constant disturbance torque on each base [N·m]."""
    initial_pose_offset: wp.array
    """``(world, robot)`` vec3 start offset of each base (x, y [m], yaw [rad])."""


STATE_GROUPS = {
    "team": TeamState, "actuation": ActuationState, "arm_reference": ArmReferenceState, "task": TaskState,
    "sensed": SensedContacts, "reward_state": RewardState, "episode": EpisodeState, "randomized": RandomizedState,
}
"""The env's grouped state: attribute of :class:`~decplm.sim.plm_env.PLMEnv` → its dataclass. Each array is also
readable by its own name on the env (``env.base_poses`` is ``env.team.base_poses``), as controllers, evaluation and
scripts read them."""
