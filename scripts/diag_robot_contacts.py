"""When and where robots of a team touch each other during an evaluation: the episodes ``decplm eval plm`` counts
in ``robot_contact_episodes``, taken apart.

``python scripts/diag_robot_contacts.py [--policy reference] [--payload box] [--robots 10] [--mass 2] [--episodes 8]
[--worlds 8] [--seed 0] [--low-level FILE] [--json OUT.json]`` runs the evaluation protocol exactly as ``decplm eval
plm`` does (the same policy, context, seed and scene), and after every control step reads the robot-robot contact
sensor the collision check uses. For each episode it reports the first step two robots touched (the time, the two
robots and the two bodies, the force), every pair of bodies that touched with its first time and largest force, and
the two robots' base distance at the start and at the first touch. One round of worlds only (``--episodes`` at most
``--worlds``): the sensor is read for the episode each world starts with.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", default="reference")
    parser.add_argument("--payload", default="box")
    parser.add_argument("--robots", type=int, default=10)
    parser.add_argument("--mass", type=float, default=2.0)
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--worlds", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--low-level")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seconds", type=float, default=14.0, help="episode length (the protocol's 14 s)")
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    if args.episodes > args.worlds:
        parser.error("--episodes must be at most --worlds (one round)")

    from decplm.cli import _evaluation_context, _make_plm_policy, _quiet_warp
    from decplm.sim.evaluation import EvaluationConfig, evaluate_plm, make_evaluation_env, resolve_scene

    _quiet_warp()
    policy = _make_plm_policy(args.policy)
    config = EvaluationConfig(
        payload=args.payload, robot_count=args.robots, mass=args.mass, episodes=args.episodes, world_count=args.worlds,
        seed=args.seed, device=args.device, episode_length=args.seconds,
        **_evaluation_context(args.policy, args.low_level),
    )
    scene = resolve_scene(config)
    env = make_evaluation_env(scene, config)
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
    text = json.dumps(out, indent=1)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return out


if __name__ == "__main__":
    main()
