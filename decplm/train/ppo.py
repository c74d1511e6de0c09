"""Proximal policy optimization (Schulman et al. 2017), written to read like the paper.

The same class trains the single-robot locomotion policy (PPO) and the shared high-level policy (MAPPO):
the actor is shared by all agents, the critic sees its own observation group and may be one network per
agent index (see :class:`decplm.train.models.Critic`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from decplm.train.distributed import (
    DistributedContext,
    all_reduce_gradients_,
    all_reduce_mean_,
    global_mean_std,
)
from decplm.train.models import ActorCritic
from decplm.train.storage import Batch, RolloutStorage


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters (rsl_rl's ``UnitreeGo2FlatPPORunnerCfg`` defaults)."""

    learning_rate: float = 1.0e-3
    """Adam step size at the start (dimensionless); adapted per minibatch when ``schedule == "adaptive"``."""
    schedule: str = "adaptive"
    """``"adaptive"`` (rsl_rl: scale the learning rate to keep the KL near ``desired_kl``) or ``"fixed"``."""
    desired_kl: float = 0.01
    """Target KL divergence between the collecting and the updated policy, nats per action."""
    learning_rate_min: float = 1.0e-5
    """Lower bound of the adaptive learning rate."""
    learning_rate_max: float = 1.0e-2
    """Upper bound of the adaptive learning rate."""
    epoch_count: int = 5
    """Passes over the rollout per update (rsl_rl ``num_learning_epochs``)."""
    minibatch_count: int = 4
    """Minibatches per pass (rsl_rl ``num_mini_batches``)."""
    gamma: float = 0.99
    """Discount per policy step."""
    gae_lambda: float = 0.95
    """GAE lambda: 0 is one-step TD, 1 is Monte Carlo."""
    clip_coef: float = 0.2
    """Surrogate clipping: the probability ratio is kept in ``[1 - clip_coef, 1 + clip_coef]``."""
    clip_value_loss: bool = True
    """Also clip the value update to ``clip_coef`` around the collecting critic's values (in return units,
    or in normalized units with value normalization)."""
    value_coef: float = 1.0
    """Weight of the value loss in the total loss."""
    entropy_coef: float = 0.01
    """Weight of the entropy bonus (subtracted from the loss), per nat."""
    max_grad_norm: float = 1.0
    """Gradients are rescaled so that their global L2 norm is at most this."""
    normalize_advantages: bool = True
    """Standardize the advantages over the whole rollout before the update."""


@dataclass
class LossTerms:
    """The pieces of the PPO loss on one minibatch (tensors keep their graph).

    Attributes:
        total: ``policy + value_coef * value - entropy_coef * entropy``.
        policy: clipped surrogate loss (to minimize).
        value: mean (clipped) squared value error, without the paper's 1/2 (as rsl_rl).
        entropy: mean entropy of the action distribution, nats.
        approx_kl: ``E[(r - 1) - log r]``, an unbiased low-variance estimator of KL(old || new) (cleanrl).
        clipfrac: fraction of samples whose ratio was clipped.
        kl: exact KL(old || new) of the diagonal Gaussians, nats (drives the adaptive learning rate).
    """

    total: torch.Tensor
    policy: torch.Tensor
    value: torch.Tensor
    entropy: torch.Tensor
    approx_kl: torch.Tensor
    clipfrac: torch.Tensor
    kl: torch.Tensor


def gaussian_kl(
    mean_old: torch.Tensor, std_old: torch.Tensor, mean_new: torch.Tensor, std_new: torch.Tensor
) -> torch.Tensor:
    """KL(old || new) of diagonal Gaussians, summed over the last (action) axis."""
    return (
        torch.log(std_new / std_old)
        + (std_old.square() + (mean_old - mean_new).square()) / (2.0 * std_new.square())
        - 0.5
    ).sum(-1)


class PPO:
    """Clipped-surrogate PPO with a clipped value loss, an entropy bonus and an adaptive learning rate.

    Args:
        actor_critic: the networks to train.
        config: hyper-parameters.
        distributed: the training processes; with several, gradients, advantage statistics, the KL that drives
            the learning rate and the returned statistics are reduced over all of them (see
            :mod:`decplm.train.distributed`). None: a single process.
    """

    def __init__(self, actor_critic: ActorCritic, config: PPOConfig, distributed: DistributedContext | None = None):
        self.actor_critic = actor_critic
        self.config = config
        self.distributed = distributed or DistributedContext()
        self.learning_rate = config.learning_rate
        self.optimizer = torch.optim.Adam(actor_critic.parameters(), lr=config.learning_rate)

    @torch.no_grad()
    def act(self, policy_observations: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Sample actions for normalized policy observations ``(..., size)``.

        Returns:
            ``(actions, log_probs, means, stds)``: actions ``(..., action_size)``, their log-probability
            ``(...)``, and the distribution's mean and std ``(..., action_size)``.
        """
        distribution = self.actor_critic.actor.distribution(policy_observations)
        actions = distribution.sample()
        return actions, distribution.log_prob(actions).sum(-1), distribution.mean, distribution.stddev

    def compute_losses(self, batch: Batch) -> LossTerms:
        """The PPO loss on one minibatch under the current networks."""
        config = self.config
        distribution = self.actor_critic.actor.distribution(batch.policy_observations)
        log_probs = distribution.log_prob(batch.actions).sum(-1)
        entropy = distribution.entropy().sum(-1).mean()

        # Clipped surrogate objective L^CLIP, as a loss.
        log_ratio = log_probs - batch.log_probs
        ratio = log_ratio.exp()
        surrogate = -batch.advantages * ratio
        surrogate_clipped = -batch.advantages * ratio.clamp(1.0 - config.clip_coef, 1.0 + config.clip_coef)
        policy_loss = torch.max(surrogate, surrogate_clipped).mean()

        # Value loss, in the critic's own scale (normalized returns when value normalization is on).
        new_values = self.actor_critic.critic(batch.critic_observations)
        old_values, returns = batch.values, batch.returns
        value_normalizer = self.actor_critic.value_normalizer
        if value_normalizer is not None:
            old_values = value_normalizer(old_values.unsqueeze(-1)).squeeze(-1)
            returns = value_normalizer(returns.unsqueeze(-1)).squeeze(-1)
        value_losses = (new_values - returns).square()
        if config.clip_value_loss:
            clipped_values = old_values + (new_values - old_values).clamp(-config.clip_coef, config.clip_coef)
            value_losses = torch.max(value_losses, (clipped_values - returns).square())
        value_loss = value_losses.mean()

        total = policy_loss + config.value_coef * value_loss - config.entropy_coef * entropy
        with torch.no_grad():
            approx_kl = ((ratio - 1.0) - log_ratio).mean()
            clipfrac = ((ratio - 1.0).abs() > config.clip_coef).float().mean()
            kl = gaussian_kl(batch.action_means, batch.action_stds, distribution.mean, distribution.stddev).mean()
        return LossTerms(total, policy_loss, value_loss, entropy, approx_kl, clipfrac, kl)

    def _adapt_learning_rate(self, kl: float) -> None:
        """rsl_rl's rule: shrink the step by 1.5 when the KL overshoots twice the target, grow it when under half."""
        config = self.config
        if kl > 2.0 * config.desired_kl:
            self.learning_rate = max(config.learning_rate_min, self.learning_rate / 1.5)
        elif 0.0 < kl < 0.5 * config.desired_kl:
            self.learning_rate = min(config.learning_rate_max, self.learning_rate * 1.5)
        for group in self.optimizer.param_groups:
            group["lr"] = self.learning_rate

    def update(self, storage: RolloutStorage) -> dict[str, float]:
        """``epoch_count`` x ``minibatch_count`` gradient steps on a full rollout (returns already computed).

        Returns:
            Means over the minibatches of the loss terms (``policy_loss``, ``value_loss``, ``entropy``,
            ``approx_kl``, ``clipfrac``, ``kl``), plus ``explained_var`` of the collecting critic and the final
            ``learning_rate``; with several processes, each averaged over them.
        """
        config = self.config
        distributed = self.distributed.enabled
        if config.normalize_advantages:
            advantages = storage.advantages
            if distributed:
                mean, std = global_mean_std(advantages)
            else:
                mean, std = advantages.mean(), advantages.std()
            advantages.copy_((advantages - mean) / (std + 1e-8))
        if self.actor_critic.value_normalizer is not None:
            self.actor_critic.value_normalizer.update(storage.returns.reshape(-1, 1))

        names = ("policy_loss", "value_loss", "entropy", "approx_kl", "clipfrac", "kl")
        sums = {name: torch.zeros((), device=storage.values.device) for name in names}
        update_count = 0
        for batch in storage.minibatches(config.minibatch_count, config.epoch_count):
            losses = self.compute_losses(batch)
            if config.schedule == "adaptive":
                # One host sync per minibatch, as in rsl_rl; the update is not part of the captured step.
                # Every process adapts to the same (averaged) KL, so their learning rates stay equal.
                kl = all_reduce_mean_(losses.kl.clone()) if distributed else losses.kl
                self._adapt_learning_rate(kl.item())
            self.optimizer.zero_grad(set_to_none=True)
            losses.total.backward()
            if distributed:
                # Averaged before clipping, so every process clips the same gradient and takes the same step.
                all_reduce_gradients_(self.actor_critic.parameters())
            nn.utils.clip_grad_norm_(self.actor_critic.parameters(), config.max_grad_norm)
            self.optimizer.step()
            self.actor_critic.actor.clamp_noise_()
            for name, value in (
                ("policy_loss", losses.policy),
                ("value_loss", losses.value),
                ("entropy", losses.entropy),
                ("approx_kl", losses.approx_kl),
                ("clipfrac", losses.clipfrac),
                ("kl", losses.kl),
            ):
                sums[name] += value.detach()
            update_count += 1

        stats = {name: (total / update_count).item() for name, total in sums.items()}
        stats["explained_var"] = explained_variance(storage.values, storage.returns)
        if distributed:
            local = torch.tensor([stats[name] for name in (*names, "explained_var")], device=storage.values.device)
            stats.update(zip((*names, "explained_var"), all_reduce_mean_(local).tolist()))
        stats["learning_rate"] = self.learning_rate
        return stats

    def state_dict(self) -> dict[str, Any]:
        """Optimizer state and the current (adapted) learning rate."""
        return {"optimizer": self.optimizer.state_dict(), "learning_rate": self.learning_rate}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`."""
        self.optimizer.load_state_dict(state["optimizer"])
        self.learning_rate = float(state["learning_rate"])
        for group in self.optimizer.param_groups:
            group["lr"] = self.learning_rate


def explained_variance(values: torch.Tensor, returns: torch.Tensor) -> float:
    """``1 - Var(returns - values) / Var(returns)``: 1 is a perfect critic, 0 no better than a constant."""
    variance = returns.var()
    if variance.item() == 0.0:
        return float("nan")
    return (1.0 - (returns - values).var() / variance).item()
