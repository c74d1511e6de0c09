"""Locomotion observations and velocity commands: each robot's actor and critic observation
(:data:`decplm.kernels.locomotion_layout.OBSERVATION_FIELDS`) and the commands it tracks, drawn per world."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from decplm.kernels.frames import projected_gravity
from decplm.kernels.locomotion_layout import (
    ACTOR_SIZE_CONST,
    ARM_JOINTS,
    FEET,
    LEG_JOINTS,
    OFFSET_ANG_VEL,
    OFFSET_ARM_POS,
    OFFSET_BASE_HEIGHT,
    OFFSET_COMMAND,
    OFFSET_FOOT_CONTACT,
    OFFSET_GRAVITY,
    OFFSET_LAST_ACTION,
    OFFSET_LEG_POS,
    OFFSET_LEG_VEL,
    OFFSET_LIN_VEL,
    finite_or_zero,
)
from decplm.kernels.rng import stream_for

# Nothing differentiates through these kernels: no adjoint code to generate and compile (a cold start compiles
# every module of the step).
wp.set_module_options({"enable_backward": False})


@dataclass(frozen=True)
class VelocityCommandConfig:
    """Velocity command sampling (Isaac Lab's UniformVelocityCommand without the heading controller)."""

    lin_vel_x: float = 1.0
    """Half-range [m/s]: v_x ~ U(−lin_vel_x, lin_vel_x)."""
    lin_vel_y: float = 1.0
    """Half-range [m/s] of v_y."""
    ang_vel_z: float = 1.0
    """Half-range [rad/s] of w_z."""
    standing_probability: float = 0.1
    """Probability [-] of a zero command at each draw (Isaac Lab 0.02; more here since the high level holds
    still while pinching)."""
    resample_time: float = 10.0
    """Seconds between draws within an episode (and one at every reset); ``inf`` for never."""

    def parameters(self, control_dt: float) -> np.ndarray:
        """``(5,)`` float32 device parameters: half-ranges, standing probability, resample period [steps]."""
        steps = self.resample_time / control_dt if np.isfinite(self.resample_time) else 1.0e9
        return np.array(
            [self.lin_vel_x, self.lin_vel_y, self.ang_vel_z, self.standing_probability, max(round(steps), 1)],
            dtype=np.float32,
        )


@wp.func
def write_observation_vec3(out: wp.array3d(dtype=float), world: int, robot: int, offset: int, value: wp.vec3):
    for i in range(3):
        out[world, robot, offset + i] = finite_or_zero(value[i])


@wp.kernel
def assemble_locomotion_observations_kernel(
    base_poses: wp.array2d(dtype=wp.transform),
    base_velocities: wp.array2d(dtype=wp.spatial_vector),
    joint_positions: wp.array3d(dtype=float),
    joint_velocities: wp.array3d(dtype=float),
    nominal_joint_positions: wp.array(dtype=float),
    commands: wp.array2d(dtype=wp.vec3),
    last_actions: wp.array3d(dtype=float),
    foot_contact: wp.array3d(dtype=wp.int32),
    observations: wp.array3d(dtype=float),
    critic_observations: wp.array3d(dtype=float),
):
    world, robot = wp.tid()
    pose = base_poses[world, robot]
    rotation = wp.transform_get_rotation(pose)
    velocity = base_velocities[world, robot]
    out = critic_observations
    write_observation_vec3(out, world, robot, OFFSET_LIN_VEL, wp.quat_rotate_inv(rotation, wp.spatial_top(velocity)))
    write_observation_vec3(out, world, robot, OFFSET_ANG_VEL, wp.quat_rotate_inv(rotation, wp.spatial_bottom(velocity)))
    write_observation_vec3(out, world, robot, OFFSET_GRAVITY, projected_gravity(rotation))
    write_observation_vec3(out, world, robot, OFFSET_COMMAND, commands[world, robot])
    for j in range(LEG_JOINTS):
        out[world, robot, OFFSET_LEG_POS + j] = finite_or_zero(joint_positions[world, robot, j] - nominal_joint_positions[j])
        out[world, robot, OFFSET_LEG_VEL + j] = finite_or_zero(joint_velocities[world, robot, j])
        out[world, robot, OFFSET_LAST_ACTION + j] = finite_or_zero(last_actions[world, robot, j])
    for j in range(ARM_JOINTS):
        k = LEG_JOINTS + j
        out[world, robot, OFFSET_ARM_POS + j] = finite_or_zero(joint_positions[world, robot, k] - nominal_joint_positions[k])
    out[world, robot, OFFSET_BASE_HEIGHT] = finite_or_zero(wp.transform_get_translation(pose)[2])
    for f in range(FEET):
        out[world, robot, OFFSET_FOOT_CONTACT + f] = float(foot_contact[world, robot, f])
    for c in range(ACTOR_SIZE_CONST):
        observations[world, robot, c] = out[world, robot, c]


@wp.kernel
def sample_velocity_commands_kernel(
    reset_mask: wp.array(dtype=wp.int32),
    episode_step: wp.array(dtype=wp.int32),
    parameters: wp.array(dtype=float),
    seed: int,
    step_counter: wp.array(dtype=wp.int32),
    commands: wp.array2d(dtype=wp.vec3),
):
    world, robot = wp.tid()
    period = wp.max(int(parameters[4]), 1)
    if reset_mask[world] == 0 and (episode_step[world] == 0 or episode_step[world] % period != 0):
        return
    state = stream_for(seed, step_counter[0], world * commands.shape[1] + robot)
    vx = wp.randf(state, -parameters[0], parameters[0])
    vy = wp.randf(state, -parameters[1], parameters[1])
    wz = wp.randf(state, -parameters[2], parameters[2])
    standing = wp.randf(state) < parameters[3]
    commands[world, robot] = wp.where(standing, wp.vec3(0.0, 0.0, 0.0), wp.vec3(vx, vy, wz))


def assemble_locomotion_observations(
    base_poses: wp.array,
    base_velocities: wp.array,
    joint_positions: wp.array,
    joint_velocities: wp.array,
    nominal_joint_positions: wp.array,
    commands: wp.array,
    last_actions: wp.array,
    foot_contact: wp.array,
    observations: wp.array,
    critic_observations: wp.array,
) -> None:
    """The 54-number actor observation and the 59-number critic observation (module docstring).

    Non-finite inputs are written as 0 so an exploding world never poisons the trainer.

    Args:
        base_poses: ``(world, robot)`` transform, base in the world [m, unit quaternion].
        base_velocities: ``(world, robot)`` spatial_vector (COM linear [m/s], angular [rad/s]), world frame.
        joint_positions: ``(world, robot, 18)`` float [rad], legs then arm.
        joint_velocities: ``(world, robot, 18)`` float [rad/s].
        nominal_joint_positions: ``(18,)`` float nominal pose [rad].
        commands: ``(world, robot)`` vec3 (v_x, v_y [m/s], w_z [rad/s]).
        last_actions: ``(world, robot, 12)`` float previous actions [-].
        foot_contact: ``(world, robot, 4)`` int32 contact flags.
        observations: ``(world, robot, 54)`` float output (before noise).
        critic_observations: ``(world, robot, 59)`` float output.
    """
    wp.launch(
        assemble_locomotion_observations_kernel,
        dim=base_poses.shape,
        inputs=[base_poses, base_velocities, joint_positions, joint_velocities, nominal_joint_positions, commands, last_actions, foot_contact],
        outputs=[observations, critic_observations],
        device=observations.device,
    )


def sample_velocity_commands(
    reset_mask: wp.array, episode_step: wp.array, parameters: wp.array, seed: int, step_counter: wp.array, commands: wp.array
) -> None:
    """Draws new commands for worlds that reset, and for every world each ``resample`` steps of its episode.

    A drawn command is ``U(±v_x) × U(±v_y) × U(±w_z)``, or zero with the standing probability.

    Args:
        reset_mask: ``(world,)`` int32, 1 where a world starts a new episode.
        episode_step: ``(world,)`` int32 steps since the episode started.
        parameters: ``(5,)`` float (:meth:`VelocityCommandConfig.parameters`), rewritable in place.
        seed: stream seed.
        step_counter: ``(1,)`` int32 device step counter.
        commands: ``(world, robot)`` vec3, updated where drawn.
    """
    wp.launch(
        sample_velocity_commands_kernel,
        dim=commands.shape,
        inputs=[reset_mask, episode_step, parameters, int(seed), step_counter],
        outputs=[commands],
        device=commands.device,
    )

