"""Shared check: a locomotion checkpoint, run on the CPU, walks forward when told to (used by the shipped-policy test)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def forward_distance(policy_path: str | Path, speed: float = 0.3, seconds: float = 3.0, world_count: int = 4,
                     seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Distance [m] each world's base covers along its starting heading while commanded ``speed`` forward, and
    whether it fell, over ``seconds``: ``((world,), (world,) bool)``."""
    from decplm.kernels.locomotion import VelocityCommandConfig
    from decplm.sim.locomotion_env import LocomotionEnv, LocomotionEnvConfig
    from decplm.sim.policy_weights import FrozenMLP, mlp_weights_from_state_dict
    from decplm.train.checkpoint import load_checkpoint

    checkpoint = load_checkpoint(policy_path)
    weights = mlp_weights_from_state_dict(checkpoint["model"], activation=checkpoint["config"]["model"]["activation"])
    env = LocomotionEnv(LocomotionEnvConfig(world_count=world_count, seed=seed), device="cpu")
    policy = FrozenMLP(weights, world_count, 1, env.device)
    env.set_command_config(VelocityCommandConfig(0.0, 0.0, 0.0, 0.0, math.inf))
    env.reset()
    env.commands.assign(np.tile(np.array([speed, 0.0, 0.0], dtype=np.float32), (world_count, 1, 1)))
    start = env.base_poses.numpy()[:, 0].copy()
    qx, qy, qz, qw = start[:, 3], start[:, 4], start[:, 5], start[:, 6]
    heading = np.stack([1 - 2 * (qy**2 + qz**2), 2 * (qx * qy + qz * qw)], axis=1)
    heading /= np.linalg.norm(heading, axis=1, keepdims=True)
    fell = np.zeros(world_count, dtype=bool)
    for _ in range(round(seconds / env.config.control_dt)):
        policy.evaluate(env.observations["policy"], env.actions)
        env.step()
        fell |= env.terminated.numpy().astype(bool)
    end = env.base_poses.numpy()[:, 0]
    return ((end[:, :2] - start[:, :2]) * heading).sum(axis=1), fell
