"""The low-level velocity-tracking policy's kernels, one family per module; what the environments use is importable from here.

Every per-robot kernel runs over ``(world, robot)`` arrays, so the same code serves the 1-robot locomotion
environment and the multi-robot PLM environment (which runs the frozen policy on each robot).

Observation of one robot (:data:`OBSERVATION_FIELDS`, 54 numbers; Isaac Lab's Go2 flat 48 plus the arm):

======================  ====  ===============================================================
field                   size  content
======================  ====  ===============================================================
base_lin_vel               3  base COM velocity in the base frame [m/s]
base_ang_vel               3  base angular velocity in the base frame [rad/s]
projected_gravity          3  unit gravity direction in the base frame [-]
velocity_command           3  commanded (v_x [m/s], v_y [m/s], w_z [rad/s]), base heading frame
leg_joint_pos             12  leg joint positions minus nominal [rad], Go2 order
leg_joint_vel             12  leg joint velocities [rad/s]
last_leg_action           12  the policy's previous action [-] (0 at an episode's first step)
arm_joint_pos              6  arm joint positions minus the nominal (folded) arm pose [rad]
======================  ====  ===============================================================

Action: 12 leg targets, ``q* = q_nominal + action_scale · a`` (scale 0.25, Isaac Lab Go2).

Critic observation (:data:`CRITIC_FIELDS`, 59): the noise-free actor observation, then the base height [m]
and the four feet's contact flags (1 in contact) — privileged, training only.

Rewards (:data:`TERM_NAMES`, Isaac Lab ``Isaac-Velocity-Flat-Unitree-Go2-v0``): each term holds the signed,
unweighted value; ``terms[world, robot, k] = weight_k · value_k · dt`` (Isaac Lab's reward manager scales by
the step ``dt``) and ``reward = Σ_k terms``. Non-finite values (an exploding world) are written as 0.

Random draws use counter-based streams (:mod:`decplm.kernels.rng`): they depend on the seed, the device step
counter and the item index only.


The families: :mod:`~decplm.kernels.locomotion_layout` (counts, observation fields and offsets, shared helpers),
:mod:`~decplm.kernels.locomotion_observations` (observations, velocity commands),
:mod:`~decplm.kernels.locomotion_rewards` (feet, reward terms, terminations),
:mod:`~decplm.kernels.locomotion_disturbances` (arm motions, pad forces and kicks, the pinch load) and
:mod:`~decplm.kernels.locomotion_resets` (actions, resets, the step counter).
"""

from __future__ import annotations

from decplm.kernels.locomotion_disturbances import (
    ArmDisturbanceConfig,
    PinchLoadConfig,
    PushConfig,
    apply_pushes,
    compose_pad_forces,
    update_arm_disturbance,
    update_pinch_load,
    update_pushes,
)
from decplm.kernels.locomotion_layout import (
    ACTION_SIZE,
    CRITIC_FIELDS,
    CRITIC_SIZE,
    OBSERVATION_FIELDS,
    OBSERVATION_SIZE,
)
from decplm.kernels.locomotion_observations import (
    VelocityCommandConfig,
    assemble_locomotion_observations,
    sample_velocity_commands,
)
from decplm.kernels.locomotion_resets import (
    advance_step_counter,
    apply_locomotion_actions,
    reset_foot_state,
    reset_robot_states,
    update_last_actions,
)
from decplm.kernels.locomotion_rewards import (
    TERM_COUNT,
    TERM_NAMES,
    FootGeometry,
    LocomotionRewardConfig,
    LocomotionTerminationConfig,
    compute_locomotion_reward_terms,
    compute_locomotion_terminations,
    update_foot_contacts,
)

__all__ = [
    "ACTION_SIZE",
    "CRITIC_FIELDS",
    "CRITIC_SIZE",
    "OBSERVATION_FIELDS",
    "OBSERVATION_SIZE",
    "TERM_COUNT",
    "TERM_NAMES",
    "ArmDisturbanceConfig",
    "FootGeometry",
    "LocomotionRewardConfig",
    "LocomotionTerminationConfig",
    "PinchLoadConfig",
    "PushConfig",
    "VelocityCommandConfig",
    "advance_step_counter",
    "apply_locomotion_actions",
    "apply_pushes",
    "assemble_locomotion_observations",
    "compose_pad_forces",
    "compute_locomotion_reward_terms",
    "compute_locomotion_terminations",
    "reset_foot_state",
    "reset_robot_states",
    "sample_velocity_commands",
    "update_arm_disturbance",
    "update_foot_contacts",
    "update_last_actions",
    "update_pinch_load",
    "update_pushes",
]
