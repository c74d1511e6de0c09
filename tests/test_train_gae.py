"""GAE against a 3-step example worked out by hand, and the storage's use of it."""

from __future__ import annotations

import torch

from decplm.train.storage import RolloutStorage, compute_gae

GAMMA, LAMBDA = 0.9, 0.8  # gamma * lambda = 0.72


def test_gae_by_hand_with_a_termination_and_a_time_out():
    # Two worlds over three steps, same rewards and values:
    #   world 0: step 0 terminated, step 1 truncated (time-out, reached a state worth 3.0), step 2 goes on;
    #   world 1: no episode ends.
    rewards = torch.tensor([[1.0, 1.0], [2.0, 2.0], [0.5, 0.5]])
    values = torch.tensor([[0.5, 0.5], [1.0, 1.0], [2.0, 2.0]])
    terminated = torch.tensor([[True, False], [False, False], [False, False]])
    truncated = torch.tensor([[False, False], [True, False], [False, False]])
    bootstrap_values = torch.tensor([[9.0, 9.0], [3.0, 9.0], [9.0, 9.0]])  # 9.0: must never be read
    last_values = torch.tensor([4.0, 4.0])

    advantages, returns = compute_gae(
        rewards, values, terminated, truncated, bootstrap_values, last_values, GAMMA, LAMBDA
    )

    # World 0.
    #   t=2: delta = 0.5 + 0.9*4.0 - 2.0 = 2.1                  A2 = 2.1
    #   t=1: time-out, bootstrapped with V(reached) = 3.0, and no lambda-tail from the next episode:
    #        delta = 2.0 + 0.9*3.0 - 1.0 = 3.7                  A1 = 3.7
    #   t=0: terminated, no future: delta = 1.0 - 0.5 = 0.5      A0 = 0.5
    # World 1.
    #   t=2: delta = 2.1                                         A2 = 2.1
    #   t=1: delta = 2.0 + 0.9*2.0 - 1.0 = 2.8                  A1 = 2.8 + 0.72*2.1   = 4.312
    #   t=0: delta = 1.0 + 0.9*1.0 - 0.5 = 1.4                  A0 = 1.4 + 0.72*4.312 = 4.50464
    expected_advantages = torch.tensor([[0.5, 4.50464], [3.7, 4.312], [2.1, 2.1]])
    torch.testing.assert_close(advantages, expected_advantages)
    # returns = A + V
    torch.testing.assert_close(returns, torch.tensor([[1.0, 5.00464], [4.7, 5.312], [4.1, 4.1]]))


def test_termination_and_time_out_on_the_last_step_ignore_last_values():
    rewards = torch.tensor([[1.0, 1.0]])
    values = torch.tensor([[0.5, 0.5]])
    terminated = torch.tensor([[True, True]])
    truncated = torch.tensor([[False, True]])  # both flags: a termination wins, nothing is bootstrapped
    advantages, _ = compute_gae(
        rewards, values, terminated, truncated, torch.full((1, 2), 7.0), torch.full((2,), 100.0), GAMMA, LAMBDA
    )
    torch.testing.assert_close(advantages, torch.tensor([[0.5, 0.5]]))


def test_storage_shares_a_world_done_flag_among_its_agents():
    storage = RolloutStorage(3, world_count=1, agent_count=2, policy_observation_size=1,
                             critic_observation_size=1, action_size=1, device="cpu")
    rewards = [1.0, 2.0, 0.5]
    values = [0.5, 1.0, 2.0]
    for t in range(3):
        storage.add_observations(torch.zeros(1, 2, 1), torch.zeros(1, 2, 1), torch.zeros(1, 2, 1), torch.zeros(1, 2),
                                 torch.zeros(1, 2, 1), torch.ones(1, 2, 1), torch.full((1, 2), values[t]))
        storage.add_outcome(torch.full((1, 2), rewards[t]), torch.tensor([t == 0]), torch.tensor([t == 1]),
                            torch.full((1, 2), 3.0 if t == 1 else 9.0))
    storage.compute_returns(torch.full((1, 2), 4.0), GAMMA, LAMBDA)
    # Same numbers as world 0 of the hand-worked example, for both agents.
    torch.testing.assert_close(storage.advantages[:, 0], torch.tensor([[0.5, 0.5], [3.7, 3.7], [2.1, 2.1]]))
    torch.testing.assert_close(storage.returns[:, 0], torch.tensor([[1.0, 1.0], [4.7, 4.7], [4.1, 4.1]]))
