"""Actor and critic observations, their layout as data, and seeded Gaussian observation noise.

Actor observation of one robot (:data:`ACTOR_FIELDS`, 66 numbers):

==========================  ====  =============================================================
field                       size  content
==========================  ====  =============================================================
base_linear_velocity           3  base COM velocity in the base frame [m/s]
base_angular_velocity          3  base angular velocity in the base frame [rad/s]
projected_gravity              3  unit gravity direction in the base frame [-]
joint_positions               18  joint positions minus nominal [rad], legs (Go2 order) then arm
joint_velocities              18  joint velocities [rad/s]
contact_frame_pose             7  ``bT_cf``: position [m] + quaternion xyzw (w >= 0), held and masked
contact_frame_command          4  the robot's contact-frame command (v_x, v_y [m/s], w_z [rad/s], h [m])
t_sync                         1  synchronized clock [s], from 0, clipped at 5 s
previous_action                9  the robot's own previous high-level action [-]
==========================  ====  =============================================================

``contact_frame_pose`` is *held*: :func:`update_held_contact_frame_poses` refreshes it at a configured rate
(50 Hz = every control step, 0 Hz = only at the episode's first step), and in the ``cf_init`` mode it is shown
for the first ``cf_init_visible_time`` seconds only (zeros after), in every world or, while a schedule ramps the
mode in, in the first ``cf_init_world_share`` of them. Between refreshes it is held in the base frame
(``contact_frame_hold="base"``: the pose as last seen) or in the world (``"odometry"``: the frame where it was last
seen, shown in the robot's current base frame, as a robot that tracks its own motion would show it), or in the world
until the lift starts and in the base frame after (``"lift"``: the payload rests until the lift, then moves with
the robots that hold it).

Critic observation of robot r (:func:`critic_observation_layout`): the actor observations of robots
r, r+1, …, r+N−1 (cyclic), then privileged payload state: the payload pose in its target's frame (7),
its linear (3) and angular (3) velocity in the payload frame. Without the payload state (``payload_state=False``,
:attr:`decplm.sim.plm_env.PLMEnvConfig.critic_payload_state`) the critic sees the robots' inputs only, as the
paper's critics do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from decplm.kernels.action_layout import ACTION_SIZE
from decplm.kernels.frames import projected_gravity
from decplm.kernels.rng import stream_for

# Nothing differentiates through these kernels: no adjoint code to generate and compile (a cold start compiles
# every module of the step).
wp.set_module_options({"enable_backward": False})

JOINT_COUNT = 18
"""Joints per robot: 12 legs then 6 arm joints."""
ACTION_COUNT = ACTION_SIZE
"""High-level actions per robot (:mod:`decplm.kernels.action_layout`): 6 arm joint offsets then (v_x, v_y, w_z)."""


@dataclass(frozen=True)
class ObservationField:
    """One named slice of an observation vector."""

    name: str
    """Stable name, recorded in checkpoints."""
    start: int
    """First index in the vector."""
    size: int
    """Number of entries."""

    @property
    def stop(self) -> int:
        """One past the last index."""
        return self.start + self.size

    @property
    def slice(self) -> slice:
        """``slice(start, stop)``."""
        return slice(self.start, self.stop)


def _fields(names_and_sizes: tuple[tuple[str, int], ...], start: int = 0) -> tuple[ObservationField, ...]:
    fields = []
    for name, size in names_and_sizes:
        fields.append(ObservationField(name, start, size))
        start += size
    return tuple(fields)


ACTOR_FIELDS: tuple[ObservationField, ...] = _fields(
    (
        ("base_linear_velocity", 3),
        ("base_angular_velocity", 3),
        ("projected_gravity", 3),
        ("joint_positions", JOINT_COUNT),
        ("joint_velocities", JOINT_COUNT),
        ("contact_frame_pose", 7),
        ("contact_frame_command", 4),
        ("t_sync", 1),
        ("previous_action", ACTION_COUNT),
    )
)
"""The actor observation's fields, in order."""
ACTOR_OBSERVATION_SIZE = ACTOR_FIELDS[-1].stop
"""Length of one robot's actor observation (66)."""
PRIVILEGED_FIELDS: tuple[tuple[str, int], ...] = (
    ("payload_pose_in_target", 7),
    ("payload_linear_velocity", 3),
    ("payload_angular_velocity", 3),
)
"""Privileged payload state appended to every critic observation (names and sizes)."""
PRIVILEGED_SIZE = sum(size for _, size in PRIVILEGED_FIELDS)

_ACTOR = {field.name: field for field in ACTOR_FIELDS}
OFFSET_LINEAR_VELOCITY = wp.constant(_ACTOR["base_linear_velocity"].start)
OFFSET_ANGULAR_VELOCITY = wp.constant(_ACTOR["base_angular_velocity"].start)
OFFSET_GRAVITY = wp.constant(_ACTOR["projected_gravity"].start)
OFFSET_JOINT_POSITIONS = wp.constant(_ACTOR["joint_positions"].start)
OFFSET_JOINT_VELOCITIES = wp.constant(_ACTOR["joint_velocities"].start)
OFFSET_CONTACT_FRAME_POSE = wp.constant(_ACTOR["contact_frame_pose"].start)
OFFSET_COMMAND = wp.constant(_ACTOR["contact_frame_command"].start)
OFFSET_T_SYNC = wp.constant(_ACTOR["t_sync"].start)
OFFSET_PREVIOUS_ACTION = wp.constant(_ACTOR["previous_action"].start)
ACTOR_SIZE = wp.constant(ACTOR_OBSERVATION_SIZE)
PRIVILEGED_COUNT = wp.constant(PRIVILEGED_SIZE)


def actor_observation_layout() -> tuple[ObservationField, ...]:
    """Fields of one robot's actor observation."""
    return ACTOR_FIELDS


def critic_observation_size(robot_count: int, payload_state: bool = True) -> int:
    """Length of one robot's critic observation: every robot's actor observation, plus the payload state unless
    ``payload_state`` is False."""
    return robot_count * ACTOR_OBSERVATION_SIZE + (PRIVILEGED_SIZE if payload_state else 0)


def critic_observation_layout(robot_count: int, payload_state: bool = True) -> tuple[ObservationField, ...]:
    """Fields of robot r's critic observation: ``self/<field>``, ``other_1/<field>``, …, then the payload state
    (unless ``payload_state`` is False)."""
    names_and_sizes = []
    for k in range(robot_count):
        prefix = "self" if k == 0 else f"other_{k}"
        names_and_sizes += [(f"{prefix}/{field.name}", field.size) for field in ACTOR_FIELDS]
    return _fields(tuple(names_and_sizes) + (PRIVILEGED_FIELDS if payload_state else ()))


def observation_layout_record(robot_count: int) -> dict:
    """JSON-ready layout for checkpoints: ``{"actor": [...], "critic": [...], sizes}``."""

    def rows(fields: tuple[ObservationField, ...]) -> list[dict]:
        return [{"name": f.name, "start": f.start, "size": f.size} for f in fields]

    return {
        "actor": rows(ACTOR_FIELDS),
        "actor_size": ACTOR_OBSERVATION_SIZE,
        "critic": rows(critic_observation_layout(robot_count)),
        "critic_size": critic_observation_size(robot_count),
        "robot_count": robot_count,
    }


CONTACT_FRAME_HOLDS = ("base", "odometry", "lift")
"""What a held contact frame keeps between refreshes (:attr:`ObservationConfig.contact_frame_hold`)."""


@dataclass(frozen=True)
class ObservationConfig:
    """How the contact-frame pose is shown and how the clock is clipped."""

    cf_init: bool = False
    """``True`` for the ``cf_init`` mode: ``bT_cf`` shown for ``cf_init_visible_time`` only, zeros after."""
    cf_init_visible_time: float = 2.0
    """Episode time [s] during which ``bT_cf`` is shown in the ``cf_init`` mode."""
    cf_init_world_share: float = 1.0
    """With ``cf_init``, the share of the worlds (the first ones) in that mode: refreshed at their first step only and
    shown for ``cf_init_visible_time``; the others are shown throughout at ``contact_frame_update_rate``. 1: every
    world (evaluation and the paper's schedule); less while the annealing ramps the mask in."""
    contact_frame_update_rate: float = 50.0
    """Rate [Hz] at which the shown ``bT_cf`` is refreshed; 0 keeps the first step's value (annealed 50→0)."""
    contact_frame_hold: str = "base"
    """What a held ``bT_cf`` keeps between refreshes: ``"base"``, the pose in the base frame as last refreshed (it
    goes stale as the robot moves); ``"odometry"``, the contact frame fixed in the world where it was last refreshed,
    shown in the current base frame every step (stale only as far as the payload has moved since: before the lift,
    not at all); ``"lift"``, held in the world until the lift starts (the payload rests where it was seen) and in the
    base frame from then (the payload moves with the robots that hold it). All three are the same at 50 Hz."""
    control_rate: float = 50.0
    """Control (policy) rate [Hz]."""
    t_sync_clip: float = 5.0
    """Value [s] at which ``t_sync`` stops counting."""

    def __post_init__(self) -> None:
        if self.contact_frame_update_rate < 0.0 or self.contact_frame_update_rate > self.control_rate:
            raise ValueError("contact_frame_update_rate must lie in [0, control_rate]")
        if self.contact_frame_hold not in CONTACT_FRAME_HOLDS:
            raise ValueError(f"contact_frame_hold must be one of {', '.join(CONTACT_FRAME_HOLDS)}, got {self.contact_frame_hold!r}")
        if not 0.0 < self.cf_init_world_share <= 1.0:
            raise ValueError(f"cf_init_world_share must lie in (0, 1], got {self.cf_init_world_share}")

    def masked_world_count(self, world_count: int) -> int:
        """How many worlds (the first ones) are in the ``cf_init`` mode: none without it."""
        if not self.cf_init:
            return 0
        return min(world_count, max(1, math.ceil(self.cf_init_world_share * world_count - 1e-9)))

    @property
    def contact_frame_update_period(self) -> int:
        """Control steps between refreshes of the shown ``bT_cf``; 0 for never (after the first step)."""
        if self.contact_frame_update_rate == 0.0:
            return 0
        return max(1, int(round(self.control_rate / self.contact_frame_update_rate)))

    def contact_frame_odometry_steps(self, lift_start_time: float) -> int:
        """Control steps from an episode's start during which a held frame is kept in the world (the hold's rule):
        none for ``base``, all for ``odometry``, until ``lift_start_time`` [s] for ``lift``."""
        return {"base": 0, "odometry": 2**31 - 1, "lift": int(round(lift_start_time * self.control_rate))}[self.contact_frame_hold]

    @property
    def visible_time(self) -> float:
        """Episode time [s] until which ``bT_cf`` is shown (infinite unless ``cf_init``)."""
        return self.cf_init_visible_time if self.cf_init else float("inf")


@dataclass(frozen=True)
class ObservationNoiseConfig:
    """Standard deviations of the Gaussian noise added to each actor channel (0 = no noise)."""

    base_linear_velocity: float = 0.1
    """[m/s]"""
    base_angular_velocity: float = 0.2
    """[rad/s]"""
    projected_gravity: float = 0.05
    """[-]"""
    joint_positions: float = 0.01
    """[rad]"""
    joint_velocities: float = 1.5
    """[rad/s]"""
    contact_frame_position: float = 0.01
    """[m], on the 3 position entries of ``bT_cf``."""
    contact_frame_orientation: float = 0.01
    """[-], on the 4 quaternion entries of ``bT_cf``."""
    contact_frame_command: float = 0.0
    """[m/s, rad/s, m]; the command is known exactly."""
    t_sync: float = 0.01
    """[s]"""
    previous_action: float = 0.0
    """[-]; the robot knows its own action."""

    def channel_std(self) -> np.ndarray:
        """``(66,)`` float32 standard deviation per actor channel, in :data:`ACTOR_FIELDS` order."""
        std = np.zeros(ACTOR_OBSERVATION_SIZE, dtype=np.float32)
        for field in ACTOR_FIELDS:
            if field.name == "contact_frame_pose":
                std[field.start : field.start + 3] = self.contact_frame_position
                std[field.start + 3 : field.stop] = self.contact_frame_orientation
            else:
                std[field.slice] = getattr(self, field.name)
        return std


# ----------------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------------


@wp.func
def canonical_quat(q: wp.quat) -> wp.quat:
    """``q`` or ``−q``, whichever has ``w >= 0``: the same rotation shown one way only."""
    if q[3] < 0.0:
        return wp.quat(-q[0], -q[1], -q[2], -q[3])
    return q


@wp.func
def write_vec3(out: wp.array3d(dtype=float), world: int, robot: int, offset: int, value: wp.vec3):
    for i in range(3):
        out[world, robot, offset + i] = value[i]


@wp.func
def write_pose(out: wp.array3d(dtype=float), world: int, robot: int, offset: int, pose: wp.transform):
    position = wp.transform_get_translation(pose)
    rotation = canonical_quat(wp.transform_get_rotation(pose))
    for i in range(3):
        out[world, robot, offset + i] = position[i]
    for i in range(4):
        out[world, robot, offset + 3 + i] = rotation[i]


# ----------------------------------------------------------------------------------------------------
# kernels
# ----------------------------------------------------------------------------------------------------


@wp.kernel
def update_held_contact_frame_poses_kernel(
    base_poses: wp.array2d(dtype=wp.transform),
    payload_poses: wp.array(dtype=wp.transform),
    payload_T_contact_frame: wp.array2d(dtype=wp.transform),
    episode_step: wp.array(dtype=wp.int32),
    update_period: int,
    odometry_steps: int,
    masked_worlds: int,
    held_world_poses: wp.array2d(dtype=wp.transform),
    held_poses: wp.array2d(dtype=wp.transform),
):
    world, robot = wp.tid()
    step = episode_step[world]
    refresh = step == 0
    if update_period > 0 and world >= masked_worlds:
        refresh = refresh or (step % update_period) == 0
    if refresh:
        held_world_poses[world, robot] = wp.transform_multiply(payload_poses[world], payload_T_contact_frame[world, robot])
    if refresh or step < odometry_steps:
        held_poses[world, robot] = wp.transform_multiply(wp.transform_inverse(base_poses[world, robot]), held_world_poses[world, robot])


@wp.kernel
def assemble_actor_observations_kernel(
    base_poses: wp.array2d(dtype=wp.transform),
    base_velocities: wp.array2d(dtype=wp.spatial_vector),
    joint_positions: wp.array3d(dtype=float),
    nominal_joint_positions: wp.array(dtype=float),
    joint_velocities: wp.array3d(dtype=float),
    held_contact_frame_poses: wp.array2d(dtype=wp.transform),
    contact_frame_commands: wp.array2d(dtype=wp.vec4),
    episode_time: wp.array(dtype=float),
    previous_actions: wp.array3d(dtype=float),
    visible_time: float,
    masked_worlds: int,
    t_sync_clip: float,
    observations: wp.array3d(dtype=float),
):
    world, robot = wp.tid()
    rotation = wp.transform_get_rotation(base_poses[world, robot])
    velocity = base_velocities[world, robot]
    write_vec3(observations, world, robot, OFFSET_LINEAR_VELOCITY, wp.quat_rotate_inv(rotation, wp.spatial_top(velocity)))
    write_vec3(observations, world, robot, OFFSET_ANGULAR_VELOCITY, wp.quat_rotate_inv(rotation, wp.spatial_bottom(velocity)))
    write_vec3(observations, world, robot, OFFSET_GRAVITY, projected_gravity(rotation))
    for j in range(joint_positions.shape[2]):
        observations[world, robot, OFFSET_JOINT_POSITIONS + j] = joint_positions[world, robot, j] - nominal_joint_positions[j]
        observations[world, robot, OFFSET_JOINT_VELOCITIES + j] = joint_velocities[world, robot, j]
    t = episode_time[world]
    if t < visible_time or world >= masked_worlds:
        write_pose(observations, world, robot, OFFSET_CONTACT_FRAME_POSE, held_contact_frame_poses[world, robot])
    else:
        for i in range(7):
            observations[world, robot, OFFSET_CONTACT_FRAME_POSE + i] = 0.0
    command = contact_frame_commands[world, robot]
    for i in range(4):
        observations[world, robot, OFFSET_COMMAND + i] = command[i]
    observations[world, robot, OFFSET_T_SYNC] = wp.clamp(t, 0.0, t_sync_clip)
    for k in range(previous_actions.shape[2]):
        observations[world, robot, OFFSET_PREVIOUS_ACTION + k] = previous_actions[world, robot, k]


@wp.kernel
def add_observation_noise_kernel(
    observations: wp.array3d(dtype=float),
    channel_std: wp.array(dtype=float),
    seed: int,
    step_counter: wp.array(dtype=wp.int32),
    noisy_observations: wp.array3d(dtype=float),
):
    world, robot = wp.tid()
    robot_count = observations.shape[1]
    state = stream_for(seed, step_counter[0], world * robot_count + robot)
    for c in range(observations.shape[2]):
        # Draw for every channel, even noise-free ones, so a channel's numbers never depend on the config.
        noise = wp.randn(state)
        noisy_observations[world, robot, c] = observations[world, robot, c] + channel_std[c] * noise


@wp.kernel
def assemble_critic_observations_kernel(
    actor_observations: wp.array3d(dtype=float),
    payload_poses: wp.array(dtype=wp.transform),
    target_payload_poses: wp.array(dtype=wp.transform),
    payload_velocities: wp.array(dtype=wp.spatial_vector),
    critic_observations: wp.array3d(dtype=float),
):
    # One thread per (world, robot, block): blocks 0..N-1 copy the actor observations of robots
    # r, r+1, ... (cyclic); block N, where launched, writes the privileged payload state.
    world, robot, block = wp.tid()
    robot_count = actor_observations.shape[1]
    if block < robot_count:
        source = (robot + block) % robot_count
        offset = block * ACTOR_SIZE
        for c in range(ACTOR_SIZE):
            critic_observations[world, robot, offset + c] = actor_observations[world, source, c]
        return
    offset = robot_count * ACTOR_SIZE
    payload = payload_poses[world]
    write_pose(critic_observations, world, robot, offset, wp.transform_multiply(wp.transform_inverse(target_payload_poses[world]), payload))
    rotation = wp.transform_get_rotation(payload)
    velocity = payload_velocities[world]
    write_vec3(critic_observations, world, robot, offset + 7, wp.quat_rotate_inv(rotation, wp.spatial_top(velocity)))
    write_vec3(critic_observations, world, robot, offset + 10, wp.quat_rotate_inv(rotation, wp.spatial_bottom(velocity)))


# ----------------------------------------------------------------------------------------------------
# launch wrappers
# ----------------------------------------------------------------------------------------------------


def update_held_contact_frame_poses(
    base_poses: wp.array,
    payload_poses: wp.array,
    payload_T_contact_frame: wp.array,
    episode_step: wp.array,
    config: ObservationConfig,
    held_poses: wp.array,
    held_world_poses: wp.array,
    lift_start_time: float,
) -> None:
    """Refreshes the shown ``bT_cf = base⁻¹ ∘ payload ∘ plT_cf`` where a refresh is due.

    A refresh is due at a world's first step (``episode_step == 0``) and every
    ``config.contact_frame_update_period`` steps after (never, for rate 0, nor in a world in the ``cf_init`` mode:
    :meth:`ObservationConfig.masked_world_count`). It also keeps the refreshed frame in the
    world (``payload ∘ plT_cf``). Between refreshes the shown pose is that world frame in the current base frame while
    ``config.contact_frame_hold`` keeps it in the world (``odometry``: always; ``lift``: before ``lift_start_time``),
    else the pose as last shown.

    Args:
        base_poses: ``(world, robot)`` transform, robot base in the world [m, unit quaternion].
        payload_poses: ``(world,)`` transform, payload root in the world.
        payload_T_contact_frame: ``(world, robot)`` transform, ``plT_cf``.
        episode_step: ``(world,)`` int32 control steps since the episode started.
        config: update rate and hold.
        held_poses: ``(world, robot)`` transform, the shown pose in the base frame, updated in place.
        held_world_poses: ``(world, robot)`` transform, the contact frame in the world at its last refresh, updated in
            place where due.
        lift_start_time: episode time [s] at which the lift starts (the ``lift`` hold's switch), the command timeline's.
    """
    wp.launch(
        update_held_contact_frame_poses_kernel,
        dim=held_poses.shape,
        inputs=[base_poses, payload_poses, payload_T_contact_frame, episode_step, config.contact_frame_update_period,
                config.contact_frame_odometry_steps(lift_start_time), config.masked_world_count(held_poses.shape[0])],
        outputs=[held_world_poses, held_poses],
        device=held_poses.device,
    )


def assemble_actor_observations(
    base_poses: wp.array,
    base_velocities: wp.array,
    joint_positions: wp.array,
    nominal_joint_positions: wp.array,
    joint_velocities: wp.array,
    held_contact_frame_poses: wp.array,
    contact_frame_commands: wp.array,
    episode_time: wp.array,
    previous_actions: wp.array,
    config: ObservationConfig,
    observations: wp.array,
) -> None:
    """Noise-free actor observations (:data:`ACTOR_FIELDS`).

    Args:
        base_poses: ``(world, robot)`` transform, robot base in the world [m, unit quaternion].
        base_velocities: ``(world, robot)`` spatial_vector (COM linear [m/s], angular [rad/s]), world frame,
            as Newton's ``body_qd``.
        joint_positions: ``(world, robot, 18)`` float [rad].
        nominal_joint_positions: ``(18,)`` float nominal pose [rad].
        joint_velocities: ``(world, robot, 18)`` float [rad/s].
        held_contact_frame_poses: ``(world, robot)`` transform, from :func:`update_held_contact_frame_poses`.
        contact_frame_commands: ``(world, robot)`` vec4, from ``commands.compute_contact_frame_commands``.
        episode_time: ``(world,)`` float time since the episode started [s].
        previous_actions: ``(world, robot, 9)`` float [-].
        config: ``cf_init`` mode and clock clip.
        observations: ``(world, robot, 66)`` float output.
    """
    if observations.shape[2] != ACTOR_OBSERVATION_SIZE:
        raise ValueError(f"observations need {ACTOR_OBSERVATION_SIZE} entries per robot, have {observations.shape[2]}")
    wp.launch(
        assemble_actor_observations_kernel,
        dim=observations.shape[:2],
        inputs=[
            base_poses,
            base_velocities,
            joint_positions,
            nominal_joint_positions,
            joint_velocities,
            held_contact_frame_poses,
            contact_frame_commands,
            episode_time,
            previous_actions,
            config.visible_time,
            config.masked_world_count(observations.shape[0]),
            config.t_sync_clip,
        ],
        outputs=[observations],
        device=observations.device,
    )


def add_observation_noise(
    observations: wp.array, channel_std: wp.array, seed: int, step_counter: wp.array, noisy_observations: wp.array
) -> None:
    """Adds Gaussian noise, one stream per (seed, step, world, robot), so a run replays from its seed.

    Args:
        observations: ``(world, robot, channel)`` float clean observations.
        channel_std: ``(channel,)`` float standard deviation per channel (``ObservationNoiseConfig.channel_std``).
        seed: run seed.
        step_counter: ``(1,)`` int32 global step index on the device (monotonic over the run).
        noisy_observations: ``(world, robot, channel)`` float output (may not alias ``observations`` on
            purpose: the critic can keep the clean copy).
    """
    wp.launch(
        add_observation_noise_kernel,
        dim=observations.shape[:2],
        inputs=[observations, channel_std, seed, step_counter],
        outputs=[noisy_observations],
        device=noisy_observations.device,
    )


def assemble_critic_observations(
    actor_observations: wp.array,
    payload_poses: wp.array,
    target_payload_poses: wp.array,
    payload_velocities: wp.array,
    critic_observations: wp.array,
    payload_state: bool = True,
) -> None:
    """Critic observations: every robot's actor observation in cyclic order from r, then payload state.

    Args:
        actor_observations: ``(world, robot, 66)`` float (clean or noisy, the caller's choice).
        payload_poses: ``(world,)`` transform, payload root in the world [m, unit quaternion].
        target_payload_poses: ``(world,)`` transform, integrated target payload pose.
        payload_velocities: ``(world,)`` spatial_vector (COM linear [m/s], angular [rad/s]), world frame.
        critic_observations: ``(world, robot, 66·robot + 13)`` float output (``66·robot`` without the payload state).
        payload_state: append the payload state (False: the robots' inputs only; the payload's arrays are unread).
    """
    world_count, robot_count = actor_observations.shape[:2]
    size = critic_observation_size(robot_count, payload_state)
    if critic_observations.shape[2] != size:
        raise ValueError(f"critic observations need {size} entries, have {critic_observations.shape[2]}")
    wp.launch(
        assemble_critic_observations_kernel,
        dim=(world_count, robot_count, robot_count + (1 if payload_state else 0)),
        inputs=[actor_observations, payload_poses, target_payload_poses, payload_velocities],
        outputs=[critic_observations],
        device=critic_observations.device,
    )
