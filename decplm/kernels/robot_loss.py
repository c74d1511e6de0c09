"""A robot lost mid-carry: in each world one robot, drawn per episode, lets go and stands still from a loss time on.

From the first control step whose episode time reaches the world's loss time, the lost robot's arm exerts no effort
(the gains of its six arm position actuators are zero, so its PD pushes nothing and its pad stops pressing) and its
base command is zero (its low level is asked to stand). Nothing of it reaches any other robot: the team is
decentralized, and the others' observations are their own state. A lost robot's fall does not end the episode and is
not a robot failure; the payload's drop still is. ``-1`` marks "no robot" and "no loss" in the per-world arrays.

The actuator gains are MuJoCo's position-actuator parameters (``gainprm[0] = k_p``, ``biasprm = (0, −k_p, −k_d)``),
the layout Newton's MuJoCo solver writes from ``Model.joint_target_ke`` / ``joint_target_kd``; the release kernel
rewrites them every step from the env's copies of those gains, so a host-side gain write (``randomize_model``) between
steps is followed, and a new episode's robot gets its arm back.
"""

from __future__ import annotations

import warp as wp

from decplm.kernels.action_layout import ARM_ACTION_COUNT
from decplm.kernels.rng import stream_for

# Nothing differentiates through these kernels: no adjoint code to generate and compile (a cold start compiles
# every module of the step).
wp.set_module_options({"enable_backward": False})

NO_LOSS = -1
"""The ``lost_robot`` index and ``robot_loss_time`` of a world where no robot is lost."""
ARM_START = wp.constant(12)
"""A robot's arm joints are its joints 12..17 (after the 12 leg joints)."""
ARM_JOINTS = wp.constant(ARM_ACTION_COUNT)
actuator_parameters = wp.types.vector(length=10, dtype=wp.float32)
"""MuJoCo's 10 gain or bias parameters of one actuator (``gainprm``, ``biasprm``)."""


@wp.kernel
def choose_lost_robots_kernel(
    reset_mask: wp.array(dtype=wp.int32),
    seed: int,
    step_counter: wp.array(dtype=wp.int32),
    loss_times: wp.array(dtype=float),
    robot_count: int,
    lost_robot: wp.array(dtype=wp.int32),
    robot_loss_time: wp.array(dtype=float),
):
    world = wp.tid()
    if reset_mask[world] == 0:
        return
    loss_time = loss_times[world]
    if loss_time < 0.0:
        lost_robot[world] = -1
        robot_loss_time[world] = -1.0
        return
    state = stream_for(seed, step_counter[0], world)
    lost_robot[world] = wp.min(int(wp.randf(state) * float(robot_count)), robot_count - 1)
    robot_loss_time[world] = loss_time


@wp.kernel
def release_lost_robots_kernel(
    lost_robot: wp.array(dtype=wp.int32),
    robot_loss_time: wp.array(dtype=float),
    episode_time: wp.array(dtype=float),
    time_slack: float,
    arm_actuators: wp.array2d(dtype=wp.int32),
    stiffness: wp.array3d(dtype=float),
    damping: wp.array3d(dtype=float),
    robot_lost: wp.array2d(dtype=wp.int32),
    base_commands: wp.array2d(dtype=wp.vec3),
    actuator_gain: wp.array2d(dtype=actuator_parameters),
    actuator_bias: wp.array2d(dtype=actuator_parameters),
):
    world, robot = wp.tid()
    lost = lost_robot[world] == robot and episode_time[world] >= robot_loss_time[world] - time_slack
    robot_lost[world, robot] = wp.where(lost, 1, 0)
    if lost:
        base_commands[world, robot] = wp.vec3(0.0)
    for j in range(ARM_JOINTS):
        actuator = arm_actuators[robot, j]
        kp = wp.where(lost, 0.0, stiffness[world, robot, ARM_START + j])
        kd = wp.where(lost, 0.0, damping[world, robot, ARM_START + j])
        gain = actuator_gain[world, actuator]
        bias = actuator_bias[world, actuator]
        gain[0] = kp
        bias[1] = -kp
        bias[2] = -kd
        actuator_gain[world, actuator] = gain
        actuator_bias[world, actuator] = bias


@wp.kernel
def zero_lost_arm_torques_kernel(robot_lost: wp.array2d(dtype=wp.int32), torques: wp.array3d(dtype=float)):
    world, robot, j = wp.tid()
    if robot_lost[world, robot] != 0:
        torques[world, robot, ARM_START + j] = 0.0


# ----------------------------------------------------------------------------------------------------
# launch wrappers
# ----------------------------------------------------------------------------------------------------


def choose_lost_robots(
    reset_mask: wp.array, seed: int, step_counter: wp.array, loss_times: wp.array, robot_count: int, lost_robot: wp.array,
    robot_loss_time: wp.array,
) -> None:
    """Draw each resetting world's lost robot for its new episode.

    Args:
        reset_mask: ``(world,)`` int32, 1 where a world starts a new episode; no other world is touched.
        seed: the stream's seed; with ``step_counter`` (``(1,)`` int32) and the world index it fixes the draw
            (:func:`decplm.kernels.rng.stream_for`), so a seed replays the same robots and each episode draws anew.
        loss_times: ``(world,)`` float, each world's episode time [s] its robot is lost at; negative: that world
            loses none.
        robot_count: robots per world (the draw is uniform among them).
        lost_robot: ``(world,)`` int32 output, the robot drawn (``NO_LOSS`` without a loss).
        robot_loss_time: ``(world,)`` float output [s], the world's loss time (``NO_LOSS`` without a loss).

    The flags of :func:`release_lost_robots` are left as the ended episode's last step wrote them (a reader of the
    step a world ends on sees who was lost in it); the next step's release rewrites them.
    """
    wp.launch(
        choose_lost_robots_kernel, dim=lost_robot.shape[0],
        inputs=[reset_mask, int(seed), step_counter, loss_times, int(robot_count)], outputs=[lost_robot, robot_loss_time],
        device=lost_robot.device,
    )


def release_lost_robots(
    lost_robot: wp.array, robot_loss_time: wp.array, episode_time: wp.array, time_slack: float, arm_actuators: wp.array,
    stiffness: wp.array, damping: wp.array, robot_lost: wp.array, base_commands: wp.array, actuator_gain: wp.array,
    actuator_bias: wp.array,
) -> None:
    """Let the lost robots go: flag them, zero their base commands, and write every robot's arm actuator gains
    (zero for a lost robot, its own gains for the others).

    Args:
        lost_robot: ``(world,)`` int32 the world's lost robot (``NO_LOSS``: none).
        robot_loss_time: ``(world,)`` float its loss time [s].
        episode_time: ``(world,)`` float the episode time at this control step [s].
        time_slack: how far [s] before the loss time the clock may read and still count as there (float clocks).
        arm_actuators: ``(robot, 6)`` int32 the MuJoCo actuator of each robot's arm joint (the same in every world).
        stiffness, damping: ``(world, robot, 18)`` float each joint's PD gains [N·m/rad, N·m·s/rad].
        robot_lost: ``(world, robot)`` int32 output, 1 for a robot lost at this step.
        base_commands: ``(world, robot)`` vec3 base commands (v_x, v_y, w_z), zeroed for lost robots in place.
        actuator_gain, actuator_bias: ``(world, actuator)`` MuJoCo ``gainprm`` / ``biasprm`` rows, written in place for
            the arm actuators.
    """
    wp.launch(
        release_lost_robots_kernel, dim=robot_lost.shape,
        inputs=[lost_robot, robot_loss_time, episode_time, float(time_slack), arm_actuators, stiffness, damping],
        outputs=[robot_lost, base_commands, actuator_gain, actuator_bias], device=robot_lost.device,
    )


def zero_lost_arm_torques(robot_lost: wp.array, torques: wp.array) -> None:
    """Zero the arm joints' entries of ``torques`` ``(world, robot, 18)`` [N·m] for lost robots (``robot_lost``
    ``(world, robot)``): their arm actuators push nothing, whatever the PD estimate says."""
    wp.launch(
        zero_lost_arm_torques_kernel, dim=(*robot_lost.shape, ARM_ACTION_COUNT), inputs=[robot_lost], outputs=[torques],
        device=torques.device,
    )
