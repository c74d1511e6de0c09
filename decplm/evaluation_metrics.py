"""The paper's evaluation metrics as pure NumPy functions of recorded episodes.

Everything here takes arrays shaped ``(episode, time, ...)`` sampled once per control step, with an ``alive``
mask ``(episode, time)`` that is True while the episode runs (a sample taken after the episode ended, or on the
step it ended, is not alive: the environment has already reset that world). No Warp, no torch: the functions
are tested against synthetic trajectories whose answers are known.

Time windows (episode time [s], :class:`MetricWindows`; the episode timeline is pinch from 0 s, lift command
from 3 s, move commands from 5 s, end at 14 s):

* **move window** ``[5, 14]`` s: linear velocity and yaw-rate errors (the planar commands are active);
* **hold window** ``[5, 14]`` s: height error, the "never lifted" check and the normal force after lift (the
  height command has been active for 2 s, time enough to reach it).

Definitions (per episode first, then over episodes):

* ``lin_vel_error`` [m/s]: RMS over the alive samples of the move window and over both axes x and y of
  ``v_payload - v_command``, the payload's planar velocity in its heading frame (its root's yaw) against the
  commanded ``(v_x, v_y)``: ``sqrt(mean_t((e_x² + e_y²) / 2))``. Averaged over episodes with at least one such
  sample.
* ``ang_vel_error`` [rad/s]: RMS over the same samples of ``w_z - w_command`` (world z angular velocity).
* ``height_error`` [m]: RMS over the alive samples of the hold window of ``h - h_command``, ``h`` the payload
  root's height above its resting height (for a level payload: the clearance of its lowest point, as the
  command means). Averaged like the velocity errors.
* ``drop_rate`` [%]: episodes where the payload dropped (the environment's drop termination fired: tilt beyond
  ``TerminationConfig.max_payload_tilt``, a log's roll about its own length not counting as tilt
  (``decplm.kernels.terminations.payload_tilt``), or height lagging the command by more than ``max_height_deficit`` after
  ``height_check_time``) or never lifted: it reached the hold window but was never within ``lift_tolerance``
  of the commanded height there.
* ``fall_rate`` [%]: robot-failure rate, episodes where a robot fell (base below ``min_base_height`` or tilted
  beyond ``max_base_tilt``) or two robots touched each other (any contact between shapes of two different
  robots, as reported by the physics contacts).
* ``normal_force_per_robot`` [N]: per robot index, the mean pad normal force over the alive samples of the hold
  window, pooled over episodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MetricWindows:
    """Time windows and tolerances of the metrics."""

    move_window: tuple[float, float] = (5.0, 14.0)
    """Episode time [s] over which velocity errors are measured (the move commands are active from 5 s)."""
    hold_window: tuple[float, float] = (5.0, 14.0)
    """Episode time [s] over which height error, lift success and normal force are measured (2 s after the
    height command starts at 3 s)."""
    lift_tolerance: float = 0.05
    """An episode whose payload is never within this distance [m] of the commanded height during the hold window
    counts as a drop ("never lifted")."""


PAD_SLIDE_DISTANCE = 0.03
"""How far [m] a pad must have moved over the payload from its place at the lift start for
:attr:`EpisodeTraces.pad_slide_time`. A pad that holds settles by about as much: in the shipped team's held
episodes the pad that moved most ends a median 2.6 cm (the 90th percentile 4 cm) from where it sat at the lift
start on the 2-robot box, 12 cm on the 3-robot barrel; so the time tells when a pad had moved this far, and a slip
shows as an early time."""


@dataclass
class EpisodeTraces:
    """Recorded episodes, one sample per control step. ``E`` episodes, ``T`` samples, ``R`` robots.

    Attributes:
        time: ``(T,)`` episode time [s] of each sample.
        alive: ``(E, T)`` bool, the sample belongs to the running episode.
        payload_position: ``(E, T, 3)`` payload root position, world frame [m].
        payload_rotation: ``(E, T, 4)`` payload root orientation, quaternion (x, y, z, w).
        payload_linear_velocity: ``(E, T, 3)`` world frame [m/s].
        payload_angular_velocity: ``(E, T, 3)`` world frame [rad/s].
        command: ``(E, T, 4)`` active command (v_x, v_y [m/s] in the payload heading frame, w_z [rad/s], h [m]).
        rest_height: ``(E,)`` payload root height at rest [m].
        normal_force: ``(E, T, R)`` pad normal force [N].
        payload_dropped: ``(E,)`` bool, the environment's drop termination fired.
        robot_fallen: ``(E, R)`` bool, the robot fell.
        robot_contact: ``(E, R)`` bool, the robot touched another robot.
        unstable: ``(E,)`` bool, the simulation went non-finite or exploded (reported apart).
        robot_contact_time: ``(E,)`` episode time [s] at which robots of the episode first touched (NaN: never).
        least_robot_gap: ``(E,)`` the least distance [m] between two robots' leg segments over the episode
            (:attr:`~decplm.sim.plm_env.PLMEnvConfig.measure_robot_gaps`; NaN: not measured, or one robot).
        pad_shift: ``(E, R, 3)`` how far each pad moved over the payload from the lift start to the episode's last
            sample, in the payload's frame [m] (a pad creeping round a barrel, or the payload sinking in the pinch);
            NaN where the episode ended before the lift started.
        pad_slide_time: ``(E, R)`` episode time [s] at which each pad had first moved :data:`PAD_SLIDE_DISTANCE` over
            the payload from where it sat at the lift start (NaN: never): whether a pad slips in the lift or in the walk.
        robot_contact_pair: ``(E, 2)`` int, the two robots nearest each other (their leg segments) at the step robots
            first touched: which neighbours met, as far as the gaps tell (the contact sensor flags only the world);
            -1 where robots never touched or the gaps were not measured.
    """

    time: np.ndarray
    alive: np.ndarray
    payload_position: np.ndarray
    payload_rotation: np.ndarray
    payload_linear_velocity: np.ndarray
    payload_angular_velocity: np.ndarray
    command: np.ndarray
    rest_height: np.ndarray
    normal_force: np.ndarray
    payload_dropped: np.ndarray
    robot_fallen: np.ndarray
    robot_contact: np.ndarray
    unstable: np.ndarray
    robot_contact_time: np.ndarray
    least_robot_gap: np.ndarray
    pad_shift: np.ndarray
    pad_slide_time: np.ndarray
    robot_contact_pair: np.ndarray

    @property
    def episode_count(self) -> int:
        return int(self.alive.shape[0])

    @property
    def robot_count(self) -> int:
        return int(self.normal_force.shape[2])


# ----------------------------------------------------------------------------------------------------
# frames
# ----------------------------------------------------------------------------------------------------


def yaw_of_quaternions(q: np.ndarray) -> np.ndarray:
    """Yaw [rad] (rotation about world z of the frame's x axis) of quaternions ``(..., 4)`` (x, y, z, w)."""
    x, y, z, w = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def rotate_into_frame(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """World vectors ``v`` ``(N, ..., 3)`` expressed in the frames of orientations ``q`` ``(N, 4)`` (x, y, z, w), the
    ``n``-th frame for ``v[n]``: the inverse rotation (scipy's)."""
    from scipy.spatial.transform import Rotation

    to_frame = Rotation.from_quat(np.asarray(q, dtype=np.float64)).inv().as_matrix()  # (N, 3, 3)
    return np.einsum("nij,n...j->n...i", to_frame, v)


def heading_frame_planar_velocity(linear_velocity: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """World-frame velocities ``(..., 3)`` expressed in the heading frame of yaw ``(...)``: ``(..., 2)`` (x, y)."""
    c, s = np.cos(yaw), np.sin(yaw)
    vx, vy = linear_velocity[..., 0], linear_velocity[..., 1]
    return np.stack([c * vx + s * vy, -s * vx + c * vy], axis=-1)


def window_mask(time: np.ndarray, window: tuple[float, float]) -> np.ndarray:
    """``(T,)`` bool: samples with ``window[0] <= time <= window[1]`` (a small slack for float clocks)."""
    eps = 1e-6
    return (time >= window[0] - eps) & (time <= window[1] + eps)


# ----------------------------------------------------------------------------------------------------
# per-episode metrics
# ----------------------------------------------------------------------------------------------------


def masked_rms(error: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per-episode RMS of ``error`` over the masked samples and any trailing component axis.

    Args:
        error: ``(E, T)`` or ``(E, T, k)``.
        mask: ``(E, T)`` bool.

    Returns:
        ``(E,)``; NaN for an episode with no masked sample.
    """
    error = np.asarray(error, dtype=np.float64)
    squared = error**2 if error.ndim == 2 else (error**2).mean(axis=-1)
    count = mask.sum(axis=1)
    total = np.where(mask, squared, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, np.sqrt(total / np.maximum(count, 1)), np.nan)


def linear_velocity_errors(traces: EpisodeTraces, windows: MetricWindows = MetricWindows()) -> np.ndarray:
    """``(E,)`` RMS planar velocity error [m/s] over the move window (see the module docstring)."""
    yaw = yaw_of_quaternions(traces.payload_rotation)
    velocity = heading_frame_planar_velocity(traces.payload_linear_velocity, yaw)
    mask = traces.alive & window_mask(traces.time, windows.move_window)[None]
    return masked_rms(velocity - traces.command[..., :2], mask)


def yaw_rate_errors(traces: EpisodeTraces, windows: MetricWindows = MetricWindows()) -> np.ndarray:
    """``(E,)`` RMS yaw-rate error [rad/s] over the move window."""
    mask = traces.alive & window_mask(traces.time, windows.move_window)[None]
    return masked_rms(traces.payload_angular_velocity[..., 2] - traces.command[..., 2], mask)


def payload_heights(traces: EpisodeTraces) -> np.ndarray:
    """``(E, T)`` payload root height above its resting height [m]."""
    return traces.payload_position[..., 2] - traces.rest_height[:, None]


def height_errors(traces: EpisodeTraces, windows: MetricWindows = MetricWindows()) -> np.ndarray:
    """``(E,)`` RMS height error [m] over the hold window."""
    mask = traces.alive & window_mask(traces.time, windows.hold_window)[None]
    return masked_rms(payload_heights(traces) - traces.command[..., 3], mask)


def never_lifted(traces: EpisodeTraces, windows: MetricWindows = MetricWindows()) -> np.ndarray:
    """``(E,)`` bool: the episode reached the hold window and its payload was never within ``lift_tolerance`` [m]
    of the commanded height there. Episodes that ended before the window are not counted here."""
    mask = traces.alive & window_mask(traces.time, windows.hold_window)[None]
    close = np.abs(payload_heights(traces) - traces.command[..., 3]) <= windows.lift_tolerance
    return mask.any(axis=1) & ~(close & mask).any(axis=1)


def dropped_episodes(traces: EpisodeTraces, windows: MetricWindows = MetricWindows()) -> np.ndarray:
    """``(E,)`` bool: the payload dropped (termination) or never lifted."""
    return np.asarray(traces.payload_dropped, dtype=bool) | never_lifted(traces, windows)


def failed_episodes(traces: EpisodeTraces) -> np.ndarray:
    """``(E,)`` bool: a robot fell or two robots touched."""
    return np.asarray(traces.robot_fallen, dtype=bool).any(axis=1) | np.asarray(traces.robot_contact, dtype=bool).any(axis=1)


def normal_force_per_robot(traces: EpisodeTraces, windows: MetricWindows = MetricWindows()) -> np.ndarray:
    """``(R,)`` mean pad normal force [N] per robot index over the hold window's alive samples of all episodes
    (NaN for a robot with no such sample)."""
    mask = traces.alive & window_mask(traces.time, windows.hold_window)[None]
    count = mask.sum()
    if count == 0:
        return np.full(traces.robot_count, np.nan)
    return np.where(mask[..., None], traces.normal_force, 0.0).sum(axis=(0, 1)) / count


# ----------------------------------------------------------------------------------------------------
# summary
# ----------------------------------------------------------------------------------------------------


def _mean_or_nan(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else float("nan")


def _median_or_nan(values: np.ndarray) -> float:
    finite = np.asarray(values, dtype=float)
    finite = finite[np.isfinite(finite)]
    return float(np.median(finite)) if finite.size else float("nan")


def percent(flags: np.ndarray) -> float:
    """Share of True entries of ``flags`` in percent (NaN for no entries)."""
    flags = np.asarray(flags, dtype=bool)
    return float(100.0 * flags.mean()) if flags.size else float("nan")


def summarize(traces: EpisodeTraces, windows: MetricWindows = MetricWindows()) -> dict:
    """The SPEC 7 metrics of a set of episodes (see the module docstring for each definition).

    Returns:
        ``lin_vel_error``, ``ang_vel_error``, ``height_error``, ``drop_rate``, ``fall_rate``,
        ``normal_force_per_robot`` (list), and the counts behind them: ``episodes``, ``dropped_episodes``,
        ``failed_episodes`` (split into ``fallen_episodes``, a robot fell, and ``robot_contact_episodes``, two
        robots touched; an episode can count in both), ``never_lifted_episodes``, ``unstable_episodes``, and
        ``least_robot_gap``, the median over episodes of each one's least distance [m] between two robots' leg
        segments (NaN where none was measured): how much room a team keeps, which the contact count only shows once
        it is gone.
    """
    dropped = dropped_episodes(traces, windows)
    failed = failed_episodes(traces)
    return {
        "lin_vel_error": _mean_or_nan(linear_velocity_errors(traces, windows)),
        "ang_vel_error": _mean_or_nan(yaw_rate_errors(traces, windows)),
        "height_error": _mean_or_nan(height_errors(traces, windows)),
        "drop_rate": percent(dropped),
        "fall_rate": percent(failed),
        "normal_force_per_robot": [float(f) for f in normal_force_per_robot(traces, windows)],
        "episodes": traces.episode_count,
        "dropped_episodes": int(dropped.sum()),
        "failed_episodes": int(failed.sum()),
        "never_lifted_episodes": int(never_lifted(traces, windows).sum()),
        "fallen_episodes": int(np.asarray(traces.robot_fallen, dtype=bool).any(axis=1).sum()),
        "robot_contact_episodes": int(np.asarray(traces.robot_contact, dtype=bool).any(axis=1).sum()),
        "unstable_episodes": int(np.asarray(traces.unstable, dtype=bool).sum()),
        "least_robot_gap": _median_or_nan(traces.least_robot_gap),
    }


def nearest_pair(gaps: np.ndarray) -> np.ndarray:
    """``(n, 2)`` the two robots nearest each other in each of ``n`` worlds, lower index first, from ``(n, R)`` each
    robot's least distance to another robot: the closest pair's distance is each one's least, so theirs are the two
    smallest (ties go to the lower indices)."""
    return np.sort(np.argsort(np.asarray(gaps), axis=1, kind="stable")[:, :2], axis=1)


def concatenate(parts: list[EpisodeTraces]) -> EpisodeTraces:
    """Episodes of several recordings with the same time axis, as one."""
    if not parts:
        raise ValueError("no traces to concatenate")
    fields = {name: np.concatenate([getattr(p, name) for p in parts]) for name in EpisodeTraces.__dataclass_fields__ if name != "time"}
    return EpisodeTraces(time=parts[0].time, **fields)
