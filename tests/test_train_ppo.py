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


def _reference_update(ppo: PPO, optimizer: torch.optim.Optimizer, storage, learning_rate: float) -> tuple[dict, float]:
    """The update launched op by op with a host sync per minibatch, kept as the reference: validated distributions,
    the KL read to the host every minibatch for a Python-float learning rate, PyTorch's default Adam, each statistic
    read on its own."""
    config = ppo.config
    advantages = storage.advantages
    advantages.copy_((advantages - advantages.mean()) / (advantages.std() + 1e-8))
    if ppo.actor_critic.value_normalizer is not None:
        ppo.actor_critic.value_normalizer.update(storage.returns.reshape(-1, 1))
    sums = {name: 0.0 for name in ("policy_loss", "value_loss", "entropy", "approx_kl", "clipfrac", "kl")}
    count = 0
    for batch in storage.minibatches(config.minibatch_count, config.epoch_count):
        actor = ppo.actor_critic.actor
        mean = actor.mean_net(batch.policy_observations)
        torch.distributions.Normal(mean, actor.log_std.exp().expand_as(mean), validate_args=True)  # its host checks
        losses = ppo.compute_losses(batch)
        kl = losses.kl.item()
        if kl > 2.0 * config.desired_kl:
            learning_rate = max(config.learning_rate_min, learning_rate / 1.5)
        elif 0.0 < kl < 0.5 * config.desired_kl:
            learning_rate = min(config.learning_rate_max, learning_rate * 1.5)
        for group in optimizer.param_groups:
            group["lr"] = learning_rate
        optimizer.zero_grad(set_to_none=True)
        losses.total.backward()
        torch.nn.utils.clip_grad_norm_(ppo.actor_critic.parameters(), config.max_grad_norm)
        optimizer.step()
        actor.clamp_noise_()
        for name, value in zip(sums, (losses.policy, losses.value, losses.entropy, losses.approx_kl, losses.clipfrac, losses.kl)):
            sums[name] += value.item()
        count += 1
    stats = {name: total / count for name, total in sums.items()}
    stats["explained_var"] = (1.0 - (storage.returns - storage.values).var() / storage.returns.var()).item()
    return stats, learning_rate


@pytest.mark.parametrize("capture", [False, True], ids=["eager", "captured"])
def test_update_takes_the_steps_of_the_reference_update(tmp_path, device, capture):
    """The update without per-minibatch host syncs (device learning rate, fused Adam, one read-back; on CUDA a
    captured step) moves the networks as the update it replaced did, learning rate decisions included."""
    import copy

    if capture and not device.startswith("cuda"):
        pytest.skip("CUDA graphs are CUDA-only")
    model = ModelConfig(actor_hidden_sizes=(32, 32), critic_hidden_sizes=(32, 32), normalize_values=True, max_noise_std=1.05)
    ppo_config = PPOConfig(learning_rate=3e-3, desired_kl=0.002, epoch_count=3, minibatch_count=4)
    runner = _collected_runner(tmp_path, ppo_config, model)
    start_model = runner.actor_critic.to(device)
    start_storage = copy.deepcopy(runner.storage)
    for name in start_storage.BATCH_FIELDS:
        setattr(start_storage, name, getattr(start_storage, name).to(device))

    reference_model, reference_storage = copy.deepcopy(start_model), copy.deepcopy(start_storage)
    reference = PPO(reference_model, ppo_config, capture_update=False)
    reference_optimizer = torch.optim.Adam(reference_model.parameters(), lr=ppo_config.learning_rate)
    tested_model, tested_storage = copy.deepcopy(start_model), copy.deepcopy(start_storage)
    tested = PPO(tested_model, ppo_config, capture_update=capture)

    learning_rate, rates = ppo_config.learning_rate, set()
    for update in range(5):  # the captured step is made in the first update and replayed in the others
        torch.manual_seed(update)
        expected, learning_rate = _reference_update(reference, reference_optimizer, reference_storage, learning_rate)
        torch.manual_seed(update)
        stats = tested.update(tested_storage)
        rates.add(round(learning_rate, 12))
        assert stats["learning_rate"] == pytest.approx(learning_rate, rel=1e-5)
        for name, value in expected.items():
            assert stats[name] == pytest.approx(value, rel=1e-4, abs=1e-6), name
        for (name, a), b in zip(reference_model.state_dict().items(), tested_model.state_dict().values()):
            torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-6, msg=f"{name} after update {update}")
    assert len(rates) > 1, "the adaptive learning rate never moved: the test does not exercise its rule"
    assert (tested._captured is not None and tested._captured.graph is not None) == capture  # replayed, not fallen back
    assert tested.learning_rate == pytest.approx(learning_rate, rel=1e-5)


def test_an_update_without_the_actor_trains_the_critics_only_and_holds_the_learning_rate(tmp_path):
    """``update(update_actor=False)``: the actor's parameters (its log std included) stay bit for bit, the critics
    move, and the adaptive learning rate does not react to the actor's zero KL; the next update moves both."""
    model = ModelConfig(actor_hidden_sizes=(32,), critic_hidden_sizes=(32,))
    config = PPOConfig(learning_rate=1e-3, desired_kl=0.01, epoch_count=2, minibatch_count=2)
    runner = _collected_runner(tmp_path, config, model)
    algorithm, actor, critic = runner.algorithm, runner.actor_critic.actor, runner.actor_critic.critic
    actor_before = {k: v.clone() for k, v in actor.state_dict().items()}
    critic_before = {k: v.clone() for k, v in critic.state_dict().items()}

    stats = algorithm.update(runner.storage, update_actor=False)
    for name, value in actor.state_dict().items():
        assert torch.equal(value, actor_before[name]), name
    assert any(not torch.equal(v, critic_before[k]) for k, v in critic.state_dict().items())
    assert stats["learning_rate"] == pytest.approx(1e-3) and stats["kl"] == pytest.approx(0.0, abs=1e-12)

    runner.collect()
    algorithm.update(runner.storage)
    assert any(not torch.equal(v, actor_before[k]) for k, v in actor.state_dict().items())


def test_a_run_s_critic_warmup_keeps_its_actor_for_that_many_iterations(tmp_path):
    """``RunnerConfig.critic_warmup_iterations``: the run's first N updates leave the actor as it started (the
    checkpoint of iteration N has the initial actor), the next ones train it; a negative count is refused."""
    from decplm.errors import DecplmError
    from decplm.train.checkpoint import load_checkpoint

    torch.manual_seed(0)
    env = TargetReachingEnv(16, agent_count=2, seed=0)
    config = RunnerConfig(steps_per_env=8, max_iterations=3, save_interval=2, critic_warmup_iterations=2,
                          progress_bar=False, model=ModelConfig(actor_hidden_sizes=(32,), critic_hidden_sizes=(32,)))
    runner = Runner(env, config, tmp_path)
    start = {k: v.clone() for k, v in runner.actor_critic.state_dict().items() if k.startswith("actor.")}
    runner.learn()
    at_two = load_checkpoint(tmp_path / "checkpoints" / "iteration_000002.pt")["model"]
    assert all(torch.equal(at_two[k], v) for k, v in start.items())
    assert any(not torch.equal(runner.actor_critic.state_dict()[k], v) for k, v in start.items())
    # Adam's state: the critics took three iterations of steps, the actor one, counted from Adam's first.
    steps = config.ppo.epoch_count * config.ppo.minibatch_count
    state = runner.algorithm.optimizer.state
    assert {float(state[p]["step"]) for p in runner.actor_critic.actor.parameters()} == {steps}
    assert {float(state[p]["step"]) for p in runner.actor_critic.critic.parameters()} == {3 * steps}
    with pytest.raises(DecplmError, match="critic_warmup_iterations"):
        RunnerConfig(critic_warmup_iterations=-1)


def test_a_captured_update_follows_the_actor_switch_without_a_new_capture(tmp_path, device):
    """On CUDA the update replays one captured minibatch step: the switch between critics-only and full updates is a
    device value the graph reads, so the same graph serves both and the actor stays put only while it is off."""
    import copy

    model = ModelConfig(actor_hidden_sizes=(32,), critic_hidden_sizes=(32,))
    runner = _collected_runner(tmp_path, PPOConfig(epoch_count=2, minibatch_count=2), model)
    networks = runner.actor_critic.to(device)
    storage = copy.deepcopy(runner.storage)
    for name in storage.BATCH_FIELDS:
        setattr(storage, name, getattr(storage, name).to(device))
    algorithm = PPO(networks, PPOConfig(epoch_count=2, minibatch_count=2))  # captured on CUDA, eager on the CPU
    actor = {k: v.clone() for k, v in networks.actor.state_dict().items()}
    for _ in range(2):
        algorithm.update(storage, update_actor=False)
        assert all(torch.equal(v, actor[k]) for k, v in networks.actor.state_dict().items())
    graph = algorithm._captured.graph if algorithm._captured is not None else None
    algorithm.restart_actor_moments()
    algorithm.update(storage)
    assert any(not torch.equal(v, actor[k]) for k, v in networks.actor.state_dict().items())
    assert (algorithm._captured.graph if algorithm._captured is not None else None) is graph
    assert (graph is not None) == device.startswith("cuda")
