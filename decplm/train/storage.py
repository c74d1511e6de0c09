"""Rollout buffer, preallocated once on the env's device, and generalized advantage estimation."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import torch


def compute_gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    terminated: torch.Tensor,
    truncated: torch.Tensor,
    bootstrap_values: torch.Tensor,
    last_values: torch.Tensor,
    gamma: float,
    gae_lambda: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalized advantage estimation (Schulman et al. 2016) with time-outs bootstrapped.

    For step ``t`` with ``ended = terminated | truncated``::

        next_value = values[t + 1]  (last_values after the final step)
        target     = (1 - ended) * next_value + (truncated & ~terminated) * bootstrap_values[t]
        delta      = rewards[t] + gamma * target - values[t]
        A[t]       = delta + gamma * gae_lambda * (1 - ended) * A[t + 1]

    A termination has no future; a time-out's future is the critic's value of the state it reached
    (``bootstrap_values``); neither lets the next episode's advantages leak back.

    Args:
        rewards: ``(step, ...)``.
        values: ``(step, ...)`` critic values of the states each step started from.
        terminated: ``(step, ...)`` bool, broadcastable to ``rewards``.
        truncated: ``(step, ...)`` bool, broadcastable to ``rewards``.
        bootstrap_values: ``(step, ...)`` value of the state reached by a truncated step (read only there).
        last_values: ``(...)`` value of the state after the final step.
        gamma: discount per step.
        gae_lambda: GAE's bias/variance trade-off, 0 (one-step TD) to 1 (Monte Carlo).

    Returns:
        ``(advantages, returns)``, each ``(step, ...)``; ``returns = advantages + values``.
    """
    step_count = rewards.shape[0]
    ended = (terminated | truncated).to(rewards.dtype)
    timed_out = (truncated & ~terminated).to(rewards.dtype)
    advantages = torch.zeros_like(rewards)
    next_advantage = torch.zeros_like(last_values)
    for t in reversed(range(step_count)):
        next_value = last_values if t == step_count - 1 else values[t + 1]
        target = (1.0 - ended[t]) * next_value + timed_out[t] * bootstrap_values[t]
        delta = rewards[t] + gamma * target - values[t]
        next_advantage = delta + gamma * gae_lambda * (1.0 - ended[t]) * next_advantage
        advantages[t] = next_advantage
    return advantages, advantages + values


@dataclass
class Batch:
    """A minibatch of transitions, ``sample`` leading and the agent axis kept (per-agent critics need it).

    Attributes:
        policy_observations: ``(sample, agent, policy_size)``, normalized as the actor saw them.
        critic_observations: ``(sample, agent, critic_size)``, normalized as the critic saw them.
        actions: ``(sample, agent, action_size)``.
        log_probs: ``(sample, agent)`` log-probability of the actions under the collecting policy.
        action_means: ``(sample, agent, action_size)`` of the collecting policy.
        action_stds: ``(sample, agent, action_size)`` of the collecting policy.
        values: ``(sample, agent)`` collecting critic's values, in return units.
        advantages: ``(sample, agent)``.
        returns: ``(sample, agent)`` value targets, in return units.
    """

    policy_observations: torch.Tensor
    critic_observations: torch.Tensor
    actions: torch.Tensor
    log_probs: torch.Tensor
    action_means: torch.Tensor
    action_stds: torch.Tensor
    values: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor


class RolloutStorage:
    """``step_count`` transitions of ``world_count`` worlds x ``agent_count`` agents, allocated once.

    Every buffer is ``(step, world, agent, ...)`` except the done flags, ``(step, world)``.

    Args:
        step_count: steps collected per world per iteration (``num_steps_per_env``).
        world_count: worlds.
        agent_count: agents per world.
        policy_observation_size: length of the ``"policy"`` group.
        critic_observation_size: length of the ``"critic"`` group.
        action_size: action length.
        device: where the buffers live (the env's device).
    """

    def __init__(
        self,
        step_count: int,
        world_count: int,
        agent_count: int,
        policy_observation_size: int,
        critic_observation_size: int,
        action_size: int,
        device: torch.device | str,
    ):
        self.step_count = step_count
        self.world_count = world_count
        self.agent_count = agent_count
        shape = (step_count, world_count, agent_count)

        def zeros(*trailing: int, dtype: torch.dtype = torch.float32, leading: tuple[int, ...] = shape) -> torch.Tensor:
            return torch.zeros(*leading, *trailing, dtype=dtype, device=device)

        self.policy_observations = zeros(policy_observation_size)
        self.critic_observations = zeros(critic_observation_size)
        self.actions = zeros(action_size)
        self.log_probs = zeros()
        self.action_means = zeros(action_size)
        self.action_stds = zeros(action_size)
        self.values = zeros()
        self.rewards = zeros()
        self.bootstrap_values = zeros()
        self.terminated = zeros(dtype=torch.bool, leading=shape[:2])
        self.truncated = zeros(dtype=torch.bool, leading=shape[:2])
        self.advantages = zeros()
        self.returns = zeros()
        self.step = 0

    def add_observations(
        self,
        policy_observations: torch.Tensor,
        critic_observations: torch.Tensor,
        actions: torch.Tensor,
        log_probs: torch.Tensor,
        action_means: torch.Tensor,
        action_stds: torch.Tensor,
        values: torch.Tensor,
    ) -> None:
        """First half of a step, written *before* ``env.step``: what the policy saw and did.

        It must come before the env steps because a zero-copy env overwrites its observation buffers in place.
        Shapes are the buffers' without the leading ``step``.
        """
        if self.step >= self.step_count:
            raise IndexError("rollout storage is full; call clear() after the update")
        t = self.step
        self.policy_observations[t].copy_(policy_observations)
        self.critic_observations[t].copy_(critic_observations)
        self.actions[t].copy_(actions)
        self.log_probs[t].copy_(log_probs)
        self.action_means[t].copy_(action_means)
        self.action_stds[t].copy_(action_stds)
        self.values[t].copy_(values)

    def add_outcome(
        self,
        rewards: torch.Tensor,
        terminated: torch.Tensor,
        truncated: torch.Tensor,
        bootstrap_values: torch.Tensor,
    ) -> None:
        """Second half of a step, after ``env.step``: what came of it; then move to the next step.

        Args:
            rewards: ``(world, agent)``.
            terminated: ``(world,)`` bool.
            truncated: ``(world,)`` bool.
            bootstrap_values: ``(world, agent)`` value of the state a time-out reached.
        """
        t = self.step
        self.rewards[t].copy_(rewards)
        self.terminated[t].copy_(terminated)
        self.truncated[t].copy_(truncated)
        self.bootstrap_values[t].copy_(bootstrap_values)
        self.step += 1

    def clear(self) -> None:
        """Start filling from step 0 again (the memory is reused)."""
        self.step = 0

    def compute_returns(self, last_values: torch.Tensor, gamma: float, gae_lambda: float) -> None:
        """Fill ``advantages`` and ``returns`` by :func:`compute_gae`.

        Args:
            last_values: ``(world, agent)`` value of the state after the final step.
            gamma: discount per step.
            gae_lambda: GAE lambda.
        """
        # Episodes belong to worlds: every agent of a world shares its done flags.
        advantages, returns = compute_gae(
            self.rewards,
            self.values,
            self.terminated.unsqueeze(-1),
            self.truncated.unsqueeze(-1),
            self.bootstrap_values,
            last_values,
            gamma,
            gae_lambda,
        )
        self.advantages.copy_(advantages)
        self.returns.copy_(returns)

    BATCH_FIELDS = ("policy_observations", "critic_observations", "actions", "log_probs", "action_means", "action_stds",
                    "values", "advantages", "returns")
    """The buffers a :class:`Batch` gathers, in its field order."""

    def minibatch_indices(self, minibatch_count: int, epoch_count: int) -> Iterator[torch.Tensor]:
        """The sample indices of each minibatch (into the flattened ``(step * world)`` axis), ``epoch_count``
        shuffled passes of ``minibatch_count`` minibatches; one ``randperm`` on the device per pass, no host sync."""
        sample_count = self.step_count * self.world_count
        minibatch_size = sample_count // minibatch_count
        for _ in range(epoch_count):
            order = torch.randperm(sample_count, device=self.values.device)
            for start in range(0, minibatch_size * minibatch_count, minibatch_size):
                yield order[start : start + minibatch_size]

    def batch(self, index: torch.Tensor) -> Batch:
        """The samples at ``index`` (from :meth:`minibatch_indices`), gathered into new tensors.

        This is the trainer's one reshape of the rollout: ``(step, world, agent, ...)`` becomes
        ``(step * world, agent, ...)``. The agent axis stays whole because a per-agent critic needs to know
        which agent a row belongs to; the actor and the losses act on every ``(sample, agent)`` alike.
        """
        return Batch(**{name: getattr(self, name).flatten(0, 1)[index] for name in self.BATCH_FIELDS})

    def minibatches(self, minibatch_count: int, epoch_count: int) -> Iterator[Batch]:
        """Shuffled minibatches over ``(step, world)`` samples, ``epoch_count`` passes over the rollout
        (:meth:`batch` of each of :meth:`minibatch_indices`)."""
        for index in self.minibatch_indices(minibatch_count, epoch_count):
            yield self.batch(index)
