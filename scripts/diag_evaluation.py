"""Take an evaluation's failures apart: how the payload drops (``drops``), when and where robots touch (``contacts``),
how the pinch lets go (``pinch``), how closely the team turns and walks as commanded (``tracking``), what the
policy's arm does for the pinch in the move (``armhold``).

``python scripts/diag_evaluation.py drops|contacts|pinch|tracking|armhold [--policy reference] [--payload P] [--robots N] [--mass M]
[--episodes 8] [--worlds 8] [--seed 0] [--low-level FILE] [--seconds 14] [--contact-height M] [--feedforward SHARE]
[--base-hold-gain G] [--json OUT.json]`` runs the evaluation protocol exactly as ``decplm eval plm`` does (the same
policy, context, seed and scene) and prints a JSON report. ``--feedforward`` sets the IK reference's carry
feed-forward (``PLMEnvConfig.arm_reference_feedforward``, off as shipped; ``decplm eval plm
--reference-feedforward``): what ``docs/results/plm_reference_carry.md`` measured; ``--base-hold-gain`` its base hold
(``arm_reference_base_hold_gain``, 3 as shipped; ``--reference-hold-gain``): what ``docs/results/loco_pinch_load.md``
measured. Both are for ``--policy reference`` only.

``drops`` (defaults: the log, 2 robots) reads the traces. For each episode: its outcome (dropped, never lifted, a
robot fell, robots touched, held), when it ended and, for a drop, why (tilted past the limit, or lagging its
commanded height), the payload's raise and commanded height then, when its tilt (as the drop check measures it: a
log's roll about its length is no tilt) first passed 0.2 and 0.4 rad, the axis it turned about (in its own frame at
the start), its turn about the vertical, when each pad first pressed more than 1 N, and each pad's mean normal force over the
last second; and its move command (v_x, v_y in the payload's heading frame, w_z; None for an episode that ended
before the move). ``drop_rate_by_command`` splits the episodes that reached the move at each command magnitude's
median (|v_x|, |v_y|, |w_z|, the planar speed) and gives the drop rate [%] of the two halves: which motion loses
the payload.

``pinch`` (defaults: the box, 2 robots; one round of worlds) records every control step and takes the pinch's
releases apart, as ``docs/results/plm_reference_carry.md`` did: "held" steps run from the payload's first 5 cm of
rise to the episode's end, and a release is a held step with a pad pressing under 5 N. It reports the share of held
steps that are releases, how much of the pads' net slide (their height in the payload's frame, up as the payload
slides down) happens in them, the arm's largest torque in them against the other held steps, and which feet are off
the ground (a foot sphere's centre over 3.2 cm up) at each release's first step against the other held steps.
``--npz FILE`` keeps the per-step arrays.

``tracking`` (defaults: the box, 2 robots) asks whether a team turns and walks as commanded. Over each episode's
move window (``MetricWindows.move_window``, while it runs) it takes the commanded yaw rate's mean against the
payload's, and the commanded planar speed's against the payload's, and fits achieved = gain · commanded + offset
across the episodes (a gain under 1 is a team that under-turns). ``yaw_rate_rms_within`` is the per-step RMS of the
yaw rate about the episode's own mean: a payload that wobbles in yaw while it follows its command on average.

``armhold`` (defaults: the log, 2 robots) asks whether a trained policy's arm actions let the pinch go while the team
walks. It runs the protocol with the policy's base actions as they come and its arm actions (the residual on the IK arm
reference, action entries 0-5: ``decplm.sim.plm_env.ARM_ACTIONS``) held from ``--hold-from`` seconds of each episode (default: the move's start, 5 s):
frozen at their value then (``--hold freeze``), zero (``--hold zero``: the reference's arm alone) or left alone
(``--hold off``: the plain evaluation). It reports the protocol's figures, and the mean pad force over the hold window
of the held and the dropped episodes.

``contacts`` (defaults: the box, 10 robots; one round of worlds, ``--episodes`` at most ``--worlds``) reads the
robot-robot contact sensor the collision check uses after every control step. For each episode it reports the
first step two robots touched (the time, the two robots and bodies, the force, the two bases' distance at the start
and then) and every pair of bodies that touched, with its first time, largest force and number of steps.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np


def _evaluation(args):
    """The policy and :class:`decplm.sim.evaluation.EvaluationConfig` ``decplm eval plm`` would run for ``args``."""
    from decplm.cli import _evaluation_context, _make_plm_policy, _quiet_warp, _reference_gains
    from decplm.sim.evaluation import EvaluationConfig

    _quiet_warp()
    policy = _make_plm_policy(args.policy)
    config = EvaluationConfig(
        payload=args.payload, robot_count=args.robots, mass=args.mass, episodes=args.episodes, world_count=args.worlds,
        seed=args.seed, device=args.device, episode_length=args.seconds, contact_height=args.contact_height,
        **{**_evaluation_context(args.policy, args.low_level), **_reference_gains(args.policy, args.base_hold_gain, args.feedforward, args.tangential_hold_gain)},
    )
    return policy, config


def drops(args) -> dict:
    from scipy.spatial.transform import Rotation

    from decplm.evaluation_metrics import never_lifted
    from decplm.sim.evaluation import evaluate_plm

    policy, config = _evaluation(args)
    result = evaluate_plm(config, policy)
    traces, summary, dt = result.traces, result.summary, result.control_dt
    limits = result.env.config.terminations
    roll_axis = np.asarray(result.env.payload_roll_axis)
    lifted_never = never_lifted(traces, config.windows)
    episodes = []
    for e in range(traces.alive.shape[0]):
        alive = np.flatnonzero(traces.alive[e])
        # The step an episode ends on gives its flags, but its state is already the next episode's start: the
        # state read here is the last step's before it.
        last = int(alive[-1]) if len(alive) else 0
        rotations = Rotation.from_quat(traces.payload_rotation[e, : last + 1])
        if np.any(roll_axis):  # as the drop check measures it (decplm.kernels.terminations.payload_tilt)
            tilt = np.arcsin(np.clip(np.abs(rotations.apply(roll_axis)[:, 2]), 0.0, 1.0))
        else:
            tilt = np.arccos(np.clip(rotations.apply([0.0, 0.0, 1.0])[:, 2], -1.0, 1.0))
        turned = rotations[0].inv() * rotations[-1]  # in the start frame of the payload
        rotvec = turned.as_rotvec()
        angle = float(np.linalg.norm(rotvec))
        yaw = rotations.as_euler("ZYX")[:, 0]
        second = max(0, last + 1 - round(1.0 / dt))
        raised = float(traces.payload_position[e, last, 2] - traces.rest_height[e])
        commanded = float(traces.command[e, last, 3])
        crossed = {f"tilt_{x}_time": (round(float(traces.time[np.argmax(tilt > x)]), 2) if (tilt > x).any() else None)
                   for x in (0.2, 0.4)}
        # Turned from the start about any axis: a log that rolls between the pads shows here, not in the tilt.
        turn = (rotations[0].inv() * rotations).magnitude()
        crossed.update({f"turn_{x}_time": (round(float(traces.time[np.argmax(turn > x)]), 2) if (turn > x).any() else None)
                        for x in (0.2, 0.5)})
        cause = None
        if traces.payload_dropped[e]:  # the last state before the end shows the tilt that ended it, or nearly
            cause = "tilt" if tilt[-1] > 0.9 * limits.max_payload_tilt else "lagging its height"
        episodes.append({
            "episode": e, "outcome": _outcome(traces, lifted_never, e),
            "cause": cause, "end_time": round(float(traces.time[min(last + 1, len(traces.time) - 1)]), 2), "raised": round(raised, 3),
            "commanded_height": round(commanded, 3), "tilt_at_end": round(float(tilt[-1]), 3), **crossed,
            "turn_axis_payload_frame": [round(float(v), 2) for v in (rotvec / angle if angle > 1e-6 else rotvec)],
            "turn_angle": round(angle, 3), "yaw_turn": round(float(np.unwrap(yaw)[-1] - yaw[0]), 3),
            "pad_force_last_second": [round(float(v), 1) for v in traces.normal_force[e, second : last + 1].mean(axis=0)],
            "pad_first_press_time": [  # when each pad first pressed more than 1 N
                round(float(traces.time[np.argmax(f > 1.0)]), 2) if (f > 1.0).any() else None
                for f in traces.normal_force[e, : last + 1].T
            ],
            "pad_release_time": [_release_time(traces.time, f) for f in traces.normal_force[e, : last + 1].T],
            "move_command": ([round(float(v), 3) for v in traces.command[e, last, :3]]
                             if traces.time[last] >= config.windows.move_window[0] else None),
        })
    out = {
        "policy": args.policy, "payload": summary["payload"], "robots": args.robots, "mass": summary["mass"],
        "episodes": summary["episodes"], "seed": args.seed, "low_level": summary.get("low_level"),
        "contact_height": args.contact_height, "feedforward": args.feedforward, "base_hold_gain": args.base_hold_gain,
        "tangential_hold_gain": args.tangential_hold_gain,
        **{k: summary[k] for k in ("lin_vel_error", "ang_vel_error", "height_error", "fall_rate")},
        "drop_rate": summary["drop_rate"], "never_lifted_episodes": summary["never_lifted_episodes"],
        "payload_tilt_limit": limits.max_payload_tilt, "payload_roll_axis": roll_axis.tolist(),
        "drop_rate_by_command": drop_rate_by_command(episodes), "per_episode": episodes,
    }
    return out


def drop_rate_by_command(episodes: list[dict]) -> dict:
    """For each move-command magnitude (|v_x|, |v_y|, |w_z|, planar speed), the drop rate [%] of the episodes that
    reached the move with it at most its median and of those above, with the median and the two counts."""
    moved = [e for e in episodes if e["move_command"] is not None]
    if len(moved) < 2:
        return {}
    command = np.array([e["move_command"] for e in moved])
    dropped = np.array([e["outcome"] == "dropped" for e in moved])
    magnitudes = {"v_x": np.abs(command[:, 0]), "v_y": np.abs(command[:, 1]), "w_z": np.abs(command[:, 2]),
                  "speed": np.hypot(command[:, 0], command[:, 1])}
    out = {}
    for name, value in magnitudes.items():
        median = float(np.median(value))
        low, high = value <= median, value > median
        rate = lambda m: round(100.0 * float(dropped[m].mean()), 1) if m.any() else None
        out[name] = {"median": round(median, 3), "drop_rate_low": rate(low), "drop_rate_high": rate(high),
                     "episodes_low": int(low.sum()), "episodes_high": int(high.sum())}
    return out


def _release_time(time: np.ndarray, force: np.ndarray, threshold: float = 1.0, held: float = 0.5) -> float | None:
    """When a pad that had pressed more than ``threshold`` newtons for ``held`` seconds on end first stopped doing so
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


def _outcome(traces, lifted_never: np.ndarray, e: int) -> str:
    if traces.payload_dropped[e]:
        return "dropped"
    if lifted_never[e]:
        return "never lifted"
    if traces.robot_fallen[e].any():
        return "robot fell"
    return "robots touched" if traces.robot_contact[e].any() else "held"


def tracking(args) -> dict:
    from decplm.sim.evaluation import evaluate_plm

    policy, config = _evaluation(args)
    result = evaluate_plm(config, policy)
    traces, summary = result.traces, result.summary
    start, end = config.windows.move_window
    in_window = (traces.time >= start) & (traces.time < end)
    rows = []
    for e in range(traces.alive.shape[0]):
        steps = in_window & traces.alive[e]
        if steps.sum() < 2:
            continue  # ended before the move
        command = traces.command[e, steps]
        yaw_rate = traces.payload_angular_velocity[e, steps, 2]
        speed = np.linalg.norm(traces.payload_linear_velocity[e, steps, :2], axis=1)
        rows.append((command[:, 2].mean(), yaw_rate.mean(), float(np.sqrt(((yaw_rate - yaw_rate.mean()) ** 2).mean())),
                     np.linalg.norm(command[:, :2], axis=1).mean(), speed.mean()))
    rows = np.array(rows).reshape(-1, 5)

    def fit(x, y):
        if len(x) < 2 or np.ptp(x) == 0.0:
            return {"gain": None, "offset": None, "correlation": None}
        gain, offset = np.polyfit(x, y, 1)
        return {"gain": round(float(gain), 3), "offset": round(float(offset), 3),
                "correlation": round(float(np.corrcoef(x, y)[0, 1]), 3)}

    return {
        "policy": args.policy, "payload": summary["payload"], "robots": args.robots, "mass": summary["mass"],
        "episodes": summary["episodes"], "episodes_in_the_move": len(rows), "seed": args.seed, "move_window": [start, end],
        **{k: summary[k] for k in ("lin_vel_error", "ang_vel_error", "drop_rate")},
        "yaw_rate": fit(rows[:, 0], rows[:, 1]), "speed": fit(rows[:, 3], rows[:, 4]),
        "yaw_rate_rms_within": round(float(np.sqrt((rows[:, 2] ** 2).mean())), 3) if len(rows) else None,
        "per_episode": [{"yaw_rate_commanded": round(float(a), 3), "yaw_rate": round(float(b), 3), "speed_commanded": round(float(c), 3),
                         "speed": round(float(d), 3)} for a, b, _, c, d in rows],
    }


def _one_round(args):
    """``(policy, config, scene, env)`` for a verb that reads the env after every step: one round of worlds."""
    if args.episodes > args.worlds:
        sys.exit("--episodes must be at most --worlds (one round)")
    from decplm.sim.evaluation import make_evaluation_env, resolve_scene

    policy, config = _evaluation(args)
    scene = resolve_scene(config)
    return policy, config, scene, make_evaluation_env(scene, config)


def contacts(args) -> dict:
    from decplm.sim.evaluation import evaluate_plm

    policy, config, scene, env = _one_round(args)
    if not hasattr(env, "robot_sensor"):
        sys.exit("this scene has no robot-robot contact sensor (one robot?)")
    sensor = env.robot_sensor
    labels = list(env.model.body_label)
    rows = np.asarray(sensor.sensing_indices)
    columns = [list(c) for c in sensor.counterpart_indices]
    mask = env._robot_pair_mask.numpy().astype(bool)
    row_world = env._robot_row_world.numpy()
    owner = {int(b): r for w in range(env.world_count) for r in range(env.robot_count) for b in env.robot_bodies[w, r]}
    threshold = env.config.robot_collision_threshold
    dt = env.config.control_dt
    W = env.world_count
    ended = np.zeros(W, dtype=bool)
    first: dict[int, dict] = {}
    pairs: dict[int, dict] = defaultdict(dict)
    start_bases = np.zeros((W, env.robot_count, 3))
    step = [0]

    def short(body: int) -> str:
        return labels[body].rsplit("/", 1)[-1]

    def after_step(_: int) -> None:
        step[0] += 1
        t = step[0] * dt
        forces = np.linalg.norm(sensor.force_matrix.numpy(), axis=-1)
        hits = np.argwhere(mask & (forces > threshold))
        bases = env.base_poses.numpy()[:, :, :3]
        if step[0] == 1:  # evaluate_plm resets the env before its first step: the start is read after it
            start_bases[:] = bases
        for i, j in hits:
            w = int(row_world[i])
            if ended[w]:
                continue
            a, b = int(rows[i]), int(columns[i][j])
            ra, rb = owner[a], owner[b]
            if ra > rb:
                continue  # each touch is sensed from both sides
            key = f"robot {ra} {short(a)} - robot {rb} {short(b)}"
            f = float(forces[i, j])
            entry = pairs[w].setdefault(key, {"first_time": round(t, 2), "max_force": 0.0, "steps": 0})
            entry["max_force"] = round(max(entry["max_force"], f), 1)
            entry["steps"] += 1
            if w not in first:
                first[w] = {
                    "time": round(t, 2), "robots": [ra, rb], "bodies": [short(a), short(b)], "force": round(f, 1),
                    "base_distance_start": round(float(np.linalg.norm(start_bases[w, ra, :2] - start_bases[w, rb, :2])), 3),
                    "base_distance_now": round(float(np.linalg.norm(bases[w, ra, :2] - bases[w, rb, :2])), 3),
                }
        ended[:] |= (env.terminated.numpy() | env.truncated.numpy() | env.unstable.numpy()).astype(bool)

    result = evaluate_plm(config, policy, progress=after_step, env=env, scene=scene)
    summary = result.summary
    timeline = env.config.timeline
    out = {
        "policy": args.policy, "payload": scene.payload, "robots": args.robots, "mass": scene.mass, "episodes": args.episodes,
        "seed": args.seed, "low_level": summary.get("low_level"), "timeline": {k: v for k, v in vars(timeline).items()
                                                                               if isinstance(v, (int, float))},
        "robot_contact_episodes": summary["robot_contact_episodes"], "fallen_episodes": summary["fallen_episodes"],
        "drop_rate": summary["drop_rate"],
        "episodes_touching": {str(w): {"first": first[w], "pairs": pairs[w]} for w in sorted(first) if w < args.episodes},
    }
    touched = len(out["episodes_touching"])
    if touched != summary["robot_contact_episodes"]:  # the same sensor, threshold and episode ends as the evaluation's
        print(f"warning: {touched} episodes touching here, the evaluation counted {summary['robot_contact_episodes']}", file=sys.stderr)
    return out


RELEASE_FORCE = 5.0
"""A pad pressing under this [N] on a held step counts as a release (``pinch``)."""
HELD_RISE = 0.05
"""A step is held once the payload has risen this far [m] above its rest height (``pinch``)."""
FOOT_UP = 0.032
"""A foot sphere's centre this high [m] counts as off the ground (its radius plus 1 cm, ``pinch``)."""


def pinch(args) -> dict:
    from scipy.spatial.transform import Rotation

    from decplm.sim.evaluation import evaluate_plm
    from decplm.usd.robot import GO2_FOOT_OFFSET, LEG_NAMES

    policy, config, scene, env = _one_round(args)
    labels = list(env.model.body_label)
    W, R = env.world_count, env.robot_count
    per_world = len(labels) // W
    roots = [labels[b].rsplit("/", 1)[0] for b in env.base_body.numpy()[0]]
    calf = np.array([[labels.index(f"{root}/{leg}_calf") for leg in LEG_NAMES] for root in roots])
    calf = np.arange(W)[:, None, None] * per_world + calf[None]
    record = defaultdict(list)

    def after_step(_: int) -> None:
        record["normal_force"].append(env.pad_normal_force.numpy().copy())
        record["pad_pose"].append(env.pad_poses.numpy().copy())
        record["payload_pose"].append(env.payload_poses.numpy().copy())
        record["base_pose"].append(env.base_poses.numpy().copy())
        record["arm_torque"].append(env.joint_torques.numpy()[:, :, 12:].copy())
        calves = env.state_0.body_q.numpy()[calf]
        offset = Rotation.from_quat(calves[..., 3:7].reshape(-1, 4)).apply(GO2_FOOT_OFFSET)
        feet = calves[..., :3] + offset.reshape(calves.shape[:-1] + (3,))
        record["foot_height"].append(feet[..., 2])

    result = evaluate_plm(config, policy, progress=after_step, env=env, scene=scene)
    arrays = {k: np.array(v) for k, v in record.items()}  # (steps, world, ...)
    traces, summary = result.traces, result.summary
    if args.npz:
        np.savez_compressed(args.npz, **arrays, alive=traces.alive, dropped=traces.payload_dropped, rest_height=traces.rest_height,
                            time=traces.time, command=traces.command)
    force, pad, payload, torque, feet_up = (arrays["normal_force"], arrays["pad_pose"], arrays["payload_pose"],
                                            np.abs(arrays["arm_torque"]).max(axis=-1), arrays["foot_height"] > FOOT_UP)
    steps = force.shape[0]
    held_count = release_count = 0
    slide_total = slide_released = 0.0
    torque_release, torque_other = [], []
    up_onset, up_other = np.zeros((R, 4)), np.zeros((R, 4))
    any_up_onset = any_up_other = onsets = others = 0
    episodes = []
    for e in range(min(args.episodes, W)):
        alive = np.flatnonzero(traces.alive[e, :steps])
        last = int(alive[-1]) if len(alive) else 0
        held = np.flatnonzero(payload[: last + 1, e, 2] - traces.rest_height[e] > HELD_RISE)
        if len(held) < 2:
            episodes.append({"episode": e, "dropped": bool(traces.payload_dropped[e]), "held_steps": 0})
            continue
        idx = np.arange(held[0], last + 1)
        released = (force[idx, e] < RELEASE_FORCE).any(axis=1)
        onset = released & ~np.r_[False, released[:-1]]
        rotations = Rotation.from_quat(payload[idx, e, 3:7])
        height = np.stack([rotations.inv().apply(pad[idx, e, r, :3] - payload[idx, e, :3])[:, 2] for r in range(R)], axis=1)
        rise = np.diff(height, axis=0).mean(axis=1)  # per step, the pads' mean rise in the payload's frame: it sliding down
        slide, slide_in_releases = float(rise.sum()), float(rise[released[1:]].sum())
        held_count += len(idx)
        release_count += int(released.sum())
        slide_total += slide
        slide_released += slide_in_releases
        torque_release += torque[idx[released], e].max(axis=1).tolist()
        torque_other += torque[idx[~released], e].max(axis=1).tolist()
        up = feet_up[idx, e]
        up_onset += up[onset].sum(axis=0)
        up_other += up[~released].sum(axis=0)
        any_up_onset += int(up[onset].any(axis=(1, 2)).sum())
        any_up_other += int(up[~released].any(axis=(1, 2)).sum())
        onsets += int(onset.sum())
        others += int((~released).sum())
        episodes.append({
            "episode": e, "dropped": bool(traces.payload_dropped[e]), "held_steps": len(idx), "release_steps": int(released.sum()),
            "slide_cm": round(100 * slide, 1), "slide_in_releases_cm": round(100 * slide_in_releases, 1),
        })
    share = lambda count, total: round(count / total, 4) if total else None
    median = lambda values: round(float(np.median(values)), 2) if values else None
    return {
        "policy": args.policy, "payload": scene.payload, "robots": R, "mass": scene.mass, "episodes": min(args.episodes, W),
        "seed": args.seed, "contact_height": args.contact_height, "feedforward": args.feedforward, "base_hold_gain": args.base_hold_gain,
        "tangential_hold_gain": args.tangential_hold_gain,
        **{k: summary[k] for k in ("lin_vel_error", "ang_vel_error", "height_error", "drop_rate")},
        "held_steps": held_count, "release_share": share(release_count, held_count),
        "slide_in_releases_share": share(slide_released, slide_total),
        "slide_cm_per_episode": round(100 * slide_total / max(len(episodes), 1), 1),
        "arm_torque_max_median": {"releases": median(torque_release), "other_held_steps": median(torque_other)},
        "release_onsets": onsets,
        "any_foot_up_share": {"release_onsets": share(any_up_onset, onsets), "other_held_steps": share(any_up_other, others)},
        "foot_up_share_per_robot": {
            "release_onsets": {f"robot {r}": dict(zip(LEG_NAMES, (up_onset[r] / max(onsets, 1)).round(3).tolist())) for r in range(R)},
            "other_held_steps": {f"robot {r}": dict(zip(LEG_NAMES, (up_other[r] / max(others, 1)).round(3).tolist())) for r in range(R)},
        },
        "per_episode": episodes,
    }


class HeldArmPolicy:
    """``policy`` with its arm actions held from ``start`` [s] of each episode on: ``freeze`` keeps each world's value
    at its first step from ``start``, ``zero`` writes zeros, ``off`` changes nothing. The base actions are the policy's.
    A world that starts a new episode (its clock back under ``start``) lets go of its frozen value."""

    def __init__(self, policy, start: float, mode: str):
        if mode not in ("freeze", "zero", "off"):
            raise ValueError(f"hold mode must be freeze, zero or off, got {mode!r}")
        self.policy, self.start, self.mode = policy, start, mode
        self.name = f"{policy.name} (arm actions: {mode} from {start:g} s)"
        self.frozen = None

    def bind(self, env) -> None:
        self.policy.bind(env)
        self.frozen = None

    def reset(self, env) -> None:
        self.policy.reset(env)
        self.frozen = None

    def act(self, env) -> None:
        from decplm.sim.plm_env import ARM_ACTIONS

        self.policy.act(env)
        if self.mode == "off":
            return
        actions = env.actions.numpy().copy()
        held = env.episode_time.numpy() >= self.start - 1e-6
        if self.frozen is None:
            self.frozen = np.full(actions.shape[:2] + (ARM_ACTIONS.stop - ARM_ACTIONS.start,), np.nan, dtype=actions.dtype)
        self.frozen[~held] = np.nan  # before the hold (or a new episode's start): nothing frozen yet
        if self.mode == "zero":
            actions[held, :, ARM_ACTIONS] = 0.0
        else:
            first = held & np.isnan(self.frozen[:, 0, 0])
            self.frozen[first] = actions[first, :, ARM_ACTIONS]
            actions[held, :, ARM_ACTIONS] = self.frozen[held]
        env.actions.assign(actions)


def armhold(args) -> dict:
    from decplm.evaluation_metrics import never_lifted
    from decplm.sim.evaluation import evaluate_plm

    policy, config = _evaluation(args)
    start = config.windows.move_window[0] if args.hold_from is None else args.hold_from
    result = evaluate_plm(config, HeldArmPolicy(policy, start, args.hold))
    traces, summary = result.traces, result.summary
    begin, end = config.windows.hold_window
    window = (traces.time >= begin) & (traces.time < end)
    lifted_never = never_lifted(traces, config.windows)

    def pad_force(episodes) -> float | None:
        mask = traces.alive[episodes] & window[None]
        return round(float(traces.normal_force[episodes][mask].mean()), 1) if mask.any() else None

    dropped = traces.payload_dropped & ~lifted_never
    return {
        "policy": args.policy, "hold": args.hold, "hold_from": start, "payload": summary["payload"], "robots": args.robots,
        "episodes": summary["episodes"], "seed": args.seed, "low_level": summary.get("low_level"),
        **{k: summary[k] for k in ("lin_vel_error", "ang_vel_error", "height_error", "drop_rate", "fall_rate")},
        "never_lifted_episodes": summary["never_lifted_episodes"],
        "pad_force_hold_window_held": pad_force(~traces.payload_dropped), "pad_force_hold_window_dropped": pad_force(dropped),
    }


def main(argv: list[str] | None = None) -> dict:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--policy", default="reference")
    common.add_argument("--mass", type=float)
    common.add_argument("--episodes", type=int, default=8)
    common.add_argument("--worlds", type=int, default=8)
    common.add_argument("--seed", type=int, default=0)
    common.add_argument("--low-level")
    common.add_argument("--device", default="cpu")
    common.add_argument("--seconds", type=float, default=14.0, help="episode length (the protocol's 14 s)")
    common.add_argument("--json")
    common.add_argument("--contact-height", type=float, help="pad height above the ground [m] (default: mid-height)")
    common.add_argument("--feedforward", type=float, help="the reference's carry feed-forward (default: as shipped, 0)")
    common.add_argument(
        "--base-hold-gain", type=float, help="the reference's base hold [1/s] (default: as shipped, 3; 0 turns it off)"
    )
    common.add_argument(
        "--tangential-hold-gain", type=float, help="the reference's base hold along the payload's face [1/s] (default: as shipped, 0)"
    )
    common.add_argument("--npz", help="pinch: keep the per-step arrays in this file")
    common.add_argument("--hold", default="freeze", choices=("freeze", "zero", "off"), help="armhold: how the arm actions are held")
    common.add_argument("--hold-from", type=float, help="armhold: from this episode time [s] (default: the move's start)")
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    verbs = parser.add_subparsers(dest="verb", required=True)
    for name, run, payload, robots in (("drops", drops, "log", 2), ("contacts", contacts, "box", 10), ("pinch", pinch, "box", 2),
                                       ("tracking", tracking, "box", 2), ("armhold", armhold, "log", 2)):
        verb = verbs.add_parser(name, parents=[common])
        verb.add_argument("--payload", default=payload)
        verb.add_argument("--robots", type=int, default=robots)
        verb.set_defaults(run=run)
    args = parser.parse_args(argv)
    out = args.run(args)
    text = json.dumps(out, indent=1)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return out


if __name__ == "__main__":
    main()
