"""Does a locomotion checkpoint walk? Commanded forward, how far each robot goes along its starting heading.

``python scripts/check_walk.py CHECKPOINT [SPEED] [SECONDS]`` on the CPU, before shipping a policy as
``assets/policies/locomotion.pt`` (issue 5 asks a test of the shipped policy: 0.3 m/s for 3 s covers >= 0.5 m
without a fall; that test uses :func:`forward_distance`)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def forward_distance(policy_path: str | Path, speed: float = 0.3, seconds: float = 3.0, world_count: int = 4,
                     seed: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Distance [m] each world's base covers along its starting heading while commanded ``speed`` forward,
    whether it fell, its mean base height [m] over the second half (a crouching gait shows there), and its four
    hips' mean |angle − nominal| [rad] over the second half (a splayed stance shows there), over ``seconds``:
    ``((world,), (world,) bool, (world,), (world,))``. Arm folded, no pushes."""
    from decplm.kernels.locomotion import ArmDisturbanceConfig, PushConfig, VelocityCommandConfig
    from decplm.sim.locomotion_env import LocomotionEnv, LocomotionEnvConfig
    from decplm.sim.policy_weights import FrozenMLP, mlp_weights_from_state_dict
    from decplm.train.checkpoint import load_checkpoint

    checkpoint = load_checkpoint(policy_path)
    weights = mlp_weights_from_state_dict(checkpoint["model"], activation=checkpoint["config"]["model"]["activation"])
    # Friction, mass and observation noise as in training; the arm folded and no pushes, so the distance
    # measures walking alone (the disturbances are what the evaluation's fall rate covers).
    config = LocomotionEnvConfig(
        world_count=world_count, seed=seed, arm=ArmDisturbanceConfig(range_fraction=0.0, folded_probability=1.0),
        pushes=PushConfig(pad_force=0.0, push_velocity=0.0),
    )
    env = LocomotionEnv(config, device="cpu")
    policy = FrozenMLP(weights, world_count, 1, env.device)
    env.set_command_config(VelocityCommandConfig(0.0, 0.0, 0.0, 0.0, math.inf))
    env.reset()
    env.commands.assign(np.tile(np.array([speed, 0.0, 0.0], dtype=np.float32), (world_count, 1, 1)))
    start = env.base_poses.numpy()[:, 0].copy()
    qx, qy, qz, qw = start[:, 3], start[:, 4], start[:, 5], start[:, 6]
    heading = np.stack([1 - 2 * (qy**2 + qz**2), 2 * (qx * qy + qz * qw)], axis=1)
    heading /= np.linalg.norm(heading, axis=1, keepdims=True)
    fell = np.zeros(world_count, dtype=bool)
    steps = round(seconds / env.config.control_dt)
    heights, hips = [], []
    nominal_hips = env.nominal_joint_positions.numpy()[0:12:3]
    for step in range(steps):
        policy.evaluate(env.observations["policy"], env.actions)
        env.step()
        fell |= env.terminated.numpy().astype(bool)
        if 2 * step >= steps:
            heights.append(env.base_poses.numpy()[:, 0, 2].copy())
            hips.append(np.abs(env.joint_positions.numpy()[:, 0, 0:12:3] - nominal_hips).mean(axis=1))
    end = env.base_poses.numpy()[:, 0]
    return ((end[:, :2] - start[:, :2]) * heading).sum(axis=1), fell, np.mean(heights, axis=0), np.mean(hips, axis=0)


if __name__ == "__main__":
    import sys

    speed = float(sys.argv[2]) if len(sys.argv) > 2 else 0.3
    seconds = float(sys.argv[3]) if len(sys.argv) > 3 else 3.0
    distance, fell, height, hips = forward_distance(sys.argv[1], speed, seconds)
    print(f"commanded {speed} m/s for {seconds} s: distance {[round(float(x), 3) for x in distance]} m, "
          f"fell {fell.tolist()}, base height {[round(float(x), 3) for x in height]} m, "
          f"hips off nominal {[round(float(x), 3) for x in hips]} rad")
