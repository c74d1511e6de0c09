"""PPO: an update lowers the loss it optimizes; the adaptive learning rate follows rsl_rl's rule."""

from __future__ import annotations

import pytest
import torch

from decplm.train.models import ActorCritic, ModelConfig
from decplm.train.ppo import PPO, PPOConfig, gaussian_kl
from decplm.train.runner import Runner, RunnerConfig
from decplm.train.toy import TargetReachingEnv


def _collected_runner(tmp_path, ppo: PPOConfig, model: ModelConfig) -> Runner:
    torch.manual_seed(0)
    env = TargetReachingEnv(16, agent_count=2, seed=0)
    runner = Runner(env, RunnerConfig(steps_per_env=8, ppo=ppo, model=model, progress_bar=False), tmp_path)
    runner.reset_env()
    runner.collect()
    return runner


@pytest.mark.parametrize("model", [ModelConfig(actor_hidden_sizes=(32,), critic_hidden_sizes=(32,)),
                                   ModelConfig(actor_hidden_sizes=(32,), critic_hidden_sizes=(32,),
                                               critic_per_agent=False, normalize_observations=True,
                                               normalize_values=True)],
                         ids=["per_agent_critic", "shared_critic_normalized"])
def test_update_lowers_surrogate_plus_value_loss_on_a_fixed_batch(tmp_path, model):
    ppo_config = PPOConfig(schedule="fixed", learning_rate=1e-3, minibatch_count=1, epoch_count=1, entropy_coef=0.0)
    runner = _collected_runner(tmp_path, ppo_config, model)
    algorithm, storage = runner.algorithm, runner.storage
    # The update first standardizes the advantages in place and merges the returns into the value statistics.
    # Do both here so that the "before" loss is measured on exactly the batch the update sees; repeating
    # them inside the update changes nothing (same data, same statistics).
    storage.advantages.copy_((storage.advantages - storage.advantages.mean()) / (storage.advantages.std() + 1e-8))
    if runner.actor_critic.value_normalizer is not None:
        runner.actor_critic.value_normalizer.update(storage.returns.reshape(-1, 1))
    batch = next(storage.minibatches(1, 1))

    before = algorithm.compute_losses(batch)
    # At the collecting parameters the ratio is 1: surrogate = -mean(A) = 0 after standardizing, KL = 0.
    torch.testing.assert_close(before.policy, -batch.advantages.mean())
    assert before.approx_kl.abs() < 1e-6 and before.clipfrac == 0.0
    for _ in range(10):
        algorithm.update(storage)
    after = algorithm.compute_losses(batch)

    print(f"loss before {before.policy.item():.4f} + {before.value.item():.4f}, "
          f"after {after.policy.item():.4f} + {after.value.item():.4f}")
    # Both parts improve. The value part moves slowly by design: the clipped value loss lets each value
    # move only clip_coef away from the collecting critic's before its gradient vanishes.
    assert after.policy < before.policy - 0.01
    assert after.value < 0.99 * before.value
    assert after.policy + after.value < before.policy + before.value - 0.05
    assert after.approx_kl > 0.0


def test_gaussian_kl_matches_torch():
    p = torch.distributions.Normal(torch.tensor([0.3, -1.0]), torch.tensor([0.5, 2.0]))
    q = torch.distributions.Normal(torch.tensor([0.1, 0.0]), torch.tensor([0.7, 1.5]))
    torch.testing.assert_close(gaussian_kl(p.mean, p.stddev, q.mean, q.stddev),
                               torch.distributions.kl_divergence(p, q).sum())


def test_adaptive_learning_rate_rule():
    algorithm = PPO(ActorCritic(2, 2, 1, 1, ModelConfig(actor_hidden_sizes=(4,), critic_hidden_sizes=(4,))),
                    PPOConfig(learning_rate=1e-3, desired_kl=0.01))
    algorithm._adapt_learning_rate(0.03)  # above 2 x target: divide by 1.5
    assert algorithm.learning_rate == pytest.approx(1e-3 / 1.5)
    algorithm._adapt_learning_rate(0.01)  # inside the band: keep
    assert algorithm.learning_rate == pytest.approx(1e-3 / 1.5)
    algorithm._adapt_learning_rate(0.001)  # below target / 2: multiply by 1.5
    assert algorithm.learning_rate == pytest.approx(1e-3)
    assert algorithm.optimizer.param_groups[0]["lr"] == pytest.approx(1e-3)
    for _ in range(50):
        algorithm._adapt_learning_rate(1.0)
    assert algorithm.learning_rate == pytest.approx(1e-5)  # floor
