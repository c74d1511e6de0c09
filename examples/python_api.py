"""The pinch-lift-move environment from Python, without the trainer: author a scene, build the batched environment
on Newton, put the shipped low-level policy under it, and step it with torch actions through zero-copy views.

    python examples/python_api.py [--device cpu|cuda] [--worlds 4] [--steps 50]

Each step is one 50 Hz control step of every world (4 physics substeps; on a GPU one CUDA graph). The observation,
reward and termination tensors are views of the simulation's own arrays: they are refreshed in place by every
``step`` (clone what you keep), and no copy to the host happens unless you ask for one.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import torch

from decplm.sim.low_level import FrozenLocomotionController
from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
from decplm.sim.scene import default_device
from decplm.sim.torch_bridge import TorchVecEnv
from decplm.usd.scene import SceneConfig, write_scene_usd

LOW_LEVEL = Path(__file__).resolve().parents[1] / "assets" / "policies" / "locomotion.pt"


def run(device: str, worlds: int, steps: int, work_dir: Path) -> dict[str, float]:
    """Step ``worlds`` worlds of a 2-robot box scene ``steps`` times with the zero action; return a few means."""
    # A scene file like `decplm author scene` writes; any authored scene (another payload, N robots) works the same.
    scene = write_scene_usd(work_dir / "box2.usda", SceneConfig(payload="box", robot_count=2))
    config = PLMEnvConfig(world_count=worlds, device=device, phase=3, seed=0)  # phase 3: 2 kg, lift and carry
    legs = FrozenLocomotionController.from_checkpoint(LOW_LEVEL, worlds, 2, device)  # base command -> 12 leg targets
    env = TorchVecEnv(PLMEnv(scene, config, low_level=legs))

    observations = env.reset()  # {"policy": (world, robot, 66), "critic": (world, robot, ...)}
    # The high level's action per robot: 6 arm joint offsets from the contact pose, then a base velocity command
    # (vx, vy, yaw rate). Zero: the arm holds the contact pose and the base stands.
    actions = torch.zeros(worlds, env.agent_count, env.action_size, device=env.device)
    rewards, ended = [], 0
    for _ in range(steps):
        observations, reward, terminated, truncated, extras = env.step(actions)
        rewards.append(reward.mean().item())  # (world, robot); .item() syncs: fine here, not inside a training loop
        ended += int((terminated | truncated).sum())
    # The terms come unweighted; times this phase's weights they sum to the reward (zero weight: off in this phase).
    weighted = extras["reward_terms"].mean(dim=(0, 1)) * extras["reward_term_weights"]
    terms = {name: value for name, value in zip(extras["reward_term_names"], weighted.tolist()) if value != 0.0}
    print(f"policy observation {tuple(observations['policy'].shape)}, critic {tuple(observations['critic'].shape)}")
    print(f"mean reward per robot and step {sum(rewards) / len(rewards):.3f}; last step {reward.mean().item():.3f}; "
          f"episodes ended {ended}")
    print("last step's weighted terms: " + ", ".join(f"{name} {value:+.3f}" for name, value in terms.items()))
    return {"mean_reward": sum(rewards) / len(rewards), "last_reward": reward.mean().item(), "ended": ended, **terms}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default=None, help="cpu or cuda (default: cuda if present)")
    parser.add_argument("--worlds", type=int, default=4)
    parser.add_argument("--steps", type=int, default=50)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as work_dir:
        run(args.device or default_device(), args.worlds, args.steps, Path(work_dir))


if __name__ == "__main__":
    main()
