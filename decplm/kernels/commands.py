"""Payload commands: curriculum sampling, the episode timeline, per-robot contact-frame commands and the
integrated target payload pose.

A payload command is ``(v_x, v_y, w_z, h)`` as a ``wp.vec4``: planar velocity [m/s] and yaw rate [rad/s] in
the payload heading frame, and the lift height ``h`` [m] (clearance of the payload's lowest point above
its resting height). Per robot (SPEC 2), with ``p_offset`` the contact frame's fixed offset from the payload
root (``plT_cf``'s translation):

    v_cf = v_pl + w_pl × p_offset,   w_cf = w_pl,   h_cf = h_pl + p_offset_z,

with ``v_cf`` rotated into the contact frame's heading. The result is state-free: it depends on the command
and the fixed ``plT_cf`` only, so it is the same at every step of an episode.

Episode timeline (:class:`CommandTimeline`): a sampled command is *held* for the whole episode; what the
robots see and are rewarded against is the *active* command: pinch from ``t = 0`` (all zero), the height
component from ``lift_start_time``, the planar and yaw components from ``move_start_time`` (when
``t_sync`` reaches its 5 s clip).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import warp as wp

from decplm.kernels.frames import rotate_planar, yaw_of_quat, yaw_quat
from decplm.kernels.rng import stream_for

# Nothing differentiates through these kernels: no adjoint code to generate and compile (a cold start compiles
# every module of the step).
wp.set_module_options({"enable_backward": False})

PHASE_PINCH = wp.constant(1)
"""Curriculum phase 1: all commands zero."""
PHASE_LIFT = wp.constant(2)
"""Curriculum phase 2: height commands only, ``h >= 0``."""
PHASE_MOVE = wp.constant(3)
"""Curriculum phase 3: the full command pool, each component zero or not."""
PHASES = (PHASE_PINCH, PHASE_LIFT, PHASE_MOVE)


@dataclass(frozen=True)
class CommandTimeline:
    """When, within an episode, each command component becomes active.

    Before ``lift_start_time`` the active command is all zero (pinch); from it the height is active; from
    ``move_start_time`` the planar velocity and yaw rate are too.
    """

    lift_start_time: float = 3.0
    """Episode time [s] from which the height command is active (pinch has had 3 s)."""
    move_start_time: float = 5.0
    """Episode time [s] from which v_x, v_y, w_z are active; 5 s is where ``t_sync`` stops counting."""
    t_sync_clip: float = 5.0
    """Value [s] at which the synchronized clock ``t_sync`` stops counting."""
    lift_rate: float = 0.15
    """Speed [m/s] at which the target payload height (what ``height_tracking`` and the base constellation
    follow) rises from the payload's rest height toward the commanded ``h`` once the lift is active; ``0`` puts
    it at ``h`` at once. The command itself (what the robots observe and the evaluation scores against) steps
    to ``h`` at ``lift_start_time``. Why a ramp: against a step, ``exp(−err²/σ_h²)`` with σ_h = 5 cm pays
    almost nothing until the payload is within ~10 cm of a 5-30 cm command, so a team that has not lifted yet
    sees no gradient toward lifting: trained against the step, a team lifts at most 0.6 % of its commands to within
    3 cm at 6 s over 300 phase-2 iterations of 2,048 worlds (evidence: git show 54c4be5:docs/results/plm_gpu_run1.md).
    A target rising at 15 cm/s pays a first centimetre of lift at once and keeps paying a team that follows it. 0.3 m,
    the highest command, is reached 2 s into the lift (5 s), where the evaluation's hold window starts and
    ``t_sync`` (which the policy sees) stops counting, so the target is a function of what the policy
    observes."""

    target_lead_distance: float = 0.25
    """Farthest [m] the target payload pose may run ahead of the payload in the plane; ``math.inf`` lets it run
    free. The target is integrated open loop from the command, so a team that lags falls further behind every
    step: at 0.4 m/s the gap grows to 3.6 m over a 9-s move, and ``base_constellation`` (``−d``, quadratic in the
    gap) averages −2.4 per robot and control step over the last 100 of 452 phase-3 iterations of a team trained
    without the leash, more than the height, velocity and yaw-rate rewards together pay. A team that has fallen
    behind can only stop that cost by ending the episode: dropping the payload, which that team does on the 2 kg box
    in 23 % of episodes against its zero action's 3 % (evidence: git show 54c4be5:docs/results/plm_gpu_run2.md).
    On a leash the gap, and the term, stay bounded (−2 · 0.25² per robot and step at most for the offset), and the
    pull still points along the command."""
    target_lead_yaw: float = 0.25
    """Farthest [rad] the target payload heading may turn ahead of the payload's; ``math.inf`` lets it run
    free (the same reason as :attr:`target_lead_distance`: 0.4 rad/s over 9 s is 3.6 rad)."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.lift_start_time <= self.move_start_time:
            raise ValueError("CommandTimeline needs 0 <= lift_start_time <= move_start_time")
        if self.lift_rate < 0.0:
            raise ValueError("CommandTimeline.lift_rate must be >= 0 (0: the target height steps to h)")
        if not (self.target_lead_distance > 0.0 and self.target_lead_yaw > 0.0):
            raise ValueError(
                "CommandTimeline.target_lead_distance and target_lead_yaw must be > 0 (math.inf for no leash), got "
                f"{self.target_lead_distance} and {self.target_lead_yaw}"
            )


@dataclass(frozen=True)
class CommandSampling:
    """Ranges of the sampled payload command (used in phase 3; phase 2 uses only ``height_range``)."""

    lin_vel_x_range: tuple[float, float] = (-0.4, 0.4)
    """Range [m/s] of v_x in the payload heading frame."""
    lin_vel_y_range: tuple[float, float] = (-0.4, 0.4)
    """Range [m/s] of v_y in the payload heading frame."""
    yaw_rate_range: tuple[float, float] = (-0.4, 0.4)
    """Range [rad/s] of w_z."""
    height_range: tuple[float, float] = (0.05, 0.3)
    """Range [m] of the lift height h (must be >= 0)."""
    zero_probability: float = 0.25
    """Probability [-] that each component is drawn as exactly zero (phases 2 and 3)."""

    def __post_init__(self) -> None:
        if self.height_range[0] < 0.0:
            raise ValueError("CommandSampling.height_range must be >= 0 (the payload is lifted, not pushed)")
        if not 0.0 <= self.zero_probability <= 1.0:
            raise ValueError("CommandSampling.zero_probability must lie in [0, 1]")

    @classmethod
    def evaluation(cls) -> CommandSampling:
        """The paper's evaluation protocol: v_x, v_y, w_z ~ U[-0.4, 0.4], h ~ U[0.1, 0.3], never zeroed."""
        return cls((-0.4, 0.4), (-0.4, 0.4), (-0.4, 0.4), (0.1, 0.3), 0.0)


# ----------------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------------


@wp.func
def contact_frame_command(command: wp.vec4, payload_T_contact_frame: wp.transform) -> wp.vec4:
    """Contact-frame command ``(v_x, v_y, w_z, h)`` for one robot, in the contact frame's heading.

    Args:
        command: payload command (v_x [m/s], v_y [m/s], w_z [rad/s], h [m]) in the payload heading frame.
        payload_T_contact_frame: contact frame in the payload root frame (``plT_cf``), fixed.
    """
    offset = wp.transform_get_translation(payload_T_contact_frame)
    yaw_rate = command[2]
    # v + w x p with w = (0, 0, w_z): the planar rigid-body velocity of the contact point.
    velocity = wp.vec3(command[0] - yaw_rate * offset[1], command[1] + yaw_rate * offset[0], 0.0)
    cf_yaw = yaw_of_quat(wp.transform_get_rotation(payload_T_contact_frame))
    velocity_cf = rotate_planar(-cf_yaw, velocity)
    return wp.vec4(velocity_cf[0], velocity_cf[1], yaw_rate, command[3] + offset[2])


@wp.func
def active_command(command: wp.vec4, episode_time: float, lift_start_time: float, move_start_time: float) -> wp.vec4:
    """The part of a held command that is active at ``episode_time`` [s] (see :class:`CommandTimeline`)."""
    move = wp.where(episode_time >= move_start_time, 1.0, 0.0)
    lift = wp.where(episode_time >= lift_start_time, 1.0, 0.0)
    return wp.vec4(command[0] * move, command[1] * move, command[2] * move, command[3] * lift)


@wp.func
def zero_gated(gate: float, value: float, zero_probability: float) -> float:
    """``value``, or exactly 0 when the uniform draw ``gate`` in [0, 1) falls below ``zero_probability``."""
    return wp.where(gate < zero_probability, 0.0, value)


# ----------------------------------------------------------------------------------------------------
# kernels
# ----------------------------------------------------------------------------------------------------


@wp.kernel
def sample_payload_commands_kernel(
    reset_mask: wp.array(dtype=wp.int32),
    seed: int,
    step_counter: wp.array(dtype=wp.int32),
    phase: int,
    lin_vel_x_range: wp.vec2,
    lin_vel_y_range: wp.vec2,
    yaw_rate_range: wp.vec2,
    height_range: wp.vec2,
    zero_probability: float,
    commands: wp.array(dtype=wp.vec4),
):
    world = wp.tid()
    if reset_mask[world] == 0:
        return
    state = stream_for(seed, step_counter[0], world)
    # Always draw all eight numbers in the same order (gate, value per component) so a world's stream
    # does not depend on the phase. Draws stay in the kernel: a wp.func gets a copy of the state.
    gate_x = wp.randf(state)
    v_x = wp.randf(state, lin_vel_x_range[0], lin_vel_x_range[1])
    gate_y = wp.randf(state)
    v_y = wp.randf(state, lin_vel_y_range[0], lin_vel_y_range[1])
    gate_w = wp.randf(state)
    w_z = wp.randf(state, yaw_rate_range[0], yaw_rate_range[1])
    gate_h = wp.randf(state)
    h = wp.randf(state, height_range[0], height_range[1])
    v_x = zero_gated(gate_x, v_x, zero_probability)
    v_y = zero_gated(gate_y, v_y, zero_probability)
    w_z = zero_gated(gate_w, w_z, zero_probability)
    h = zero_gated(gate_h, h, zero_probability)
    planar = wp.where(phase >= PHASE_MOVE, 1.0, 0.0)
    lift = wp.where(phase >= PHASE_LIFT, 1.0, 0.0)
    commands[world] = wp.vec4(v_x * planar, v_y * planar, w_z * planar, h * lift)


@wp.kernel
def compute_active_commands_kernel(
    commands: wp.array(dtype=wp.vec4),
    episode_time: wp.array(dtype=float),
    lift_start_time: float,
    move_start_time: float,
    active_commands: wp.array(dtype=wp.vec4),
):
    world = wp.tid()
    active_commands[world] = active_command(commands[world], episode_time[world], lift_start_time, move_start_time)


@wp.kernel
def compute_contact_frame_commands_kernel(
    payload_commands: wp.array(dtype=wp.vec4),
    payload_T_contact_frame: wp.array2d(dtype=wp.transform),
    contact_frame_commands: wp.array2d(dtype=wp.vec4),
):
    world, robot = wp.tid()
    contact_frame_commands[world, robot] = contact_frame_command(
        payload_commands[world], payload_T_contact_frame[world, robot]
    )


@wp.kernel
def reset_target_payload_poses_kernel(
    reset_mask: wp.array(dtype=wp.int32),
    payload_poses: wp.array(dtype=wp.transform),
    target_payload_poses: wp.array(dtype=wp.transform),
):
    world = wp.tid()
    if reset_mask[world] != 0:
        target_payload_poses[world] = payload_poses[world]


@wp.kernel
def integrate_target_payload_poses_kernel(
    active_commands: wp.array(dtype=wp.vec4),
    payload_rest_height: wp.array(dtype=float),
    payload_poses: wp.array(dtype=wp.transform),
    dt: float,
    lift_rate: float,
    lead_distance: float,
    lead_yaw: float,
    target_payload_poses: wp.array(dtype=wp.transform),
):
    world = wp.tid()
    command = active_commands[world]
    pose = target_payload_poses[world]
    position = wp.transform_get_translation(pose)
    rotation = wp.transform_get_rotation(pose)
    # Explicit Euler in the heading at the start of the step: planar velocity in the heading frame.
    yaw = yaw_of_quat(rotation)
    velocity = rotate_planar(yaw, wp.vec3(command[0], command[1], 0.0))
    height = payload_rest_height[world] + command[3]
    if lift_rate > 0.0:
        step = lift_rate * dt
        height = wp.clamp(height, position[2] - step, position[2] + step)
    new_x = position[0] + velocity[0] * dt
    new_y = position[1] + velocity[1] * dt
    new_rotation = wp.normalize(yaw_quat(command[2] * dt) * rotation)
    # The leash: pull the planar position and the heading back to at most their leads ahead of the payload.
    payload = payload_poses[world]
    payload_position = wp.transform_get_translation(payload)
    gap_x = new_x - payload_position[0]
    gap_y = new_y - payload_position[1]
    gap = wp.sqrt(gap_x * gap_x + gap_y * gap_y)
    if gap > lead_distance:
        shrink = lead_distance / gap
        new_x = payload_position[0] + gap_x * shrink
        new_y = payload_position[1] + gap_y * shrink
    yaw_gap = yaw_of_quat(new_rotation) - yaw_of_quat(wp.transform_get_rotation(payload))
    yaw_gap = wp.atan2(wp.sin(yaw_gap), wp.cos(yaw_gap))
    if wp.abs(yaw_gap) > lead_yaw:
        new_rotation = wp.normalize(yaw_quat(wp.sign(yaw_gap) * lead_yaw - yaw_gap) * new_rotation)
    target_payload_poses[world] = wp.transform(wp.vec3(new_x, new_y, height), new_rotation)


# ----------------------------------------------------------------------------------------------------
# launch wrappers
# ----------------------------------------------------------------------------------------------------


def sample_payload_commands(
    reset_mask: wp.array,
    seed: int,
    step_counter: wp.array,
    phase: int,
    sampling: CommandSampling,
    commands: wp.array,
) -> None:
    """Draws a new held payload command for every world whose ``reset_mask`` is set.

    Phase 1 gives all zeros, phase 2 ``(0, 0, 0, h)`` with ``h`` in ``height_range`` or 0, phase 3 every
    component from its range or 0 (each zero with probability ``zero_probability``). Evaluation uses
    phase 3 with :meth:`CommandSampling.evaluation`.

    Args:
        reset_mask: ``(world,)`` int32, 1 where a world starts a new episode.
        seed: run seed.
        step_counter: ``(1,)`` int32 global step index on the device (monotonic over the run).
        phase: curriculum phase, one of :data:`PHASES`.
        sampling: command ranges.
        commands: ``(world,)`` vec4 output (v_x [m/s], v_y [m/s], w_z [rad/s], h [m]); untouched where
            ``reset_mask`` is 0.
    """
    if phase not in PHASES:
        raise ValueError(f"phase must be one of {PHASES}, got {phase}")
    wp.launch(
        sample_payload_commands_kernel,
        dim=commands.shape[0],
        inputs=[
            reset_mask,
            seed,
            step_counter,
            phase,
            wp.vec2(*sampling.lin_vel_x_range),
            wp.vec2(*sampling.lin_vel_y_range),
            wp.vec2(*sampling.yaw_rate_range),
            wp.vec2(*sampling.height_range),
            sampling.zero_probability,
        ],
        outputs=[commands],
        device=commands.device,
    )


def compute_active_commands(
    commands: wp.array, episode_time: wp.array, timeline: CommandTimeline, active_commands: wp.array
) -> None:
    """Masks each world's held command by the episode timeline.

    Args:
        commands: ``(world,)`` vec4 held payload commands (v_x [m/s], v_y [m/s], w_z [rad/s], h [m]).
        episode_time: ``(world,)`` float time since the episode started [s].
        timeline: when height and planar components switch on.
        active_commands: ``(world,)`` vec4 output, same units.
    """
    wp.launch(
        compute_active_commands_kernel,
        dim=commands.shape[0],
        inputs=[commands, episode_time, timeline.lift_start_time, timeline.move_start_time],
        outputs=[active_commands],
        device=commands.device,
    )


def compute_contact_frame_commands(
    payload_commands: wp.array, payload_T_contact_frame: wp.array, contact_frame_commands: wp.array
) -> None:
    """Per-robot contact-frame commands from the payload command (SPEC 2).

    Args:
        payload_commands: ``(world,)`` vec4 (v_x [m/s], v_y [m/s], w_z [rad/s], h [m]), payload heading frame.
        payload_T_contact_frame: ``(world, robot)`` transform, ``plT_cf`` [m, unit quaternion].
        contact_frame_commands: ``(world, robot)`` vec4 output (v_x, v_y [m/s] in the contact frame's
            heading, w_z [rad/s], h_cf = h + p_offset_z [m]).
    """
    wp.launch(
        compute_contact_frame_commands_kernel,
        dim=contact_frame_commands.shape,
        inputs=[payload_commands, payload_T_contact_frame],
        outputs=[contact_frame_commands],
        device=contact_frame_commands.device,
    )


def reset_target_payload_poses(reset_mask: wp.array, payload_poses: wp.array, target_payload_poses: wp.array) -> None:
    """Starts each resetting world's target payload pose at the payload's current pose.

    Args:
        reset_mask: ``(world,)`` int32, 1 where a world starts a new episode.
        payload_poses: ``(world,)`` transform, payload root pose in the world [m, unit quaternion].
        target_payload_poses: ``(world,)`` transform, updated in place where ``reset_mask`` is set.
    """
    wp.launch(
        reset_target_payload_poses_kernel,
        dim=target_payload_poses.shape[0],
        inputs=[reset_mask, payload_poses],
        outputs=[target_payload_poses],
        device=target_payload_poses.device,
    )


def integrate_target_payload_poses(
    active_commands: wp.array,
    payload_rest_height: wp.array,
    dt: float,
    target_payload_poses: wp.array,
    lift_rate: float = 0.0,
    payload_poses: wp.array | None = None,
    lead_distance: float = math.inf,
    lead_yaw: float = math.inf,
) -> None:
    """Advances each world's target payload pose by one control step of its active command.

    The planar position moves with (v_x, v_y) rotated by the target's current heading, the yaw turns by
    ``w_z * dt``, and the height moves toward ``payload_rest_height + h`` by at most ``lift_rate * dt`` (set to
    it at once when ``lift_rate`` is 0; see :attr:`CommandTimeline.lift_rate`). Then the planar position is
    pulled back to within ``lead_distance`` of the payload's and the heading to within ``lead_yaw`` of its
    (:attr:`CommandTimeline.target_lead_distance`); the height is not leashed.

    Args:
        active_commands: ``(world,)`` vec4 (v_x [m/s], v_y [m/s], w_z [rad/s], h [m]).
        payload_rest_height: ``(world,)`` float payload root height at rest [m].
        dt: control step [s].
        target_payload_poses: ``(world,)`` transform, updated in place [m, unit quaternion].
        lift_rate: largest speed [m/s] of the target height; 0 for a step.
        payload_poses: ``(world,)`` transform, the payloads' poses now; needed when a lead is finite.
        lead_distance: farthest planar gap [m] from the payload; ``math.inf`` for none.
        lead_yaw: farthest heading gap [rad] from the payload; ``math.inf`` for none.
    """
    if lift_rate < 0.0:
        raise ValueError(f"lift_rate must be >= 0, got {lift_rate}")
    if not (lead_distance > 0.0 and lead_yaw > 0.0):
        raise ValueError(f"lead_distance and lead_yaw must be > 0 (math.inf for none), got {lead_distance} and {lead_yaw}")
    if payload_poses is None:
        if math.isfinite(lead_distance) or math.isfinite(lead_yaw):
            raise ValueError("a finite lead_distance or lead_yaw needs payload_poses")
        payload_poses = target_payload_poses  # read only where a gap exceeds a lead, which an infinite one never is
    # Warp takes inf as a float argument; a large finite value keeps the kernel's comparisons plain.
    lead_distance = min(float(lead_distance), 1.0e30)
    lead_yaw = min(float(lead_yaw), 1.0e30)
    wp.launch(
        integrate_target_payload_poses_kernel,
        dim=target_payload_poses.shape[0],
        inputs=[active_commands, payload_rest_height, payload_poses, float(dt), float(lift_rate), lead_distance, lead_yaw],
        outputs=[target_payload_poses],
        device=target_payload_poses.device,
    )
