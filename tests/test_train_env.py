"""The toy task honours the env contract: shapes, auto-reset, terminations kept apart from time-outs."""

from __future__ import annotations

import pytest
import torch

from decplm.errors import DecplmError
from decplm.train.env import CRITIC, POLICY, ObservationLayout, ObservationTerm, SupportsStateDict, VecEnv
from decplm.train.toy import TargetReachingEnv


def test_toy_env_shapes_follow_the_contract():
    env = TargetReachingEnv(5, agent_count=2, episode_length=4)
    assert isinstance(env, VecEnv) and isinstance(env, SupportsStateDict)
    observations = env.reset()
    assert observations[POLICY].shape == (5, 2, env.observation_layout.size(POLICY)) == (5, 2, 4)
    assert observations[CRITIC].shape == (5, 2, env.observation_layout.size(CRITIC)) == (5, 2, 9)
    observations, reward, terminated, truncated, extras = env.step(torch.zeros(5, 2, 2))
    assert reward.shape == (5, 2) and terminated.shape == (5,) and truncated.shape == (5,)
    assert extras["reward_terms"].shape == (5, 2, len(extras["reward_term_names"]))
    torch.testing.assert_close(extras["reward_terms"].sum(-1), reward)


def test_time_out_and_termination_are_apart_and_reset_the_world():
    env = TargetReachingEnv(2, agent_count=1, episode_length=3, step_length=1.0, arena_half_size=1.5)
    env.reset()
    env.step_count.zero_()
    env.position.zero_()
    actions = torch.tensor([[[1.0, 0.0]], [[0.0, 0.0]]])  # world 0 walks out of the arena on step 2
    _, _, terminated, truncated, _ = env.step(actions)
    assert not terminated.any() and not truncated.any()
    observations, reward, terminated, truncated, extras = env.step(actions)
    assert terminated.tolist() == [True, False] and truncated.tolist() == [False, False]
    assert reward[0, 0] <= -1.0  # the out-of-bounds penalty
    # The final observation is the state reached (x = 2), the returned one is the new episode's.
    assert extras["final_observation"][POLICY][0, 0, 2] == 2.0
    assert observations[POLICY][0, 0, 2:].abs().max() <= 1.0 and env.step_count[0] == 0
    _, _, terminated, truncated, _ = env.step(actions)
    assert truncated.tolist() == [False, True] and not terminated[1]  # world 1 timed out after 3 steps


def test_state_dict_replays_the_same_future():
    env = TargetReachingEnv(4, agent_count=2, seed=3)
    env.reset()
    state = {k: v.clone() for k, v in env.state_dict().items()}
    actions = torch.randn(40, 4, 2, 2)
    first = [env.step(a)[1] for a in actions]
    env.load_state_dict(state)
    second = [env.step(a)[1] for a in actions]
    torch.testing.assert_close(torch.stack(first), torch.stack(second))


def test_observation_layout_names_its_differences():
    a = ObservationLayout({POLICY: (ObservationTerm("q", 12), ObservationTerm("dq", 12))})
    b = ObservationLayout({POLICY: (ObservationTerm("q", 12), ObservationTerm("dq", 6)), CRITIC: ()})
    assert a.differences(a) == []
    assert a.differences(b) == [
        "group 'critic' is in the environment but not in the checkpoint",
        "group 'policy' term 1: checkpoint has 'dq' (12), environment has 'dq' (6)",
    ]
    assert ObservationLayout.from_dict(b.to_dict()) == b
    other_task = ObservationLayout({POLICY: tuple(ObservationTerm(f"x{i}", 2) for i in range(6))})
    assert a.differences(other_task) == [
        "group 'policy': checkpoint has 2 terms (24 numbers), environment has 6 (12), 6 differ (the first 3 follow)",
        "group 'policy' term 0: checkpoint has 'q' (12), environment has 'x0' (2)",
        "group 'policy' term 1: checkpoint has 'dq' (12), environment has 'x1' (2)",
        "group 'policy' term 2: checkpoint has nothing, environment has 'x2' (2)",
        "... 3 more in group 'policy'",
    ]
    assert len(a.differences(other_task, listed=6)) == 6


def test_trainer_imports_neither_warp_nor_newton():
    import subprocess
    import sys

    code = (
        "import sys, decplm.train, decplm.train.toy, decplm.train.export, decplm.train.checkpoint\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('warp', 'newton') "
        "or m.startswith(('decplm.sim', 'decplm.kernels', 'decplm.usd'))))"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]", result.stdout + result.stderr


class _WithoutFinalObservation:
    """The toy env with a plainer contract: no final observation, reward terms as a dict."""

    def __init__(self, env: TargetReachingEnv):
        self.env = env
        for name in ("world_count", "agent_count", "action_size", "device", "observation_layout"):
            setattr(self, name, getattr(env, name))

    def reset(self):
        return self.env.reset()

    def step(self, actions):
        observations, reward, terminated, truncated, extras = self.env.step(actions)
        terms = extras.pop("reward_terms")
        extras["reward_terms"] = {name: terms[..., i] for i, name in enumerate(extras.pop("reward_term_names"))}
        del extras["final_observation"]
        return observations, reward, terminated, truncated, extras


def test_time_outs_bootstrap_from_the_final_observation_or_else_the_last_value(tmp_path):
    from decplm.train.models import ModelConfig
    from decplm.train.runner import Runner, RunnerConfig

    config = RunnerConfig(steps_per_env=12, progress_bar=False, model=ModelConfig((8,), (8,)))
    torch.manual_seed(0)
    with_final = Runner(TargetReachingEnv(8, agent_count=2, episode_length=5), config, tmp_path)
    with_final.reset_env()
    with_final.collect()
    storage = with_final.storage
    timed_out = storage.truncated & ~storage.terminated
    assert timed_out.any()
    # With the final observation the bootstrap is the value of the state reached, not of the state left.
    assert not torch.equal(storage.bootstrap_values[timed_out], storage.values[timed_out])

    without_final = Runner(_WithoutFinalObservation(TargetReachingEnv(8, agent_count=2, episode_length=5)),
                           config, tmp_path)
    without_final.reset_env()
    sums = without_final.collect()
    assert torch.equal(without_final.storage.bootstrap_values, without_final.storage.values)
    assert {name for name in sums if name.startswith("reward/")} == {
        "reward/distance", "reward/effort", "reward/out_of_bounds"}


class _OddWorldsUncounted(_WithoutFinalObservation):
    """The toy env saying that episodes ending in odd-numbered worlds were cut short on purpose (not counted). It
    borrows only the wrapper's attribute passing: its final observation and reward terms stay as the toy gives them."""

    def step(self, actions):
        observations, reward, terminated, truncated, extras = self.env.step(actions)
        counted = torch.arange(self.world_count) % 2 == 0
        return observations, reward, terminated, truncated, {**extras, "episode_counted": counted}


def test_episodes_the_env_does_not_count_stay_out_of_the_statistics(tmp_path):
    from decplm.train.models import ModelConfig
    from decplm.train.runner import Runner, RunnerConfig

    config = RunnerConfig(steps_per_env=12, progress_bar=False, model=ModelConfig((8,), (8,)))
    runs = {}
    for name, env in [("all", TargetReachingEnv(8, agent_count=2, episode_length=5, seed=1)),
                      ("even", _OddWorldsUncounted(TargetReachingEnv(8, agent_count=2, episode_length=5, seed=1)))]:
        torch.manual_seed(0)
        runner = Runner(env, config, tmp_path / name)
        runner.reset_env()
        runs[name] = (runner, runner.collect())
    (all_runner, every), (even_runner, even) = runs["all"], runs["even"]
    ended = all_runner.storage.truncated | all_runner.storage.terminated  # (step, world)
    assert ended[:, 1::2].any()
    # The same rollout (the flag changes no step), but only the even worlds' ended episodes are counted.
    torch.testing.assert_close(all_runner.storage.rewards, even_runner.storage.rewards)
    assert every["ended"] == ended.sum() and even["ended"] == ended[:, 0::2].sum() < every["ended"]
    assert even["episode/success"] <= even["ended"]
    # Uncounted episodes still end: their returns restart (world 1's running return is that of its new episode).
    torch.testing.assert_close(even_runner.episode_return, all_runner.episode_return)


class _ZeroCopy:
    """The toy env returning the same buffers every step, overwritten in place (as the Warp bridge does)."""

    def __init__(self, env: TargetReachingEnv):
        self.env = env
        for name in ("world_count", "agent_count", "action_size", "device", "observation_layout"):
            setattr(self, name, getattr(env, name))
        self.buffers = None

    def _into_buffers(self, observations):
        if self.buffers is None:
            self.buffers = {group: tensor.clone() for group, tensor in observations.items()}
        for group, tensor in observations.items():
            self.buffers[group].copy_(tensor)
        return self.buffers

    def reset(self):
        return self._into_buffers(self.env.reset())

    def step(self, actions):
        observations, *rest = self.env.step(actions)
        return (self._into_buffers(observations), *rest)


def test_rollout_of_a_zero_copy_env_equals_that_of_a_copying_env(tmp_path):
    from decplm.train.models import ModelConfig
    from decplm.train.runner import Runner, RunnerConfig

    config = RunnerConfig(steps_per_env=6, progress_bar=False, model=ModelConfig((8,), (8,)))
    storages = []
    for wrap in (lambda env: env, _ZeroCopy):
        torch.manual_seed(0)
        runner = Runner(wrap(TargetReachingEnv(4, agent_count=2, seed=1)), config, tmp_path)
        runner.reset_env()
        runner.collect()
        storages.append(runner.storage)
    copying, zero_copy = storages
    assert torch.equal(copying.policy_observations, zero_copy.policy_observations)
    assert torch.equal(copying.critic_observations, zero_copy.critic_observations)
    assert torch.equal(copying.returns, zero_copy.returns)


def test_concatenated_envs_step_as_their_parts_would_alone_and_resume():
    """``ConcatVecEnv``: the same worlds, actions and results as stepping each part by itself, extras side by side,
    a state that restores every part, and parts that the trainer would see differently refused."""
    from decplm.train.env import ConcatVecEnv

    def parts():
        return [TargetReachingEnv(3, agent_count=2, episode_length=4, seed=1), TargetReachingEnv(2, agent_count=2, episode_length=4, seed=2)]

    alone, mixed = parts(), ConcatVecEnv(parts())
    assert isinstance(mixed, VecEnv) and mixed.world_count == 5 and mixed.world_counts == (3, 2)
    first = mixed.reset()
    expected = [part.reset() for part in alone]
    torch.testing.assert_close(first[CRITIC], torch.cat([e[CRITIC] for e in expected]))
    generator = torch.Generator().manual_seed(0)
    for step in range(6):
        if step == 3:  # a resume mid-run: the state of both parts comes back
            state = mixed.state_dict()
            mixed = ConcatVecEnv(parts())
            mixed.load_state_dict(state)
        actions = torch.rand(5, 2, 2, generator=generator) * 2 - 1
        got = mixed.step(actions)
        want = [alone[0].step(actions[:3]), alone[1].step(actions[3:])]
        for k in (1, 2, 3):
            torch.testing.assert_close(got[k], torch.cat([w[k] for w in want]))
        torch.testing.assert_close(got[0][POLICY], torch.cat([w[0][POLICY] for w in want]))
        extras = got[4]
        assert extras["reward_term_names"] == alone[0].reward_term_names
        torch.testing.assert_close(extras["reward_terms"], torch.cat([w[4]["reward_terms"] for w in want]))
        torch.testing.assert_close(extras["final_observation"][CRITIC], torch.cat([w[4]["final_observation"][CRITIC] for w in want]))
        torch.testing.assert_close(extras["episode_stats"]["success"], torch.cat([w[4]["episode_stats"]["success"] for w in want]))
    with pytest.raises(ValueError, match="differs from environment 0 in agent_count, observation_layout"):
        ConcatVecEnv([TargetReachingEnv(2, agent_count=2), TargetReachingEnv(2, agent_count=3)])
    with pytest.raises(DecplmError, match="cannot be loaded into 2"):
        ConcatVecEnv(parts()).load_state_dict({"parts": [{}]})


def test_named_parts_report_their_own_episode_statistics(tmp_path):
    """``ConcatVecEnv(parts, names)``: each part's episode statistics over its own ended episodes (the pooled mean
    weighs the parts by their rows); ``episode_means`` divides a grouped sum by its group's count."""
    from decplm.train.env import ConcatVecEnv
    from decplm.train.models import ModelConfig
    from decplm.train.runner import Runner, RunnerConfig, episode_means

    # A group without ended episodes is left out (as the pooled means are while none has ended).
    assert episode_means({"episode/s": 3.0, "episode/a/s": 1.0, "episode/a/episodes": 4.0, "episode/b/s": 0.0,
                          "episode/b/episodes": 0.0, "return": 9.0}, ended=6.0) == pytest.approx(
        {"episode/s": 0.5, "episode/a/s": 0.25})
    parts = [TargetReachingEnv(3, agent_count=2, episode_length=4, seed=1), TargetReachingEnv(2, agent_count=2, episode_length=5, seed=2)]
    mixed = ConcatVecEnv(parts, names=["short", "long"])
    torch.manual_seed(0)
    runner = Runner(mixed, RunnerConfig(steps_per_env=12, progress_bar=False, model=ModelConfig((8,), (8,))), tmp_path)
    runner.reset_env()
    sums = {name: float(value) for name, value in runner.collect().items()}
    ended = (runner.storage.truncated | runner.storage.terminated).float()  # (step, world)
    assert sums["episode/short/episodes"] == ended[:, :3].sum() and sums["episode/long/episodes"] == ended[:, 3:].sum()
    assert sums["episode/short/success"] + sums["episode/long/success"] == pytest.approx(sums["episode/success"])
    means = episode_means(sums, sums["ended"])
    assert "episode/short/episodes" not in means
    pooled = (means["episode/short/success"] * sums["episode/short/episodes"]
              + means["episode/long/success"] * sums["episode/long/episodes"]) / sums["ended"]
    assert means["episode/success"] == pytest.approx(pooled)
    # Parts that share a name are one group: its rows are both parts'
    shared = ConcatVecEnv([TargetReachingEnv(3, agent_count=2, seed=1), TargetReachingEnv(2, agent_count=2, seed=2),
                           TargetReachingEnv(1, agent_count=2, seed=3)], names=["a", "b", "a"])
    stats = shared._part_episode_stats({"success": torch.arange(6.0)})
    assert stats["a/episodes"].tolist() == [1, 1, 1, 0, 0, 1] and stats["b/episodes"].tolist() == [0, 0, 0, 1, 1, 0]
    assert stats["a/success"].tolist() == [0, 1, 2, 0, 0, 5] and set(stats) == {"a/success", "a/episodes", "b/success", "b/episodes"}
    with pytest.raises(ValueError, match="as many names"):
        ConcatVecEnv(parts, names=["a"])


class _TeamEnv:
    """A 3-agent stand-in with MAPPO's critic layout: ``[self, other_1, other_2, payload]``, agent r's others
    the next agents in order."""

    def __init__(self, world_count: int = 2, agent_count: int = 3):
        self.world_count, self.agent_count, self.action_size, self.device = world_count, agent_count, 2, torch.device("cpu")
        robot = (ObservationTerm("a", 3), ObservationTerm("b", 1))
        critic = tuple(ObservationTerm(f"{'self' if k == 0 else f'other_{k}'}/{t.name}", t.size) for k in range(agent_count) for t in robot)
        self.observation_layout = ObservationLayout({POLICY: robot, CRITIC: (*critic, ObservationTerm("payload", 2))})
        self.generator = torch.Generator().manual_seed(0)
        self.last_actions = None

    def _observations(self):
        policy = torch.randn(self.world_count, self.agent_count, 4, generator=self.generator)
        payload = torch.randn(self.world_count, 2, generator=self.generator)
        others = [policy.roll(-k, dims=1) for k in range(self.agent_count)]
        critic = torch.cat([*others, payload[:, None].expand(-1, self.agent_count, -1)], dim=-1)
        return {POLICY: policy, CRITIC: critic}

    def reset(self):
        return self._observations()

    def step(self, actions):
        self.last_actions = actions.clone()
        reward = actions.sum(-1)
        done = torch.tensor([True, False])
        extras = {"reward_terms": actions.clone(), "reward_term_names": ("x", "y"), "episode_stats": {"s": torch.tensor([1.0, 2.0])},
                  "final_observation": self._observations(), "episode_counted": torch.tensor([True, False])}
        return self._observations(), reward, done, ~done, extras


def test_flattened_agents_are_rows_with_their_critic_padded_to_the_largest_team():
    """``FlattenAgentsEnv``: agent r of world w is row 3w + r; its critic input is its own inputs, the others in
    their slots then zeros, the payload, and which slots hold a robot; a world's flags repeat for its agents."""
    from decplm.train.env import FlattenAgentsEnv
    from decplm.train.models import OTHERS_TERM, PRESENT_TERM

    inner = _TeamEnv()
    env = FlattenAgentsEnv(inner, slots=4)
    assert (env.world_count, env.agent_count) == (6, 1)
    # rows are robots; the worlds simulated (what global_step and steps per second count) stay the inner env's, also
    # through a concatenation
    from decplm.train.env import ConcatVecEnv, simulated_world_count

    assert simulated_world_count(env) == 2 and simulated_world_count(inner) == 2
    assert simulated_world_count(ConcatVecEnv([env, FlattenAgentsEnv(_TeamEnv(), slots=4)])) == 4
    names = [term.name for term in env.observation_layout.groups[CRITIC]]
    assert names == ["self/a", "self/b", OTHERS_TERM, "payload", PRESENT_TERM] and env.observation_layout.size(CRITIC) == 4 + 16 + 2 + 4
    inner.generator.manual_seed(1)
    raw = _TeamEnv()
    raw.generator.manual_seed(1)
    expected = raw.reset()
    got = env.reset()
    critic = got[CRITIC][:, 0]
    for w in range(2):
        for r in range(3):
            row = critic[3 * w + r]
            torch.testing.assert_close(row[:4], expected[POLICY][w, r])
            torch.testing.assert_close(row[4:12], torch.cat([expected[POLICY][w, (r + 1) % 3], expected[POLICY][w, (r + 2) % 3]]))
            assert torch.all(row[12:20] == 0)
            torch.testing.assert_close(row[20:22], expected[CRITIC][w, r, 12:14])
            assert row[22:].tolist() == [1.0, 1.0, 0.0, 0.0]
    torch.testing.assert_close(got[POLICY][:, 0], expected[POLICY].reshape(6, 4))
    actions = torch.arange(12.0).reshape(6, 1, 2)
    _, reward, terminated, truncated, extras = env.step(actions)
    torch.testing.assert_close(inner.last_actions, actions.reshape(2, 3, 2))
    torch.testing.assert_close(reward, actions.sum(-1))
    assert terminated.tolist() == [True] * 3 + [False] * 3 and truncated.tolist() == [False] * 3 + [True] * 3
    assert extras["episode_stats"]["s"].tolist() == [1.0] * 3 + [2.0] * 3 and extras["episode_counted"].tolist() == [True] * 3 + [False] * 3
    assert extras["reward_terms"].shape == (6, 1, 2) and extras["final_observation"][CRITIC].shape == (6, 1, 26)
    with pytest.raises(ValueError, match="cannot hold the 2 other agents"):
        FlattenAgentsEnv(_TeamEnv(), slots=1)


def test_a_run_on_flattened_agents_counts_worlds_not_robot_rows(tmp_path):
    """``global_step`` and ``perf/steps_per_second`` count the worlds simulated: a run on 2 worlds of 3 robots laid
    out as 6 rows advances 2 world steps a control step."""
    from decplm.train.env import FlattenAgentsEnv
    from decplm.train.models import ModelConfig
    from decplm.train.runner import Runner, RunnerConfig

    config = RunnerConfig(steps_per_env=4, max_iterations=2, progress_bar=False, model=ModelConfig((8,), (8,), critic_kind="pooled"))
    runner = Runner(FlattenAgentsEnv(_TeamEnv(), slots=4), config, tmp_path)
    assert runner.storage.rewards.shape[1] == 6  # the rollout holds every robot row
    runner.learn()
    assert runner.global_step == 2 * 4 * 2
