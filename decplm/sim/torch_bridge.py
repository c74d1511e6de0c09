"""The zero-copy bridge: the one module that knows both the Warp/Newton environments and torch.

A Warp environment (:class:`WarpEnv`) keeps every buffer as a preallocated ``wp.array`` and steps with no
host synchronisation. :class:`TorchVecEnv` wraps it in the trainer's :class:`decplm.train.env.VecEnv` contract:
the torch tensors it returns are views (``wp.to_torch``) of the environment's own arrays, made once; actions are
written in place into the environment's action buffer. Nothing is copied through the host.

Because the tensors are views, their contents change at the next ``step``; the trainer copies what it keeps
(its rollout storage does).
"""

from __future__ import annotations

from typing import Any, Protocol

import torch
import warp as wp

from decplm.train.env import CRITIC, POLICY, ObservationLayout, ObservationTerm


class WarpEnv(Protocol):
    """What a Warp-side environment exposes (all arrays preallocated, shapes fixed).

    Attributes:
        world_count: worlds simulated in parallel.
        agent_count: robots per world.
        action_size: numbers per robot action.
        device: the Warp device.
        actions: ``(world, agent, action_size)`` float32, written by the caller before :meth:`step`.
        observations: group name (``"policy"``, ``"critic"``) -> ``(world, agent, size)`` float32.
        final_observations: same groups, the last observation of worlds that ended in the last step.
        reward: ``(world, agent)`` float32.
        reward_terms: ``(world, agent, term)`` float32, weighted per-term contributions.
        reward_term_names: names of the terms, in order.
        terminated, truncated: ``(world,)`` int32 (1 = ended); the bridge hands the trainer bools.
        episode_stats: name -> ``(world,)`` float32, meaningful where an episode ended.
        observation_fields: group -> ((name, size), ...) in concatenation order.
    """

    world_count: int
    agent_count: int
    action_size: int
    device: Any
    actions: wp.array
    observations: dict[str, wp.array]
    final_observations: dict[str, wp.array]
    reward: wp.array
    reward_terms: wp.array
    reward_term_names: tuple[str, ...]
    terminated: wp.array
    truncated: wp.array
    episode_stats: dict[str, wp.array]
    observation_fields: dict[str, tuple[tuple[str, int], ...]]

    def reset(self) -> None: ...

    def step(self) -> None: ...


class TorchVecEnv:
    """A :class:`WarpEnv` seen through torch views, implementing the trainer's ``VecEnv`` contract."""

    def __init__(self, env: WarpEnv):
        self.env = env
        self.world_count = env.world_count
        self.agent_count = env.agent_count
        self.action_size = env.action_size
        self.observation_layout = ObservationLayout(
            {group: tuple(ObservationTerm(name, size) for name, size in fields) for group, fields in env.observation_fields.items()}
        )
        self._actions = wp.to_torch(env.actions)
        self._observations = {group: wp.to_torch(array) for group, array in env.observations.items()}
        self._final = {group: wp.to_torch(array) for group, array in env.final_observations.items()}
        self._reward = wp.to_torch(env.reward)
        self._terms = wp.to_torch(env.reward_terms)
        self._terminated = wp.to_torch(env.terminated)
        self._truncated = wp.to_torch(env.truncated)
        self._stats = {name: wp.to_torch(array) for name, array in env.episode_stats.items()}
        self.device = self._reward.device
        if POLICY not in self._observations or CRITIC not in self._observations:
            raise ValueError("a WarpEnv must expose 'policy' and 'critic' observation groups")

    def reset(self) -> dict[str, torch.Tensor]:
        self.env.reset()
        return self._observations

    def step(self, actions: torch.Tensor):
        self._actions.copy_(actions)
        self.env.step()
        extras = {
            "reward_terms": self._terms,
            "reward_term_names": self.env.reward_term_names,
            "final_observation": self._final,
            "episode_stats": self._stats,
        }
        return self._observations, self._reward, self._terminated.bool(), self._truncated.bool(), extras

    def state_dict(self) -> dict[str, Any]:
        state = getattr(self.env, "state_dict", None)
        return state() if state else {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load = getattr(self.env, "load_state_dict", None)
        if load and state:
            load(state)
