"""Locomotion disturbances: random slow arm targets, pad forces and base kicks, and the pinch's steady load, so
the legs learn to stay up whatever the high level and the payload do."""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from decplm.errors import DecplmError
from decplm.kernels.frames import rotate_planar, yaw_of_quat
from decplm.kernels.locomotion_layout import ARM_JOINTS
from decplm.kernels.rng import stream_for

# Nothing differentiates through these kernels: no adjoint code to generate and compile (a cold start compiles
# every module of the step).
wp.set_module_options({"enable_backward": False})


@dataclass(frozen=True)
class ArmDisturbanceConfig:
    """Random arm joint targets that move slowly, so the legs learn to balance whatever the arm does."""

    range_fraction: float = 0.6
    """Goals are drawn per joint in ``[nominal − f·(nominal − lower), nominal + f·(upper − nominal)]`` [-]."""
    max_speed: float = 0.8
    """Speed [rad/s] at which each target moves towards its goal."""
    hold_time: float = 2.0
    """Mean time [s] between goal draws (a draw happens at each step with probability dt / hold_time)."""
    folded_probability: float = 0.2
    """Probability [-] that a drawn goal is the nominal folded pose."""


@dataclass(frozen=True)
class PushConfig:
    """Random external force on the pad and velocity kicks of the base."""

    pad_force: float = 30.0
    """Half-range [N] per axis (world frame) of the force on the pad's link."""
    pad_force_probability: float = 0.5
    """Probability [-] that a drawn pad force is non-zero."""
    pad_force_hold_time: float = 1.5
    """Mean time [s] between pad-force draws."""
    push_velocity: float = 0.5
    """Half-range [m/s] of the base's planar velocity kick (Isaac Lab rough: ±0.5)."""
    push_interval: float = 8.0
    """Mean time [s] between kicks (a kick happens at each step with probability dt / push_interval)."""


@dataclass(frozen=True)
class PinchLoadConfig:
    """A pinch's steady load: for a whole episode the arm holds a pinch pose and the pad is pushed back and down.

    Two robots holding a payload between their pads load each pad with the squeeze (back along the robot's
    heading) and a share of the payload's weight (down), steadily, while they walk. The random pad forces of
    :class:`PushConfig` are short and point anywhere, and the random arm goals never reach forward as far as a
    pinch does, so a low level trained only with them has not met this load
    (evidence: git show 54c4be5:docs/results/plm_reference_carry.md). The defaults are what the IK reference's
    pads felt while the 2-robot team carried the box (median 42 N back, 9 N down, 5-95 % spans 25-57 N and 1-18 N;
    arm pose the median of those steps).
    """

    probability: float = 0.0
    """Share [-] of robot-episodes with the load (drawn at each reset); 0 turns it off."""
    arm_pose: tuple[float, float, float, float, float, float] = (-0.075, 0.76, -0.11, 0.0, -0.52, 0.03)
    """Arm joint goal [rad] of a loaded episode (the IK reference's median pose at a pinch)."""
    arm_pose_spread: float = 0.15
    """Half-range [rad] of a uniform offset drawn per joint and episode around ``arm_pose``."""
    back: tuple[float, float] = (25.0, 57.0)
    """Range [N] of the push back along the base's heading, drawn per episode."""
    down: tuple[float, float] = (0.0, 18.0)
    """Range [N] of the downward push, drawn per episode."""
    side: float = 5.0
    """Half-range [N] of the sideways push, drawn per episode."""
    ramp_time: float = 0.5
    """Time [s] over which the load rises once the arm's target has reached its goal."""
    arrival_tolerance: float = 0.02
    """Largest joint distance [rad] between the arm's target and its goal at which the arm counts as arrived."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.probability <= 1.0:
            raise DecplmError(f"pinch load probability must be in [0, 1], got {self.probability}")
        if len(self.arm_pose) != 6:
            raise DecplmError(f"pinch load arm_pose needs 6 joint angles, got {len(self.arm_pose)}")
        for name in ("back", "down"):
            low, high = getattr(self, name)
            if not 0.0 <= low <= high:
                raise DecplmError(f"pinch load {name} must be a range 0 <= low <= high [N], got {(low, high)}")
        if self.side < 0.0 or self.arm_pose_spread < 0.0 or self.ramp_time <= 0.0 or self.arrival_tolerance <= 0.0:
            raise DecplmError("pinch load side and arm_pose_spread must be >= 0, ramp_time and arrival_tolerance > 0")


@wp.kernel
def update_arm_disturbance_kernel(
    reset_mask: wp.array(dtype=wp.int32),
    arm_nominal: wp.array(dtype=float),
    arm_lower: wp.array(dtype=float),
    arm_upper: wp.array(dtype=float),
    range_fraction: float,
    max_step: float,
    draw_probability: float,
    folded_probability: float,
    advance_others: int,
    seed: int,
    step_counter: wp.array(dtype=wp.int32),
    arm_goals: wp.array3d(dtype=float),
    arm_targets: wp.array3d(dtype=float),
):
    world, robot = wp.tid()
    state = stream_for(seed, step_counter[0], world * arm_goals.shape[1] + robot)
    reset = reset_mask[world] != 0
    if not reset and advance_others == 0:
        return
    if reset:
        for j in range(ARM_JOINTS):
            arm_targets[world, robot, j] = arm_nominal[j]
    draw = wp.randf(state) < draw_probability
    folded = wp.randf(state) < folded_probability
    for j in range(ARM_JOINTS):
        # Draw every joint's number every step, so the stream's use never depends on the data.
        u = wp.randf(state)
        if reset or draw:
            nominal = arm_nominal[j]
            low = nominal - range_fraction * (nominal - arm_lower[j])
            high = nominal + range_fraction * (arm_upper[j] - nominal)
            arm_goals[world, robot, j] = wp.where(folded, nominal, low + u * (high - low))
        target = arm_targets[world, robot, j]
        arm_targets[world, robot, j] = target + wp.clamp(arm_goals[world, robot, j] - target, -max_step, max_step)


@wp.kernel
def update_pushes_kernel(
    reset_mask: wp.array(dtype=wp.int32),
    pad_force_limit: float,
    pad_force_probability: float,
    pad_draw_probability: float,
    push_velocity: float,
    push_probability: float,
    advance_others: int,
    seed: int,
    step_counter: wp.array(dtype=wp.int32),
    pad_forces: wp.array2d(dtype=wp.vec3),
    push_velocities: wp.array2d(dtype=wp.vec3),
):
    world, robot = wp.tid()
    if reset_mask[world] == 0 and advance_others == 0:
        return
    state = stream_for(seed, step_counter[0], world * pad_forces.shape[1] + robot)
    f = pad_force_limit
    force = wp.vec3(wp.randf(state, -f, f), wp.randf(state, -f, f), wp.randf(state, -f, f))
    force_on = wp.randf(state) < pad_force_probability
    draw = wp.randf(state) < pad_draw_probability
    p = push_velocity
    kick = wp.vec3(wp.randf(state, -p, p), wp.randf(state, -p, p), 0.0)
    push = wp.randf(state) < push_probability
    reset = reset_mask[world] != 0
    if reset:
        pad_forces[world, robot] = wp.vec3(0.0, 0.0, 0.0)
    elif draw:
        pad_forces[world, robot] = wp.where(force_on, force, wp.vec3(0.0, 0.0, 0.0))
    push_velocities[world, robot] = wp.where(push and not reset, kick, wp.vec3(0.0, 0.0, 0.0))


@wp.kernel
def update_pinch_load_kernel(
    reset_mask: wp.array(dtype=wp.int32),
    arm_nominal: wp.array(dtype=float),
    arm_lower: wp.array(dtype=float),
    arm_upper: wp.array(dtype=float),
    pose: wp.array(dtype=float),
    probability: float,
    spread: float,
    back_range: wp.vec2,
    down_range: wp.vec2,
    side: float,
    max_step: float,
    ramp_step: float,
    tolerance: float,
    advance_others: int,
    seed: int,
    step_counter: wp.array(dtype=wp.int32),
    loaded: wp.array2d(dtype=wp.int32),
    goals: wp.array3d(dtype=float),
    load: wp.array2d(dtype=wp.vec3),
    scale: wp.array2d(dtype=float),
    targets: wp.array3d(dtype=float),
    arm_targets: wp.array3d(dtype=float),
):
    world, robot = wp.tid()
    reset = reset_mask[world] != 0
    if not reset and advance_others == 0:
        return
    if reset:
        state = stream_for(seed, step_counter[0], world * loaded.shape[1] + robot)
        on = wp.randf(state) < probability
        loaded[world, robot] = wp.where(on, 1, 0)
        for j in range(ARM_JOINTS):
            goal = pose[j] + wp.randf(state, -spread, spread)
            goals[world, robot, j] = wp.clamp(goal, arm_lower[j], arm_upper[j])
        back = wp.randf(state, back_range[0], back_range[1])
        sideways = wp.randf(state, -side, side)
        down = wp.randf(state, down_range[0], down_range[1])
        load[world, robot] = wp.vec3(-back, sideways, -down)
        scale[world, robot] = 0.0
        if not on:
            return
        # The arm restarts folded, like every robot's, and swings to the pinch pose.
        for j in range(ARM_JOINTS):
            targets[world, robot, j] = arm_nominal[j]
    if loaded[world, robot] == 0:
        return
    # Loaded robots' targets follow the pinch goal from their own state: the random arm motion's are overwritten.
    gap = float(0.0)
    for j in range(ARM_JOINTS):
        target = targets[world, robot, j]
        if not reset:
            target = target + wp.clamp(goals[world, robot, j] - target, -max_step, max_step)
        targets[world, robot, j] = target
        arm_targets[world, robot, j] = target
        gap = wp.max(gap, wp.abs(goals[world, robot, j] - target))
    if gap <= tolerance:
        scale[world, robot] = wp.min(scale[world, robot] + ramp_step, 1.0)


@wp.kernel
def compose_pad_forces_kernel(
    pad_forces: wp.array2d(dtype=wp.vec3),
    load: wp.array2d(dtype=wp.vec3),
    scale: wp.array2d(dtype=float),
    base_poses: wp.array2d(dtype=wp.transform),
    applied: wp.array2d(dtype=wp.vec3),
):
    world, robot = wp.tid()
    yaw = yaw_of_quat(wp.transform_get_rotation(base_poses[world, robot]))
    applied[world, robot] = pad_forces[world, robot] + scale[world, robot] * rotate_planar(yaw, load[world, robot])


@wp.kernel
def apply_pushes_kernel(
    pad_forces: wp.array2d(dtype=wp.vec3),
    push_velocities: wp.array2d(dtype=wp.vec3),
    pad_body: wp.array2d(dtype=wp.int32),
    root_qd_start: wp.array2d(dtype=wp.int32),
    body_f: wp.array(dtype=wp.spatial_vector),
    joint_qd: wp.array(dtype=float),
):
    world, robot = wp.tid()
    body_f[pad_body[world, robot]] = wp.spatial_vector(pad_forces[world, robot], wp.vec3(0.0, 0.0, 0.0))
    # Free joints carry the COM's linear velocity in the world frame first (Newton's convention).
    start = root_qd_start[world, robot]
    kick = push_velocities[world, robot]
    for i in range(3):
        joint_qd[start + i] = joint_qd[start + i] + kick[i]


def update_arm_disturbance(
    reset_mask: wp.array,
    arm_nominal: wp.array,
    arm_lower: wp.array,
    arm_upper: wp.array,
    config: ArmDisturbanceConfig,
    dt: float,
    seed: int,
    step_counter: wp.array,
    arm_goals: wp.array,
    arm_targets: wp.array,
    advance_others: bool = True,
) -> None:
    """Slowly moving random arm targets: goals drawn now and then, targets moving to them at ``max_speed``.

    At a reset the target restarts at the nominal pose and a new goal is drawn. With ``advance_others``
    False only resetting worlds are touched (a host-side masked reset between steps).

    Args:
        reset_mask: ``(world,)`` int32.
        arm_nominal: ``(6,)`` float nominal (folded) arm pose [rad].
        arm_lower: ``(6,)`` float lower joint limits [rad].
        arm_upper: ``(6,)`` float upper joint limits [rad].
        config: ranges and rates.
        dt: control step [s].
        seed: stream seed.
        step_counter: ``(1,)`` int32 device step counter.
        arm_goals: ``(world, robot, 6)`` float goals [rad], updated.
        arm_targets: ``(world, robot, 6)`` float PD targets [rad], updated.
        advance_others: also advance the worlds that do not reset.
    """
    wp.launch(
        update_arm_disturbance_kernel,
        dim=arm_goals.shape[:2],
        inputs=[
            reset_mask, arm_nominal, arm_lower, arm_upper, float(config.range_fraction), float(config.max_speed * dt),
            float(min(dt / config.hold_time, 1.0)), float(config.folded_probability), int(advance_others), int(seed), step_counter,
        ],
        outputs=[arm_goals, arm_targets],
        device=arm_goals.device,
    )


def update_pushes(
    reset_mask: wp.array,
    config: PushConfig,
    dt: float,
    seed: int,
    step_counter: wp.array,
    pad_forces: wp.array,
    push_velocities: wp.array,
    advance_others: bool = True,
) -> None:
    """Draws the held pad force (now and then) and this step's base velocity kick (rarely).

    With ``advance_others`` False only resetting worlds are touched.

    Args:
        reset_mask: ``(world,)`` int32; resetting worlds get no force and no kick.
        config: magnitudes and rates.
        dt: control step [s].
        seed: stream seed.
        step_counter: ``(1,)`` int32 device step counter.
        pad_forces: ``(world, robot)`` vec3 force on the pad link [N, world frame], updated.
        push_velocities: ``(world, robot)`` vec3 output, planar kick of the base this step [m/s, world].
        advance_others: also draw for the worlds that do not reset.
    """
    wp.launch(
        update_pushes_kernel,
        dim=pad_forces.shape,
        inputs=[
            reset_mask, float(config.pad_force), float(config.pad_force_probability),
            float(min(dt / config.pad_force_hold_time, 1.0)), float(config.push_velocity),
            float(min(dt / config.push_interval, 1.0)), int(advance_others), int(seed), step_counter,
        ],
        outputs=[pad_forces, push_velocities],
        device=pad_forces.device,
    )


def update_pinch_load(
    reset_mask: wp.array,
    arm_nominal: wp.array,
    arm_lower: wp.array,
    arm_upper: wp.array,
    pose: wp.array,
    config: PinchLoadConfig,
    arm_config: ArmDisturbanceConfig,
    dt: float,
    seed: int,
    step_counter: wp.array,
    loaded: wp.array,
    goals: wp.array,
    load: wp.array,
    scale: wp.array,
    targets: wp.array,
    arm_targets: wp.array,
    advance_others: bool = True,
) -> None:
    """Draws at each reset which robots carry a steady pinch load, and moves their arms to the pinch pose.

    Runs after :func:`update_arm_disturbance` and overrides its targets for the loaded robots: their targets
    move to the episode's pinch goal at the arm's ``max_speed``, and the load's scale rises by ``dt / ramp_time``
    per step once the target is within ``arrival_tolerance`` of the goal.

    Args:
        reset_mask: ``(world,)`` int32.
        arm_nominal: ``(6,)`` float folded arm pose [rad] (a loaded arm restarts there).
        arm_lower: ``(6,)`` float lower joint limits [rad].
        arm_upper: ``(6,)`` float upper joint limits [rad].
        pose: ``(6,)`` float ``config.arm_pose`` on the device [rad].
        config: the load.
        arm_config: the random arm motion (its ``max_speed``).
        dt: control step [s].
        seed: stream seed.
        step_counter: ``(1,)`` int32 device step counter.
        loaded: ``(world, robot)`` int32, 1 where this episode carries the load, updated.
        goals: ``(world, robot, 6)`` float pinch goals [rad], updated.
        load: ``(world, robot)`` vec3 full load in the heading frame [N] (x forward, z up), updated.
        scale: ``(world, robot)`` float share of the load applied now [-], updated.
        targets: ``(world, robot, 6)`` float loaded arms' own targets [rad], updated.
        arm_targets: ``(world, robot, 6)`` float arm PD targets [rad], overwritten with ``targets`` for loaded robots.
        advance_others: also advance the worlds that do not reset.
    """
    wp.launch(
        update_pinch_load_kernel,
        dim=loaded.shape,
        inputs=[
            reset_mask, arm_nominal, arm_lower, arm_upper, pose, float(config.probability), float(config.arm_pose_spread),
            wp.vec2(*config.back), wp.vec2(*config.down), float(config.side), float(arm_config.max_speed * dt),
            float(min(dt / config.ramp_time, 1.0)), float(config.arrival_tolerance), int(advance_others), int(seed), step_counter,
        ],
        outputs=[loaded, goals, load, scale, targets, arm_targets],
        device=loaded.device,
    )


def compose_pad_forces(pad_forces: wp.array, load: wp.array, scale: wp.array, base_poses: wp.array, applied: wp.array) -> None:
    """``applied = pad_forces + scale · R_yaw(base) · load``: the random pad force plus the pinch load, world frame [N].

    Args:
        pad_forces: ``(world, robot)`` vec3 random pad force [N, world frame].
        load: ``(world, robot)`` vec3 pinch load in the base's heading frame [N].
        scale: ``(world, robot)`` float share of the load applied [-].
        base_poses: ``(world, robot)`` transform base poses (their yaw turns the load).
        applied: ``(world, robot)`` vec3 output [N, world frame].
    """
    wp.launch(compose_pad_forces_kernel, dim=applied.shape, inputs=[pad_forces, load, scale, base_poses], outputs=[applied], device=applied.device)


def apply_pushes(
    pad_forces: wp.array, push_velocities: wp.array, pad_body: wp.array, root_qd_start: wp.array, body_f: wp.array, joint_qd: wp.array
) -> None:
    """Writes the pad forces into Newton's ``body_f`` and adds the kicks to the bases' free-joint velocity.

    Args:
        pad_forces: ``(world, robot)`` vec3 [N, world frame].
        push_velocities: ``(world, robot)`` vec3 [m/s, world frame].
        pad_body: ``(world, robot)`` int32 body carrying the pad.
        root_qd_start: ``(world, robot)`` int32 first free-joint velocity index of each base.
        body_f: ``(body,)`` spatial_vector external wrenches (force, torque) at the COM, world frame.
        joint_qd: ``(dof,)`` float Newton joint velocities, updated.
    """
    wp.launch(
        apply_pushes_kernel,
        dim=pad_forces.shape,
        inputs=[pad_forces, push_velocities, pad_body, root_qd_start],
        outputs=[body_f, joint_qd],
        device=pad_forces.device,
    )

