"""PPO/MAPPO learns the toy task on the CPU in seconds, to a level random actions do not reach."""

from __future__ import annotations

import pytest
import torch

from decplm.train.models import ModelConfig
from decplm.train.runner import RunnerConfig, train
from decplm.train.toy import TargetReachingEnv, mean_reward

THRESHOLD = -0.4
"""Mean reward per agent step; standing still scores about -1.05, uniform random actions about -1.2."""


@pytest.mark.parametrize("agent_count", [1, 2])
def test_toy_task_is_learned(tmp_path, agent_count):
    evaluation = TargetReachingEnv(256, agent_count=agent_count, seed=123)
    generator = torch.Generator().manual_seed(0)
    random_score = mean_reward(
        evaluation, lambda obs: torch.rand(obs["policy"].shape[:2] + (2,), generator=generator) * 2 - 1, 64
    )

    # The same 3072 agent samples per iteration whatever the agent count.
    env = TargetReachingEnv(128 // agent_count, agent_count=agent_count, seed=0)
    config = RunnerConfig(
        max_iterations=60,
        save_interval=1000,
        progress_bar=False,
        model=ModelConfig(actor_hidden_sizes=(32, 32), critic_hidden_sizes=(32, 32)),
    )
    runner = train(env, config, tmp_path)
    actor_critic = runner.actor_critic
    trained_score = mean_reward(
        evaluation, lambda obs: actor_critic.actor(actor_critic.policy_normalizer(obs["policy"])), 64
    )

    print(f"agent_count {agent_count}: random {random_score:.3f}, trained {trained_score:.3f}")
    assert random_score < THRESHOLD
    assert trained_score > THRESHOLD


def test_a_timed_rollout_charges_the_env_its_own_step_and_collects_the_same_rollout(tmp_path):
    """``Runner.collection_timer`` (``decplm bench train``'s split): an env whose step sleeps 20 ms is charged at
    least that a step and the policy not; the timed rollout stores what an untimed one from the same state does."""
    import time

    from decplm.train.runner import CollectionTimer, Runner

    class SlowEnv(TargetReachingEnv):
        def step(self, actions):
            time.sleep(0.02)
            return super().step(actions)

    config = RunnerConfig(steps_per_env=4, progress_bar=False, model=ModelConfig(actor_hidden_sizes=(8,), critic_hidden_sizes=(8,)))
    rollouts = []
    for timed in (False, True):
        torch.manual_seed(0)
        runner = Runner(SlowEnv(8, seed=0), config, tmp_path / str(timed))
        runner.reset_env()
        runner.collection_timer = timer = CollectionTimer(runner.device) if timed else None
        runner.collect()
        rollouts.append(runner.storage.actions.clone())
    assert set(timer.seconds) == set(CollectionTimer.PARTS)
    assert timer.seconds["env"] >= 4 * 0.02 and timer.seconds["policy"] < 4 * 0.02
    assert all(seconds > 0 for seconds in timer.seconds.values())
    torch.testing.assert_close(rollouts[1], rollouts[0], rtol=0, atol=0)
