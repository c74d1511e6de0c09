"""The locomotion environment's state, grouped by what it holds and which stage of the step writes it.

Each group is a frozen dataclass of device arrays made once when the environment is built
(:class:`decplm.sim.locomotion_env.LocomotionEnv`); the step's stages (``_act``, ``_simulate``, ``_sense``,
``_reward``, ``_terminate``, then the reset and the observation) read and write them. Shapes are
``(world, robot, ...)`` with one robot per world.
"""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp


@dataclass(frozen=True)
class RobotState:
    """The robot's state gathered from Newton's after the substeps and at resets, and what the sense stage derives."""

    base_poses: wp.array
    """``(world, robot)`` transform of the base, world frame [m, unit quaternion]."""
    base_velocities: wp.array
    """``(world, robot)`` spatial_vector of the base: COM linear [m/s], angular [rad/s], world frame."""
    joint_positions: wp.array
    """``(world, robot, 18)`` float joint angles [rad], 12 legs then 6 arm joints."""
    joint_velocities: wp.array
    """``(world, robot, 18)`` float joint velocities [rad/s]."""
    previous_joint_velocities: wp.array
    """``(world, robot, 18)`` float, one control step earlier (the joint-acceleration term)."""
    leg_torques: wp.array
    """``(world, robot, 12)`` float PD torques the legs applied, recomputed from the targets [N·m]."""
    foot_contact: wp.array
    """``(world, robot, 4)`` int32 1 where a foot touches the ground (FL, FR, RL, RR)."""
    air_time: wp.array
    """``(world, robot, 4)`` float time since each foot's lift-off, 0 in contact [s]."""
    last_air_time: wp.array
    """``(world, robot, 4)`` float the air time of each foot's last completed step [s]."""
    first_contact: wp.array
    """``(world, robot, 4)`` int32 1 on the control step a foot touches down."""


@dataclass(frozen=True)
class ActuationState:
    """The act stage's arrays: the velocity command and the policy's actions in, leg targets out."""

    actions: wp.array
    """``(world, robot, ACTION_SIZE)`` float the policy's actions [-], written by the caller before each step."""
    last_actions: wp.array
    """``(world, robot, ACTION_SIZE)`` float the actions of the last control step [-]."""
    leg_targets: wp.array
    """``(world, robot, 12)`` float leg joint targets [rad]."""
    commands: wp.array
    """``(world, robot)`` vec3 base velocity command (v_x, v_y [m/s], w_z [rad/s]) the policy tracks."""


@dataclass(frozen=True)
class DisturbanceState:
    """What training disturbs the robot with: arm motions, pad forces, a steady pinch load and pushes."""

    arm_goals: wp.array
    """``(world, robot, 6)`` float the arm's randomized goal pose [rad]."""
    arm_targets: wp.array
    """``(world, robot, 6)`` float the arm's joint targets, moving towards the goal [rad]."""
    pad_forces: wp.array
    """``(world, robot)`` vec3 the random force on the pad link, world frame [N]."""
    applied_pad_forces: wp.array
    """``(world, robot)`` vec3 the pad force applied this step, the pinch load included, world frame [N]."""
    pinch_loaded: wp.array
    """``(world, robot)`` int32 1 in worlds holding a steady pinch load this episode."""
    pinch_goals: wp.array
    """``(world, robot, 6)`` float the loaded arm's pinch pose this episode [rad]."""
    pinch_targets: wp.array
    """``(world, robot, 6)`` float the loaded arm's own targets, moving to the pinch pose [rad]."""
    pinch_load: wp.array
    """``(world, robot)`` vec3 the full pinch load in the heading frame (x forward, z up) [N]."""
    pinch_load_scale: wp.array
    """``(world, robot)`` float the share of the pinch load applied now (it ramps in) [-]."""
    push_velocities: wp.array
    """``(world, robot)`` vec3 the planar kick of the base this step, world frame [m/s]."""
    no_push: wp.array
    """``(world, robot)`` vec3 zeros: the second state's push (a push is applied once)."""


@dataclass(frozen=True)
class RewardState:
    """The reward stage's outputs and the episode's running tracking errors."""

    reward: wp.array
    """``(world, robot)`` float the weighted sum of the terms."""
    reward_terms: wp.array
    """``(world, robot, TERM_COUNT)`` float each term, weighted."""
    lin_vel_error_sum: wp.array
    """``(world, robot)`` float the episode's summed linear-velocity tracking error [m/s · steps]."""
    ang_vel_error_sum: wp.array
    """``(world, robot)`` float the episode's summed yaw-rate tracking error [rad/s · steps]."""


@dataclass(frozen=True)
class EpisodeState:
    """Episode clocks, terminations and the reset masks the terminate stage writes."""

    episode_step: wp.array
    """``(world,)`` int32 control steps since the episode began."""
    step_counter: wp.array
    """``(1,)`` int32 control steps since the env was made (the random streams' counter)."""
    unstable: wp.array
    """``(world,)`` int32 1 where the physics diverged."""
    terminated: wp.array
    """``(world,)`` bool the episode ended by a fall (a tilt or a sunken base) or an unstable world."""
    truncated: wp.array
    """``(world,)`` bool the episode ran out of time."""
    reset_mask: wp.array
    """``(world,)`` int32 1 where the reset stage restarts the episode."""
    no_reset: wp.array
    """``(world,)`` int32 zeros: a reset mask that resets nothing."""
    solver_reset_mask: wp.array
    """``(world + 1,)`` bool the solver's reset mask (its last entry unused)."""
    fk_mask: wp.array
    """``(world,)`` bool a view of ``solver_reset_mask``'s first ``world`` entries, for forward kinematics."""


STATE_GROUPS = {
    "robot": RobotState, "actuation": ActuationState, "disturbances": DisturbanceState, "reward_state": RewardState,
    "episode": EpisodeState,
}
"""The env's grouped state: attribute of :class:`~decplm.sim.locomotion_env.LocomotionEnv` → its dataclass. Each
array is also readable by its own name on the env (``env.base_poses`` is ``env.robot.base_poses``)."""
