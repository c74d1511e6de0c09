"""Actuation: high-level actions to joint targets, PD torque estimates, pad contact from sensed forces, resets.

Per-robot joint order is 12 legs then 6 arm joints (docs/conventions.md); high-level actions are laid out as
:mod:`decplm.kernels.action_layout` names them: 6 arm-joint offsets then a base velocity command (v_x, v_y, w_z) for
the low-level policy.
"""

from __future__ import annotations

import warp as wp

from decplm.kernels.action_layout import ARM_ACTION_COUNT, BASE_ACTIONS

# Nothing differentiates through these kernels: no adjoint code to generate and compile (a cold start compiles
# every module of the step).
wp.set_module_options({"enable_backward": False})

ARM_START = wp.constant(12)
JOINTS = wp.constant(18)
ARM_ACTION_END = wp.constant(ARM_ACTION_COUNT)
"""Arm offsets are action entries ``0 .. ARM_ACTION_END − 1`` (:data:`decplm.kernels.action_layout.ARM_ACTIONS`)."""
BASE_ACTION_START = wp.constant(BASE_ACTIONS.start)
"""The base command (v_x, v_y, w_z) is action entries ``BASE_ACTION_START .. + 2``
(:data:`decplm.kernels.action_layout.BASE_ACTIONS`)."""


@wp.func
def clamp_symmetric(value: float, limit: float) -> float:
    return wp.clamp(value, -limit, limit)


@wp.func
def pd_torque(stiffness: float, damping: float, effort_limit: float, target: float, position: float, velocity: float) -> float:
    """The joint PD law MuJoCo applies: ``clip(k_p (q* − q) − k_d q̇, ±τ_max)`` [N·m]."""
    return clamp_symmetric(stiffness * (target - position) - damping * velocity, effort_limit)


@wp.kernel
def compose_joint_targets_kernel(
    actions: wp.array3d(dtype=float),
    arm_reference: wp.array3d(dtype=float),
    arm_squeeze_reference: wp.array3d(dtype=float),
    arm_lift_reference: wp.array3d(dtype=float),
    squeeze_fraction: wp.array(dtype=float),
    lift_fraction: wp.array(dtype=float),
    leg_targets: wp.array3d(dtype=float),
    arm_action_scale: float,
    lower: wp.array3d(dtype=float),
    upper: wp.array3d(dtype=float),
    base_command_limits: wp.vec3,
    base_reference: wp.array2d(dtype=wp.vec3),
    joint_targets: wp.array3d(dtype=float),
    base_commands: wp.array2d(dtype=wp.vec3),
):
    world, robot = wp.tid()
    for j in range(12):
        joint_targets[world, robot, j] = wp.clamp(leg_targets[world, robot, j], lower[world, robot, j], upper[world, robot, j])
    s = squeeze_fraction[world]
    f = lift_fraction[world]
    for j in range(ARM_ACTION_END):
        squeezed = arm_squeeze_reference[world, robot, j]
        reference = (
            arm_reference[world, robot, j] + s * (squeezed - arm_reference[world, robot, j]) + f * (arm_lift_reference[world, robot, j] - squeezed)
        )
        target = reference + arm_action_scale * actions[world, robot, j]
        joint_targets[world, robot, ARM_START + j] = wp.clamp(target, lower[world, robot, ARM_START + j], upper[world, robot, ARM_START + j])
    command = wp.vec3(
        actions[world, robot, BASE_ACTION_START], actions[world, robot, BASE_ACTION_START + 1], actions[world, robot, BASE_ACTION_START + 2]
    ) + base_reference[world, robot]
    base_commands[world, robot] = wp.vec3(
        clamp_symmetric(command[0], base_command_limits[0]),
        clamp_symmetric(command[1], base_command_limits[1]),
        clamp_symmetric(command[2], base_command_limits[2]),
    )


@wp.kernel
def lift_fraction_kernel(
    target_payload_poses: wp.array(dtype=wp.transform),
    payload_rest_height: wp.array(dtype=float),
    reference_height: float,
    max_fraction: float,
    fraction: wp.array(dtype=float),
):
    world = wp.tid()
    raised = wp.transform_get_translation(target_payload_poses[world])[2] - payload_rest_height[world]
    fraction[world] = wp.clamp(raised / reference_height, 0.0, max_fraction)


@wp.kernel
def squeeze_fraction_kernel(episode_time: wp.array(dtype=float), start_time: float, ramp: float, fraction: wp.array(dtype=float)):
    world = wp.tid()
    fraction[world] = wp.clamp((episode_time[world] - start_time) / ramp, 0.0, 1.0)


@wp.kernel
def scatter_joint_targets_kernel(
    joint_targets: wp.array3d(dtype=float), q_start: wp.array2d(dtype=wp.int32), flat_targets: wp.array(dtype=float)
):
    world, robot, joint = wp.tid()
    flat_targets[q_start[world, robot] + joint] = joint_targets[world, robot, joint]


@wp.kernel
def estimate_pd_torques_kernel(
    joint_targets: wp.array3d(dtype=float),
    joint_positions: wp.array3d(dtype=float),
    joint_velocities: wp.array3d(dtype=float),
    stiffness: wp.array3d(dtype=float),
    damping: wp.array3d(dtype=float),
    effort_limit: wp.array3d(dtype=float),
    torques: wp.array3d(dtype=float),
):
    world, robot, joint = wp.tid()
    torques[world, robot, joint] = pd_torque(
        stiffness[world, robot, joint], damping[world, robot, joint], effort_limit[world, robot, joint],
        joint_targets[world, robot, joint], joint_positions[world, robot, joint], joint_velocities[world, robot, joint],
    )


@wp.kernel
def compute_pad_contact_kernel(
    pad_forces: wp.array2d(dtype=wp.vec3),
    pad_poses: wp.array2d(dtype=wp.transform),
    threshold: float,
    normal_force: wp.array2d(dtype=float),
    in_contact: wp.array2d(dtype=wp.int32),
):
    world, robot = wp.tid()
    # The payload pushes the pad back along −x of the pad frame: the normal force is −F · x_pad.
    outward = wp.quat_rotate(wp.transform_get_rotation(pad_poses[world, robot]), wp.vec3(1.0, 0.0, 0.0))
    f = -wp.dot(pad_forces[world, robot], outward)
    if not wp.isfinite(f):
        f = 0.0
    normal_force[world, robot] = wp.max(f, 0.0)
    in_contact[world, robot] = wp.where(f > threshold, 1, 0)


@wp.kernel
def sum_counterpart_forces_kernel(
    force_matrix: wp.array2d(dtype=wp.vec3), robot_count: int, pad_forces: wp.array2d(dtype=wp.vec3)
):
    world, robot = wp.tid()
    row = world * robot_count + robot
    total = wp.vec3(0.0)
    for c in range(force_matrix.shape[1]):
        total += force_matrix[row, c]
    pad_forces[world, robot] = total


# ----------------------------------------------------------------------------------------------------
# launch wrappers
# ----------------------------------------------------------------------------------------------------


def compose_joint_targets(
    actions: wp.array,
    arm_reference: wp.array,
    arm_squeeze_reference: wp.array,
    arm_lift_reference: wp.array,
    squeeze_fraction: wp.array,
    lift_fraction: wp.array,
    leg_targets: wp.array,
    arm_action_scale: float,
    lower: wp.array,
    upper: wp.array,
    base_command_limits: tuple[float, float, float],
    base_reference: wp.array,
    joint_targets: wp.array,
    base_commands: wp.array,
) -> None:
    """Joint targets from the high-level action and the low-level policy's leg targets.

    Args:
        actions: ``(world, robot, 9)`` float high-level actions [-]: 6 arm offsets, then (v_x, v_y, w_z).
        arm_reference: ``(world, robot, 6)`` float arm pose the offsets are added to [rad] (the contact pose).
        arm_squeeze_reference: ``(world, robot, 6)`` float arm pose with the pad pushed into the payload [rad]
            (:attr:`decplm.sim.plm_env.PLMEnvConfig.arm_squeeze_reference`; the contact pose when it is off).
        arm_lift_reference: ``(world, robot, 6)`` float arm pose with the pad pushed in and raised [rad]
            (:attr:`decplm.sim.plm_env.PLMEnvConfig.arm_lift_reference`). The offsets are added to
            ``arm_reference + s · (arm_squeeze_reference − arm_reference) + f · (arm_lift_reference −
            arm_squeeze_reference)``, ``s`` and ``f`` the two fractions; both 0 leave the contact pose.
        squeeze_fraction: ``(world,)`` float ``s`` [-] (:func:`compute_squeeze_fraction`).
        lift_fraction: ``(world,)`` float ``f`` [-] (:func:`compute_lift_fraction`).
        leg_targets: ``(world, robot, 12)`` float leg joint targets from the low-level policy [rad].
        arm_action_scale: radians per unit of arm action [rad].
        lower, upper: ``(world, robot, 18)`` float joint limits [rad]; targets are clamped inside them.
        base_command_limits: limits on |v_x| [m/s], |v_y| [m/s], |w_z| [rad/s].
        base_reference: ``(world, robot)`` vec3 base command the actions (v_x, v_y, w_z) are added to, before the
            limits (zeros but for :attr:`decplm.sim.plm_env.PLMEnvConfig.arm_reference_ik`'s base hold).
        joint_targets: ``(world, robot, 18)`` float output [rad].
        base_commands: ``(world, robot)`` vec3 output, base velocity command for the low-level policy.
    """
    wp.launch(
        compose_joint_targets_kernel,
        dim=joint_targets.shape[:2],
        inputs=[actions, arm_reference, arm_squeeze_reference, arm_lift_reference, squeeze_fraction, lift_fraction, leg_targets, arm_action_scale, lower, upper,
                wp.vec3(*base_command_limits), base_reference],
        outputs=[joint_targets, base_commands],
        device=joint_targets.device,
    )


def compute_lift_fraction(
    target_payload_poses: wp.array, payload_rest_height: wp.array, reference_height: float, max_fraction: float, fraction: wp.array
) -> None:
    """``(world,)`` how far each world's target payload height [m above rest] has gone toward ``reference_height``
    [m] (> 0), clipped to [0, ``max_fraction``]: the ``lift_fraction`` of :func:`compose_joint_targets`."""
    wp.launch(
        lift_fraction_kernel, dim=fraction.shape[0],
        inputs=[target_payload_poses, payload_rest_height, reference_height, max_fraction], outputs=[fraction], device=fraction.device,
    )


def compute_squeeze_fraction(episode_time: wp.array, start_time: float, ramp: float, fraction: wp.array) -> None:
    """``(world,)`` how far each world's squeeze reference has ramped in at its episode time [s]: 0 before
    ``start_time`` [s], 1 from ``start_time + ramp`` on (linear between): the ``squeeze_fraction`` of
    :func:`compose_joint_targets`."""
    wp.launch(squeeze_fraction_kernel, dim=fraction.shape[0], inputs=[episode_time, start_time, ramp], outputs=[fraction], device=fraction.device)


def scatter_joint_targets(joint_targets: wp.array, q_start: wp.array, flat_targets: wp.array) -> None:
    """Write ``(world, robot, 18)`` targets into Newton's flat ``Control.joint_target_q`` at each robot's
    first revolute coordinate ``q_start`` ``(world, robot)`` (the 18 are contiguous)."""
    wp.launch(scatter_joint_targets_kernel, dim=joint_targets.shape, inputs=[joint_targets, q_start], outputs=[flat_targets], device=flat_targets.device)


def estimate_pd_torques(
    joint_targets: wp.array,
    joint_positions: wp.array,
    joint_velocities: wp.array,
    stiffness: wp.array,
    damping: wp.array,
    effort_limit: wp.array,
    torques: wp.array,
) -> None:
    """The solver's PD torque ``clip(k_p (q* − q) − k_d q̇, ±τ_max)`` per joint [N·m], ``(world, robot, J)``: the
    first ``J`` joints of each robot (18 for the PLM env, its 12 legs for the locomotion env), targets, gains and
    torques ``(world, robot, J)``, positions and velocities ``(world, robot, ≥ J)``.

    MuJoCo applies this force inside its step; recomputing it here from the same gains avoids reading solver
    internals, and matches to the integrator's implicit damping term.
    """
    wp.launch(
        estimate_pd_torques_kernel,
        dim=torques.shape,
        inputs=[joint_targets, joint_positions, joint_velocities, stiffness, damping, effort_limit],
        outputs=[torques],
        device=torques.device,
    )


def sum_counterpart_forces(force_matrix: wp.array, robot_count: int, pad_forces: wp.array) -> None:
    """Per-pad contact force from the payload [N]: the sensor's ``(world·robot, counterparts)`` rows summed
    into ``(world, robot)`` vec3."""
    wp.launch(sum_counterpart_forces_kernel, dim=pad_forces.shape, inputs=[force_matrix, robot_count], outputs=[pad_forces], device=pad_forces.device)


def compute_pad_contact(pad_forces: wp.array, pad_poses: wp.array, threshold: float, normal_force: wp.array, in_contact: wp.array) -> None:
    """Normal force [N] and contact flag per pad.

    Args:
        pad_forces: ``(world, robot)`` vec3 contact force on the pad from the payload, world frame [N].
        pad_poses: ``(world, robot)`` transform of the pad frame (+x outward normal).
        threshold: normal force [N] above which the pad counts as touching.
        normal_force: ``(world, robot)`` float output [N].
        in_contact: ``(world, robot)`` int32 output.
    """
    wp.launch(compute_pad_contact_kernel, dim=in_contact.shape, inputs=[pad_forces, pad_poses, threshold], outputs=[normal_force, in_contact], device=in_contact.device)


@wp.kernel
def apply_external_wrenches_kernel(
    payload_body: wp.array(dtype=wp.int32),
    payload_force: wp.array(dtype=wp.vec3),
    payload_torque: wp.array(dtype=wp.vec3),
    base_body: wp.array2d(dtype=wp.int32),
    base_force: wp.array2d(dtype=wp.vec3),
    base_torque: wp.array2d(dtype=wp.vec3),
    body_mass: wp.array(dtype=float),
    payload_wrench_ranges: wp.vec2,
    payload_weight_limits: wp.vec2,
    gravity: float,
    episode_time: wp.array(dtype=float),
    payload_wrench_start: float,
    body_f: wp.array(dtype=wp.spatial_vector),
):
    world = wp.tid()
    body = payload_body[world]
    weight = body_mass[body] * gravity
    force_scale = wp.min(1.0, payload_weight_limits[0] * weight / wp.max(payload_wrench_ranges[0], 1.0e-9))
    torque_scale = wp.min(1.0, payload_weight_limits[1] * weight / wp.max(payload_wrench_ranges[1], 1.0e-9))
    on = wp.where(episode_time[world] >= payload_wrench_start, 1.0, 0.0)
    body_f[body] = wp.spatial_vector(on * force_scale * payload_force[world], on * torque_scale * payload_torque[world])
    for robot in range(base_body.shape[1]):
        body_f[base_body[world, robot]] = wp.spatial_vector(base_force[world, robot], base_torque[world, robot])


def apply_external_wrenches(
    payload_body: wp.array,
    payload_force: wp.array,
    payload_torque: wp.array,
    base_body: wp.array,
    base_force: wp.array,
    base_torque: wp.array,
    body_mass: wp.array,
    payload_wrench_ranges: tuple[float, float],
    payload_weight_limits: tuple[float, float],
    episode_time: wp.array,
    payload_wrench_start: float,
    body_f: wp.array,
    gravity: float = 9.81,
) -> None:
    """Constant disturbance wrenches (world frame, at the COM) on payloads ``(world,)`` and bases ``(world, robot)``,
    written into Newton's ``State.body_f`` (force [N] then torque [N·m]). A payload's drawn wrench (half-ranges
    ``payload_wrench_ranges`` = (force [N], torque [N·m])) is scaled down where those ranges exceed
    ``payload_weight_limits`` (force [-], torque [m]) times its weight, ``body_mass`` [kg] × ``gravity`` [m/s²]
    (``RandomizationConfig.payload_wrench_weight_limits``). The payload's acts only from ``payload_wrench_start`` [s]
    of ``episode_time`` ``(world,)`` on (the env passes the lift start): on the ground a payload needs no
    disturbance, and a log rolls away under its torque (every log episode of the protocol ended by a drop within
    1 s, the 2 kg log's up axis past 0.8 rad, before a robot held it)."""
    wp.launch(
        apply_external_wrenches_kernel,
        dim=payload_body.shape,
        inputs=[payload_body, payload_force, payload_torque, base_body, base_force, base_torque, body_mass,
                wp.vec2(*payload_wrench_ranges), wp.vec2(*payload_weight_limits), float(gravity), episode_time,
                float(payload_wrench_start)],
        outputs=[body_f],
        device=body_f.device,
    )
