"""A tiny pure-torch task implementing :class:`decplm.train.env.VecEnv`, for tests and trainer debugging.

Point-mass target reaching: each of ``agent_count`` agents per world is a point in the plane that moves by
``step_length * clip(action, -1, 1)`` per step and is rewarded for being near its own target. Leaving the
``arena_half_size`` square terminates the world's episode; ``episode_length`` steps truncate it. The critic
sees every agent of the world plus the time left (an asymmetric, centralized critic, as in MAPPO).
Vectorized over worlds and agents; randomness comes from the env's own generator, saved in its state.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from decplm.train.env import CRITIC, POLICY, ObservationLayout, Observations, ObservationTerm


class TargetReachingEnv:
    """Batched 2-D point-mass target reaching.

    Args:
        world_count: parallel worlds.
        agent_count: points per world (1 or more).
        device: torch device of every tensor.
        episode_length: steps after which an episode is truncated.
        step_length: distance moved per step at full action, m.
        arena_half_size: leaving ``[-arena_half_size, arena_half_size]^2`` terminates the episode, m.
        seed: seed of the env's own random generator.
    """

    action_size = 2

    def __init__(
        self,
        world_count: int,
        agent_count: int = 1,
        device: torch.device | str = "cpu",
        episode_length: int = 32,
        step_length: float = 0.2,
        arena_half_size: float = 2.0,
        seed: int = 0,
    ):
        self.world_count = world_count
        self.agent_count = agent_count
        self.device = torch.device(device)
        self.episode_length = episode_length
        self.step_length = step_length
        self.arena_half_size = arena_half_size
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        agent_terms = (ObservationTerm("target_offset", 2), ObservationTerm("position", 2))
        critic_terms = tuple(
            ObservationTerm(f"agent{agent}_{term.name}", term.size)
            for agent in range(agent_count)
            for term in agent_terms
        )
        self.observation_layout = ObservationLayout(
            {POLICY: agent_terms, CRITIC: (*critic_terms, ObservationTerm("time_left", 1))}
        )
        self.reward_term_names = ("distance", "effort", "out_of_bounds")
        shape = (world_count, agent_count, 2)
        self.position = torch.zeros(shape, device=self.device)
        """``(world, agent, 2)`` m."""
        self.target = torch.zeros(shape, device=self.device)
        """``(world, agent, 2)`` m."""
        self.step_count = torch.zeros(world_count, dtype=torch.long, device=self.device)
        """``(world,)`` steps taken in the current episode."""

    def _uniform(self, low: float, high: float, shape: tuple[int, ...]) -> torch.Tensor:
        return low + (high - low) * torch.rand(shape, generator=self.generator, device=self.device)

    def _observations(self) -> Observations:
        offset = self.target - self.position
        policy = torch.cat([offset, self.position], dim=-1)  # (world, agent, 4)
        time_left = (1.0 - self.step_count.float() / self.episode_length)[:, None, None]
        # Every agent's critic sees the whole world in agent order, then the time left.
        world = torch.cat([policy.flatten(1), time_left[:, 0]], dim=-1)  # (world, 4 * agent + 1)
        critic = world[:, None, :].expand(-1, self.agent_count, -1)
        return {POLICY: policy, CRITIC: critic.contiguous()}

    def reset(self) -> Observations:
        """New positions and targets everywhere; episode clocks start at random phases so that
        time-outs do not all fall on the same step (rsl_rl's ``init_at_random_ep_len``)."""
        shape = self.position.shape
        self.position.copy_(self._uniform(-1.0, 1.0, shape))
        self.target.copy_(self._uniform(-1.0, 1.0, shape))
        self.step_count.copy_(
            torch.randint(0, self.episode_length, (self.world_count,), generator=self.generator, device=self.device)
        )
        return self._observations()

    def step(
        self, actions: torch.Tensor
    ) -> tuple[Observations, torch.Tensor, torch.Tensor, torch.Tensor, dict[str, Any]]:
        """Move, reward, end and reset episodes. See :meth:`decplm.train.env.VecEnv.step`."""
        actions = actions.clamp(-1.0, 1.0)
        self.position += self.step_length * actions
        self.step_count += 1
        distance = (self.target - self.position).norm(dim=-1)  # (world, agent)
        terminated = (self.position.abs() > self.arena_half_size).flatten(1).any(dim=1)  # (world,)
        truncated = (self.step_count >= self.episode_length) & ~terminated
        out_of_bounds = terminated[:, None].float().expand_as(distance)
        terms = torch.stack([-distance, -0.01 * actions.square().sum(-1), -1.0 * out_of_bounds], dim=-1)
        # terms: (world, agent, term), in the order of reward_term_names
        reward = terms.sum(-1)
        ended = terminated | truncated
        extras: dict[str, Any] = {
            "reward_terms": terms,
            "reward_term_names": self.reward_term_names,
            "final_observation": self._observations(),
            "episode_stats": {"success": (distance < 0.1).all(dim=1).float()},
        }

        # Auto-reset the ended worlds (fresh samples everywhere, kept only where ended: no data-dependent shapes).
        mask = ended[:, None, None]
        self.position.copy_(torch.where(mask, self._uniform(-1.0, 1.0, self.position.shape), self.position))
        self.target.copy_(torch.where(mask, self._uniform(-1.0, 1.0, self.target.shape), self.target))
        self.step_count.masked_fill_(ended, 0)
        return self._observations(), reward, terminated, truncated, extras

    def state_dict(self) -> dict[str, Any]:
        """Positions, targets, clocks and the generator, so a resumed run continues exactly."""
        return {
            "position": self.position.clone(),
            "target": self.target.clone(),
            "step_count": self.step_count.clone(),
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`."""
        self.position.copy_(state["position"])
        self.target.copy_(state["target"])
        self.step_count.copy_(state["step_count"])
        self.generator.set_state(state["generator"].cpu())  # generator states live on the CPU


def mean_reward(env: TargetReachingEnv, policy: Callable[[Observations], torch.Tensor], step_count: int) -> float:
    """Average reward per agent step of ``policy`` over ``step_count`` steps from a fresh reset.

    Args:
        env: the task (it is reset).
        policy: observations -> actions ``(world, agent, action_size)``.
        step_count: steps to run.
    """
    observations = env.reset()
    total = torch.zeros((), device=env.device)
    with torch.no_grad():
        for _ in range(step_count):
            observations, reward, _, _, _ = env.step(policy(observations))
            total += reward.mean()
    return (total / step_count).item()
