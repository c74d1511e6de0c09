"""How the payload drops in an evaluation: the episodes ``decplm eval plm`` counts in ``drop_rate``, taken apart.

``python scripts/diag_drops.py [--policy reference] [--payload log] [--robots 2] [--mass M] [--episodes 8] [--worlds 8]
[--seed 0] [--low-level FILE] [--json OUT.json]`` runs the evaluation protocol exactly as ``decplm eval plm`` does and
reads its traces. For each episode that dropped or never lifted: when it ended, why (tilted past the limit, or lagging
its commanded height), the payload's raise and commanded height then, when its tilt (as the drop check measures it:
a log's roll about its length is no tilt) first passed 0.2 and 0.4 rad, the axis it turned about (in the payload's own frame at the start: which way it rolled in the pinch), its turn about the
vertical, and each pad's mean normal force over the last second. The same for every other episode (held, a robot
fell, robots touched) at its end, as a yardstick.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", default="reference")
    parser.add_argument("--payload", default="log")
    parser.add_argument("--robots", type=int, default=2)
    parser.add_argument("--mass", type=float)
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--worlds", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--low-level")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seconds", type=float, default=14.0, help="episode length (the protocol's 14 s)")
    parser.add_argument("--json")
    args = parser.parse_args(argv)

    from scipy.spatial.transform import Rotation

    from decplm.cli import _evaluation_context, _make_plm_policy, _quiet_warp
    from decplm.evaluation_metrics import never_lifted
    from decplm.sim.evaluation import EvaluationConfig, evaluate_plm

    _quiet_warp()
    policy = _make_plm_policy(args.policy)
    config = EvaluationConfig(
        payload=args.payload, robot_count=args.robots, mass=args.mass, episodes=args.episodes, world_count=args.worlds,
        seed=args.seed, device=args.device, episode_length=args.seconds, **_evaluation_context(args.policy, args.low_level),
    )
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
        })
    out = {
        "policy": args.policy, "payload": summary["payload"], "robots": args.robots, "mass": summary["mass"],
        "episodes": summary["episodes"], "seed": args.seed, "low_level": summary.get("low_level"),
        "drop_rate": summary["drop_rate"], "never_lifted_episodes": summary["never_lifted_episodes"],
        "payload_tilt_limit": limits.max_payload_tilt, "payload_roll_axis": roll_axis.tolist(), "per_episode": episodes,
    }
    text = json.dumps(out, indent=1)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return out


def _outcome(traces, lifted_never: np.ndarray, e: int) -> str:
    if traces.payload_dropped[e]:
        return "dropped"
    if lifted_never[e]:
        return "never lifted"
    if traces.robot_fallen[e].any():
        return "robot fell"
    return "robots touched" if traces.robot_contact[e].any() else "held"


if __name__ == "__main__":
    main()
