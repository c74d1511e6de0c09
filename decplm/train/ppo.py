"""Proximal policy optimization (Schulman et al. 2017), written to read like the paper.

The same class trains the single-robot locomotion policy (PPO) and the shared high-level policy (MAPPO):
the actor is shared by all agents, the critic sees its own observation group and may be one network per
agent index (see :class:`decplm.train.models.Critic`).

The update does not wait on the device between minibatches: the adaptive learning rate is a tensor that the KL
rule updates on the device (and Adam reads there: its fused kernel), the loss statistics are summed on the device,
and everything the update reports is read back once at its end. On CUDA (one process) each minibatch's whole
step, from gathering its samples to Adam's update, is then captured once in a CUDA graph and replayed: the update
of a 3x128 MLP on ~25,000 samples is a few hundred small kernels, and launching them one by one from Python cost
more than running them (``benchmarks/bench_update.py``). The captured and the eager step do the same arithmetic.
"""

from __future__ import annotations

import warnings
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


CAPTURE_WARMUP_MINIBATCHES = 3
"""Minibatches run eagerly (on a side stream, as PyTorch asks before a capture) before the step is captured."""


class PPO:
    """Clipped-surrogate PPO with a clipped value loss, an entropy bonus and an adaptive learning rate.

    Args:
        actor_critic: the networks to train (on their device already).
        config: hyper-parameters.
        distributed: the training processes; with several, gradients, advantage statistics, the KL that drives
            the learning rate and the returned statistics are reduced over all of them (see
            :mod:`decplm.train.distributed`). None: a single process.
        capture_update: replay each minibatch's step from a CUDA graph; None: on CUDA with a single process
            (collectives are not captured).
    """

    def __init__(self, actor_critic: ActorCritic, config: PPOConfig, distributed: DistributedContext | None = None,
                 capture_update: bool | None = None):
        self.actor_critic = actor_critic
        self.config = config
        self.distributed = distributed or DistributedContext()
        device = next(actor_critic.parameters()).device
        # The learning rate lives on the device, where the KL rule changes it and the optimizer reads it.
        self._learning_rate = torch.tensor(config.learning_rate, dtype=torch.float32, device=device)
        # 1 while the actor learns, 0 while only the critics do (update(update_actor=False)); on the device, so a
        # captured update reads it at each replay.
        self._actor_weight = torch.ones((), dtype=torch.float32, device=device)
        self.optimizer = make_optimizer(actor_critic.parameters(), self._learning_rate)
        if capture_update is None:
            capture_update = device.type == "cuda" and not self.distributed.enabled
        if capture_update and (device.type != "cuda" or self.distributed.enabled):
            raise ValueError("capture_update needs a CUDA device and a single process")
        self.capture_update = capture_update
        self._captured: _CapturedStep | None = None

    @property
    def learning_rate(self) -> float:
        """The current (adapted) Adam step size; reading it waits for the device."""
        return float(self._learning_rate)

    @learning_rate.setter
    def learning_rate(self, value: float) -> None:
        self._learning_rate.fill_(value)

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

        total = self._actor_weight * (policy_loss - config.entropy_coef * entropy) + config.value_coef * value_loss
        with torch.no_grad():
            approx_kl = ((ratio - 1.0) - log_ratio).mean()
            clipfrac = ((ratio - 1.0).abs() > config.clip_coef).float().mean()
            kl = gaussian_kl(batch.action_means, batch.action_stds, distribution.mean, distribution.stddev).mean()
        return LossTerms(total, policy_loss, value_loss, entropy, approx_kl, clipfrac, kl)

    @torch.no_grad()
    def _adapt_learning_rate(self, kl: torch.Tensor | float) -> None:
        """rsl_rl's rule: shrink the step by 1.5 when the KL overshoots twice the target, grow it when under half
        (a zero KL, as while only the critics learn, holds it).

        On the device, in place (the optimizer holds the same tensor), so it needs no host sync and can be captured."""
        config = self.config
        learning_rate = self._learning_rate
        kl = torch.as_tensor(kl, dtype=learning_rate.dtype, device=learning_rate.device)
        shrunk = (learning_rate / 1.5).clamp_(min=config.learning_rate_min)
        grown = (learning_rate * 1.5).clamp_(max=config.learning_rate_max)
        under = (kl > 0.0) & (kl < 0.5 * config.desired_kl)
        learning_rate.copy_(torch.where(kl > 2.0 * config.desired_kl, shrunk, torch.where(under, grown, learning_rate)))

    def _minibatch_step(self, storage: RolloutStorage, index: torch.Tensor, sums: torch.Tensor) -> None:
        """One gradient step on the samples at ``index``; adds its loss terms (:data:`STAT_NAMES` order) to ``sums``.

        No host sync and no Python branch on device data: it is what a CUDA graph captures."""
        config = self.config
        distributed = self.distributed.enabled
        losses = self.compute_losses(storage.batch(index))
        if config.schedule == "adaptive":
            # Every process adapts to the same (averaged) KL, so their learning rates stay equal.
            self._adapt_learning_rate(all_reduce_mean_(losses.kl.clone()) if distributed else losses.kl)
        self.optimizer.zero_grad(set_to_none=True)
        losses.total.backward()
        if distributed:
            # Averaged before clipping, so every process clips the same gradient and takes the same step.
            all_reduce_gradients_(self.actor_critic.parameters())
        nn.utils.clip_grad_norm_(self.actor_critic.parameters(), config.max_grad_norm)
        self.optimizer.step()
        terms = (losses.policy, losses.value, losses.entropy, losses.approx_kl, losses.clipfrac, losses.kl)
        sums.add_(torch.stack([term.detach() for term in terms]))

    def update(self, storage: RolloutStorage, update_actor: bool = True) -> dict[str, float]:
        """``epoch_count`` x ``minibatch_count`` gradient steps on a full rollout (returns already computed).

        With ``update_actor`` False only the critics learn: the surrogate and entropy terms leave the loss, so the
        actor gets zero gradients (from Adam moments that are zero, as at a run's start, it does not move), and the
        adaptive learning rate, seeing a zero KL, is held.

        Returns:
            Means over the minibatches of the loss terms (``policy_loss``, ``value_loss``, ``entropy``,
            ``approx_kl``, ``clipfrac``, ``kl``), plus ``explained_var`` of the collecting critic and the final
            ``learning_rate``; with several processes, each averaged over them. Read from the device once.
        """
        config = self.config
        distributed = self.distributed.enabled
        self._actor_weight.fill_(1.0 if update_actor else 0.0)
        if config.normalize_advantages:
            advantages = storage.advantages
            if distributed:
                mean, std = global_mean_std(advantages)
            else:
                mean, std = advantages.mean(), advantages.std()
            advantages.copy_((advantages - mean) / (std + 1e-8))
        if self.actor_critic.value_normalizer is not None:
            self.actor_critic.value_normalizer.update(storage.returns.reshape(-1, 1))

        captured = self._captured_step(storage) if self.capture_update else None
        sums = captured.sums if captured is not None else torch.zeros(len(STAT_NAMES), device=storage.values.device)
        sums.zero_()
        update_count = 0
        for index in storage.minibatch_indices(config.minibatch_count, config.epoch_count):
            if captured is not None:
                captured.run(index)
            else:
                self._minibatch_step(storage, index, sums)
            # Outside the graph: the PLM curriculum replaces the ceiling's tensor between phases.
            self.actor_critic.actor.clamp_noise_()
            update_count += 1

        summary = torch.cat([sums / update_count, explained_variance(storage.values, storage.returns).reshape(1),
                             self._learning_rate.reshape(1)])
        if distributed:
            summary[:-1] = all_reduce_mean_(summary[:-1].clone())
        values = summary.tolist()  # the update's one read-back
        stats = dict(zip((*STAT_NAMES, "explained_var", "learning_rate"), values))
        return stats

    @torch.no_grad()
    def restart_actor_moments(self) -> None:
        """Zero the Adam state (moments and step counts) of the actor's parameters, in place, so that its next step
        is Adam's first: after updates without the actor, its step counts have run on with zero moments, and
        Adam's bias correction would then make its first steps several times the learning rate."""
        for parameter in self.actor_critic.actor.parameters():
            for value in self.optimizer.state.get(parameter, {}).values():
                if torch.is_tensor(value):
                    value.zero_()

    def _captured_step(self, storage: RolloutStorage) -> _CapturedStep:
        """The CUDA graph of :meth:`_minibatch_step` for this storage and optimizer (made anew when either changed)."""
        minibatch_size = storage.step_count * storage.world_count // self.config.minibatch_count
        key = (id(storage), minibatch_size, id(self.optimizer))
        if self._captured is None or self._captured.key != key:
            self._captured = _CapturedStep(self, storage, minibatch_size, key)
        return self._captured

    def state_dict(self) -> dict[str, Any]:
        """Optimizer state and the current (adapted) learning rate (as numbers, not the device tensor)."""
        optimizer = self.optimizer.state_dict()
        for group in optimizer["param_groups"]:
            group["lr"] = float(group["lr"])
        return {"optimizer": optimizer, "learning_rate": self.learning_rate}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (the optimizer's state tensors are new: any captured step is made anew)."""
        self.optimizer.load_state_dict(state["optimizer"])
        self.learning_rate = float(state["learning_rate"])
        for group in self.optimizer.param_groups:
            group["lr"] = self._learning_rate
        self._captured = None


STAT_NAMES = ("policy_loss", "value_loss", "entropy", "approx_kl", "clipfrac", "kl")
"""The loss terms :meth:`PPO.update` averages over its minibatches, in the order it sums them."""


def make_optimizer(parameters, learning_rate: torch.Tensor) -> torch.optim.Adam:
    """Adam reading its step size from the device tensor ``learning_rate``: the fused implementation (one kernel for
    every parameter), capturable on CUDA (its step counts on the device too)."""
    parameters = list(parameters)
    capturable = parameters[0].device.type == "cuda"
    return torch.optim.Adam(parameters, lr=learning_rate, fused=True, capturable=capturable)


class _CapturedStep:
    """:meth:`PPO._minibatch_step` in a CUDA graph: the minibatch's indices are copied into a fixed buffer, the graph
    gathers its samples from the storage's (fixed) buffers, and the gradients, Adam's state, the learning rate and
    the loss sums all stay at the addresses the capture saw.

    The first :data:`CAPTURE_WARMUP_MINIBATCHES` minibatches run eagerly (real steps, on a side stream: PyTorch's
    recipe for capturing a backward pass); the next is captured, then replayed for its own samples."""

    def __init__(self, ppo: PPO, storage: RolloutStorage, minibatch_size: int, key: tuple):
        self.ppo, self.storage, self.key = ppo, storage, key
        device = storage.values.device
        self.index = torch.zeros(minibatch_size, dtype=torch.long, device=device)
        self.sums = torch.zeros(len(STAT_NAMES), device=device)
        self.warmup_left = CAPTURE_WARMUP_MINIBATCHES
        self.graph: torch.cuda.CUDAGraph | None = None

    def run(self, index: torch.Tensor) -> None:
        self.index.copy_(index)
        if self.graph is not None:
            self.graph.replay()
            return
        if not self.ppo.capture_update:  # a capture failed earlier in this update
            self.ppo._minibatch_step(self.storage, self.index, self.sums)
            return
        if self.warmup_left > 0:
            self.warmup_left -= 1
            stream = torch.cuda.Stream(self.index.device)
            stream.wait_stream(torch.cuda.current_stream(self.index.device))
            with torch.cuda.stream(stream):
                self.ppo._minibatch_step(self.storage, self.index, self.sums)
            torch.cuda.current_stream(self.index.device).wait_stream(stream)
            return
        # The capture records the step without running it (the gradients it makes come from the graph's own memory).
        self.ppo.optimizer.zero_grad(set_to_none=True)
        graph = torch.cuda.CUDAGraph()
        try:
            with torch.cuda.graph(graph):
                self.ppo._minibatch_step(self.storage, self.index, self.sums)
        except RuntimeError as error:  # an op that cannot be captured: train on, eagerly
            warnings.warn(f"the PPO update could not be captured in a CUDA graph ({error}); it runs eagerly", stacklevel=3)
            self.ppo.capture_update = False
            self.ppo.optimizer.zero_grad(set_to_none=True)
            self.ppo._minibatch_step(self.storage, self.index, self.sums)
            return
        self.graph = graph
        graph.replay()


def explained_variance(values: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
    """``1 - Var(returns - values) / Var(returns)``: 1 is a perfect critic, 0 no better than a constant; a device
    scalar (NaN where the returns do not vary), read with the update's other statistics."""
    variance = returns.var()
    explained = 1.0 - (returns - values).var() / variance
    return torch.where(variance == 0.0, torch.full_like(explained, float("nan")), explained)
