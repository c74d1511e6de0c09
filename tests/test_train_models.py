"""Networks: the batched per-agent critic equals separate MLPs, running statistics equal batch statistics."""

from __future__ import annotations

import math

import pytest
import torch

from decplm.train.models import ActorCritic, BatchedMLP, Critic, GaussianActor, ModelConfig, RunningMeanStd, make_mlp


def test_batched_per_agent_critic_equals_separate_mlps():
    torch.manual_seed(0)
    agent_count, size, hidden = 3, 5, (16, 8)
    mlps = [make_mlp(size, hidden, 1, "elu") for _ in range(agent_count)]
    critic = Critic(size, agent_count, hidden, "elu", per_agent=True)
    critic.net.load_from_mlps(mlps)
    observations = torch.randn(7, 4, agent_count, size)  # (step, world, agent, size)

    values = critic(observations)

    assert values.shape == (7, 4, agent_count)
    for agent, mlp in enumerate(mlps):
        torch.testing.assert_close(values[..., agent], mlp(observations[..., agent, :]).squeeze(-1))
    # The networks really are different: agent 0's weights on agent 1's input give another value.
    assert not torch.allclose(values[..., 1], mlps[0](observations[..., 1, :]).squeeze(-1))


def test_batched_mlp_gradients_equal_separate_mlps():
    torch.manual_seed(1)
    mlps = [make_mlp(4, (8,), 2, "elu") for _ in range(2)]
    batched = BatchedMLP(2, 4, (8,), 2, "elu")
    batched.load_from_mlps(mlps)
    x = torch.randn(10, 2, 4)
    batched(x).square().sum().backward()
    sum(mlp(x[:, agent]).square().sum() for agent, mlp in enumerate(mlps)).backward()
    first_layer = batched.layers[0]
    torch.testing.assert_close(first_layer.weight.grad[1], mlps[1][0].weight.grad)


def test_shared_critic_gives_one_value_per_agent():
    critic = Critic(5, 3, (8,), "elu", per_agent=False)
    observations = torch.randn(4, 3, 5)
    observations[:, 2] = observations[:, 0]
    values = critic(observations)
    assert values.shape == (4, 3)
    torch.testing.assert_close(values[:, 2], values[:, 0])  # one network: same input, same value


def test_running_mean_std_equals_statistics_of_all_batches():
    torch.manual_seed(2)
    normalizer = RunningMeanStd(3)
    batches = [torch.randn(n, 2, 3) * 4.0 + 7.0 for n in (5, 50, 1)]
    for batch in batches:
        normalizer.update(batch)
    everything = torch.cat([b.reshape(-1, 3) for b in batches])
    torch.testing.assert_close(normalizer.mean, everything.mean(0))
    torch.testing.assert_close(normalizer.var, everything.var(0, unbiased=False))
    assert normalizer.count.item() == everything.shape[0]
    y = normalizer(everything)
    torch.testing.assert_close(y.mean(0), torch.zeros(3), atol=1e-5, rtol=0)
    torch.testing.assert_close(normalizer.denormalize(y), everything)


def test_actor_starts_with_the_configured_noise_and_samples_it():
    actor = GaussianActor(4, 3, (8,), "elu", init_noise_std=0.5)
    distribution = actor.distribution(torch.zeros(2000, 4))
    torch.testing.assert_close(distribution.stddev[0], torch.full((3,), 0.5))
    assert distribution.sample().std(0).sub(0.5).abs().max() < 0.05


def test_actor_takes_one_initial_noise_per_action_and_rejects_a_wrong_count():
    from decplm.errors import DecplmError
    from decplm.train.checkpoint import model_config_from_dict

    stds = (0.25, 0.25, 0.05)
    actor = GaussianActor(4, 3, (8,), "elu", init_noise_std=stds)
    distribution = actor.distribution(torch.zeros(4000, 4))
    torch.testing.assert_close(distribution.stddev[0], torch.tensor(stds))
    assert torch.allclose(distribution.sample().std(0), torch.tensor(stds), rtol=0.1)
    # A JSON config (a run's config.json, DECPLM_PLM_CONFIG) gives a list; it becomes the tuple.
    assert model_config_from_dict({"init_noise_std": list(stds)}).init_noise_std == stds
    for bad in ((0.25, 0.25), (0.25, 0.0, 0.1)):
        with pytest.raises(DecplmError, match="init_noise_std"):
            GaussianActor(4, 3, (8,), "elu", init_noise_std=bad)


def test_a_small_output_gain_starts_the_policy_at_the_zero_action():
    torch.manual_seed(0)
    observations = torch.randn(1000, 4)
    default = GaussianActor(4, 3, (8,), "elu", init_noise_std=0.25)(observations)
    small = GaussianActor(4, 3, (8,), "elu", init_noise_std=0.25, output_gain=0.01)(observations)
    assert default.abs().mean() > 0.05  # PyTorch's initialization: a random bias and spread of ~0.1
    assert small.abs().max() < 0.02 * default.abs().max() + 1e-6
    assert ActorCritic(4, 6, 3, 2, ModelConfig(actor_output_gain=0.01)).actor(observations).abs().max() < 0.02


@pytest.mark.parametrize("normalize", [False, True])
def test_normalizer_statistics_are_in_the_state_dict(normalize):
    model = ActorCritic(4, 6, 2, 2, ModelConfig(normalize_observations=normalize, normalize_values=True))
    keys = model.state_dict().keys()
    assert ("policy_normalizer.mean" in keys) == normalize
    assert ("critic_normalizer.var" in keys) == normalize
    assert "value_normalizer.mean" in keys
    assert math.isinf(model.value_normalizer.clip)


def test_the_pooled_critic_reads_any_team_size_and_ignores_order_and_padding():
    """``critic_kind="pooled"``: the value does not change when the other robots swap slots or when an empty slot
    holds garbage, does change with a robot added, and its normalizers learn from each row's own inputs only."""
    from decplm.errors import DecplmError
    from decplm.train.env import ObservationTerm
    from decplm.train.models import OTHERS_TERM, PRESENT_TERM, PooledCritic

    terms = (ObservationTerm("self/a", 3), ObservationTerm("self/b", 2), ObservationTerm(OTHERS_TERM, 4 * 5),
             ObservationTerm("payload", 2), ObservationTerm(PRESENT_TERM, 4))
    config = ModelConfig(critic_kind="pooled", normalize_observations=True, pooled_encoder_sizes=(8, 6), critic_hidden_sizes=(16,))
    model = ActorCritic(5, 31, 2, 1, config, critic_terms=terms)
    critic = model.critic
    assert isinstance(critic, PooledCritic) and (critic.robot_size, critic.slots, critic.rest_size) == (5, 4, 2)
    assert isinstance(model.critic_normalizer, torch.nn.Identity)  # the critic normalizes its own parts
    generator = torch.Generator().manual_seed(0)
    x = torch.randn(64, 1, 31, generator=generator) * 3 + 1
    x[..., -4:] = torch.tensor([1.0, 1.0, 0.0, 0.0])
    model.update_normalizers(torch.zeros(64, 1, 5), x)
    torch.testing.assert_close(critic.robot_normalizer.mean, x[:, 0, :5].mean(0))  # own inputs only
    torch.testing.assert_close(critic.rest_normalizer.mean, x[:, 0, 25:27].mean(0))
    values = critic(x)
    assert values.shape == (64, 1)
    swapped = x.clone()
    swapped[..., 5:10], swapped[..., 10:15] = x[..., 10:15], x[..., 5:10]
    torch.testing.assert_close(critic(swapped), values)
    padded = x.clone()
    padded[..., 15:25] = 1e3
    torch.testing.assert_close(critic(padded), values)
    joined = padded.clone()
    joined[..., -4:] = torch.tensor([1.0, 1.0, 1.0, 0.0])
    assert not torch.allclose(critic(joined), values)
    alone = x.clone()
    alone[..., -4:] = 0.0
    assert torch.isfinite(critic(alone)).all()
    with pytest.raises(DecplmError, match="padded critic observation of FlattenAgentsEnv"):
        ActorCritic(5, 31, 2, 1, config, critic_terms=terms[:-1])
    with pytest.raises(DecplmError, match="critic_kind must be one of mlp, pooled"):
        ActorCritic(5, 31, 2, 1, ModelConfig(critic_kind="set"), critic_terms=terms)
