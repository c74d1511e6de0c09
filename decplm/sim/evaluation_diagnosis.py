"""Why an evaluation's episodes fail: diagnoses ``decplm eval plm --diagnose`` adds to its JSON.

Each reads an evaluation's recorded traces (:class:`decplm.evaluation_metrics.EpisodeTraces`), so it costs no
extra simulation:

* ``drops``: every episode's outcome and, for a drop, how it came: :func:`drop_diagnosis`;
* ``tracking``: whether the team turns and walks as much as it is commanded: :func:`tracking_diagnosis`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from decplm.errors import DecplmError
from decplm.evaluation_metrics import EpisodeTraces, MetricWindows, never_lifted

if TYPE_CHECKING:
    from decplm.sim.evaluation import EvaluationResult

DIAGNOSES = ("drops", "tracking")
"""What ``--diagnose`` takes (comma-separated)."""
PRESS_FORCE = 1.0
"""A pad pressing more than this [N] counts as pressing (first press, release)."""


def diagnose(result: EvaluationResult, windows: MetricWindows, names: tuple[str, ...]) -> dict:
    """``{name: diagnosis}`` of ``result`` for each of ``names`` (a subset of :data:`DIAGNOSES`).

    Raises:
        DecplmError: an unknown name.
    """
    unknown = [name for name in names if name not in DIAGNOSES]
    if unknown:
        raise DecplmError(f"unknown diagnosis {', '.join(unknown)}: expected some of {', '.join(DIAGNOSES)}")
    out = {}
    for name in names:
        if name == "drops":
            env = result.env
            out[name] = drop_diagnosis(result.traces, windows, env.config.terminations.max_payload_tilt,
                                       np.asarray(env.payload_roll_axis, dtype=np.float64))
        else:
            out[name] = tracking_diagnosis(result.traces, windows)
    return out


# ----------------------------------------------------------------------------------------------------
# drops
# ----------------------------------------------------------------------------------------------------


def drop_diagnosis(traces: EpisodeTraces, windows: MetricWindows, tilt_limit: float, roll_axis: np.ndarray) -> dict:
    """Every episode's outcome and how a drop came, and the drop rate split by move command.

    Args:
        traces: the evaluation's episodes.
        windows: the protocol's windows (the move's start, the never-lifted rule).
        tilt_limit: the drop check's largest payload tilt [rad].
        roll_axis: ``(3,)`` the payload's own axis the drop check lets it roll about (a log's length), zero for none.

    Returns:
        ``per_episode``: for each episode its ``outcome`` (dropped, never lifted, robot fell, robots touched, held),
        ``cause`` of a drop (``tilt``: tilted past 90 % of the limit at its end, else ``lagging its height``),
        ``fallen_robots`` (the robots that fell, by index; a fall ends the episode, so ``end_time`` is when),
        ``robot_contact_time`` [s] (when robots first touched; None: never), ``touching_robots`` (the two robots
        nearest each other then, by index: the pair that met; None: never, or not measured), ``least_robot_gap`` [m] (the least
        distance between two robots' leg segments; None: not measured),
        ``end_time`` [s], ``raised`` [m] (payload height over its rest height at the end), ``commanded_height`` [m],
        ``tilt_at_end`` [rad] and ``tilt_0.2_time``/``tilt_0.4_time`` [s] (the tilt as the drop check measures it first
        past 0.2 / 0.4 rad), ``turn_0.2_time``/``turn_0.5_time`` [s] (turned from the start about any axis: a log
        rolling between the pads), ``turn_axis_payload_frame`` and ``turn_angle`` [rad] (start to end, in the
        payload's start frame), ``yaw_turn`` [rad], ``pad_force_last_second`` [N] per pad, ``pad_first_press_time``
        and ``pad_release_time`` [s] per pad (:func:`release_time`; None: never), ``pad_shift`` [m] per pad (how far
        it moved over the payload from the lift start to the end, in the payload's frame: x, y, z) and ``pad_slide``
        [m] (its length; both None for an episode that ended before the lift started), ``pad_slide_time`` [s] per pad
        (when it had first moved :data:`~decplm.evaluation_metrics.PAD_SLIDE_DISTANCE` over the payload; None:
        never), ``move_command`` (v_x, v_y [m/s] in
        the payload's heading frame, w_z [rad/s]; None for an episode that ended before the move);
        ``drop_rate_by_command`` (:func:`drop_rate_by_command`); ``payload_tilt_limit``, ``payload_roll_axis``.
    """
    from scipy.spatial.transform import Rotation

    lifted_never = never_lifted(traces, windows)
    roll_axis = np.asarray(roll_axis, dtype=np.float64)
    time = traces.time
    dt = float(time[1] - time[0]) if len(time) > 1 else 0.02
    rounded = lambda value, digits=2: None if value is None else round(float(value), digits)

    def first_time(mask: np.ndarray) -> float | None:
        return rounded(time[np.argmax(mask)]) if mask.any() else None

    episodes = []
    for e in range(traces.episode_count):
        alive = np.flatnonzero(traces.alive[e])
        # The step an episode ends on gives its flags, but its state is already the next episode's start: the
        # state read here is the last step's before it.
        last = int(alive[-1]) if len(alive) else 0
        rotations = Rotation.from_quat(traces.payload_rotation[e, : last + 1])
        if np.any(roll_axis):  # as the drop check measures it (decplm.kernels.terminations.payload_tilt)
            tilt = np.arcsin(np.clip(np.abs(rotations.apply(roll_axis)[:, 2]), 0.0, 1.0))
        else:
            tilt = np.arccos(np.clip(rotations.apply([0.0, 0.0, 1.0])[:, 2], -1.0, 1.0))
        rotvec = (rotations[0].inv() * rotations[-1]).as_rotvec()  # in the payload's start frame
        angle = float(np.linalg.norm(rotvec))
        yaw = np.unwrap(rotations.as_euler("ZYX")[:, 0])
        turn = (rotations[0].inv() * rotations).magnitude()
        forces = traces.normal_force[e, : last + 1]  # (steps, robot)
        second = max(0, last + 1 - round(1.0 / dt))
        unshifted = bool(np.isnan(traces.pad_shift[e]).any())  # ended before the lift started
        cause = None
        if traces.payload_dropped[e]:  # the last state before the end shows the tilt that ended it, or nearly
            cause = "tilt" if tilt[-1] > 0.9 * tilt_limit else "lagging its height"
        episodes.append({
            "episode": e,
            "outcome": _outcome(traces, lifted_never, e),
            "cause": cause,
            "fallen_robots": [int(r) for r in np.flatnonzero(traces.robot_fallen[e])],
            "robot_contact_time": None if np.isnan(traces.robot_contact_time[e]) else rounded(traces.robot_contact_time[e]),
            "touching_robots": None if traces.robot_contact_pair[e, 0] < 0 else [int(r) for r in traces.robot_contact_pair[e]],
            "least_robot_gap": None if np.isnan(traces.least_robot_gap[e]) else rounded(traces.least_robot_gap[e], 3),
            "end_time": rounded(time[min(last + 1, len(time) - 1)]),
            "raised": rounded(traces.payload_position[e, last, 2] - traces.rest_height[e], 3),
            "commanded_height": rounded(traces.command[e, last, 3], 3),
            "tilt_at_end": rounded(tilt[-1], 3),
            **{f"tilt_{x}_time": first_time(tilt > x) for x in (0.2, 0.4)},
            **{f"turn_{x}_time": first_time(turn > x) for x in (0.2, 0.5)},
            "turn_axis_payload_frame": [round(float(v), 2) for v in (rotvec / angle if angle > 1e-6 else rotvec)],
            "turn_angle": round(angle, 3),
            "yaw_turn": round(float(yaw[-1] - yaw[0]), 3),
            "pad_force_last_second": [round(float(v), 1) for v in forces[second:].mean(axis=0)],
            "pad_first_press_time": [first_time(f > PRESS_FORCE) for f in forces.T],
            "pad_release_time": [release_time(time[: last + 1], f) for f in forces.T],
            "pad_shift": None if unshifted else [[round(float(v), 3) for v in shift] for shift in traces.pad_shift[e]],
            "pad_slide": None if unshifted else [round(float(v), 3) for v in np.linalg.norm(traces.pad_shift[e], axis=1)],
            "pad_slide_time": [None if np.isnan(t) else rounded(t) for t in traces.pad_slide_time[e]],
            "move_command": ([round(float(v), 3) for v in traces.command[e, last, :3]]
                             if time[last] >= windows.move_window[0] else None),
        })
    return {
        "payload_tilt_limit": float(tilt_limit),
        "payload_roll_axis": roll_axis.tolist(),
        "drop_rate_by_command": drop_rate_by_command(episodes),
        "per_episode": episodes,
    }


def drop_rate_by_command(episodes: list[dict]) -> dict:
    """For each move-command magnitude (|v_x|, |v_y|, |w_z|, planar speed), the drop rate [%] of the episodes that
    reached the move with it at most its median (``low``) and above it (``high``), with the median and the two counts:
    which motion loses the payload. ``episodes`` are :func:`drop_diagnosis` rows; ``{}`` with fewer than two moved."""
    moved = [e for e in episodes if e["move_command"] is not None]
    if len(moved) < 2:
        return {}
    command = np.array([e["move_command"] for e in moved])
    dropped = np.array([e["outcome"] == "dropped" for e in moved])
    magnitudes = {"v_x": np.abs(command[:, 0]), "v_y": np.abs(command[:, 1]), "w_z": np.abs(command[:, 2]),
                  "speed": np.hypot(command[:, 0], command[:, 1])}
    rate = lambda mask: round(100.0 * float(dropped[mask].mean()), 1) if mask.any() else None
    out = {}
    for name, value in magnitudes.items():
        median = float(np.median(value))
        low, high = value <= median, value > median
        out[name] = {"median": round(median, 3), "drop_rate_low": rate(low), "drop_rate_high": rate(high),
                     "episodes_low": int(low.sum()), "episodes_high": int(high.sum())}
    return out


def release_time(time: np.ndarray, force: np.ndarray, threshold: float = PRESS_FORCE, held: float = 0.5) -> float | None:
    """When a pad that had pressed more than ``threshold`` [N] for ``held`` [s] on end first stopped doing so [s]
    (None: it never let go; the bounce of a pad's first touch does not count)."""
    pressed = force > threshold
    need = max(1, int(round(held / (time[1] - time[0])))) if len(time) > 1 else 1
    run = 0
    for i, on in enumerate(pressed):
        if on:
            run += 1
        elif run >= need:
            return round(float(time[i]), 2)
        else:
            run = 0
    return None


def _outcome(traces: EpisodeTraces, lifted_never: np.ndarray, e: int) -> str:
    if traces.payload_dropped[e]:
        return "dropped"
    if lifted_never[e]:
        return "never lifted"
    if traces.robot_fallen[e].any():
        return "robot fell"
    return "robots touched" if traces.robot_contact[e].any() else "held"


# ----------------------------------------------------------------------------------------------------
# tracking
# ----------------------------------------------------------------------------------------------------


def tracking_diagnosis(traces: EpisodeTraces, windows: MetricWindows) -> dict:
    """Whether the team turns and walks as commanded, over each episode's move window while it runs.

    Per episode (those with two or more samples in the move): the commanded yaw rate's mean [rad/s] against the
    payload's, the commanded planar speed's mean [m/s] against the payload's. Across them, ``yaw_rate`` and ``speed``:
    achieved = ``gain`` · commanded + ``offset``, least squares, with the ``correlation`` (all None where the commands
    do not vary; the correlation None where the achieved values do not): a gain under 1 is a team that under-turns or under-walks. ``yaw_rate_rms_within`` [rad/s] is the
    per-step RMS of the yaw rate about its episode's mean: a payload that wobbles in yaw while following on average.
    """
    start, end = windows.move_window
    in_window = (traces.time >= start) & (traces.time < end)
    rows = []
    for e in range(traces.episode_count):
        steps = in_window & traces.alive[e]
        if steps.sum() < 2:
            continue  # ended before the move
        command = traces.command[e, steps]
        yaw_rate = traces.payload_angular_velocity[e, steps, 2]
        speed = np.linalg.norm(traces.payload_linear_velocity[e, steps, :2], axis=1)
        rows.append((command[:, 2].mean(), yaw_rate.mean(), float(np.sqrt(((yaw_rate - yaw_rate.mean()) ** 2).mean())),
                     np.linalg.norm(command[:, :2], axis=1).mean(), speed.mean()))
    rows = np.array(rows, dtype=np.float64).reshape(-1, 5)
    return {
        "move_window": [float(start), float(end)],
        "episodes_in_the_move": len(rows),
        "yaw_rate": _fit(rows[:, 0], rows[:, 1]),
        "speed": _fit(rows[:, 3], rows[:, 4]),
        "yaw_rate_rms_within": round(float(np.sqrt((rows[:, 2] ** 2).mean())), 3) if len(rows) else None,
        "per_episode": [{"yaw_rate_commanded": round(float(a), 3), "yaw_rate": round(float(b), 3),
                         "speed_commanded": round(float(c), 3), "speed": round(float(d), 3)} for a, b, _, c, d in rows],
    }


def _fit(commanded: np.ndarray, achieved: np.ndarray) -> dict:
    if len(commanded) < 2 or np.ptp(commanded) == 0.0:
        return {"gain": None, "offset": None, "correlation": None}
    gain, offset = np.polyfit(commanded, achieved, 1)
    correlation = None if np.ptp(achieved) == 0.0 else round(float(np.corrcoef(commanded, achieved)[0, 1]), 3)
    return {"gain": round(float(gain), 3) + 0.0, "offset": round(float(offset), 3) + 0.0, "correlation": correlation}


__all__ = ["DIAGNOSES", "diagnose", "drop_diagnosis", "drop_rate_by_command", "release_time", "tracking_diagnosis"]
