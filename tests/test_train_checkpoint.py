"""Checkpoints: round trip, layout checks, and resumed runs identical to uninterrupted ones."""

from __future__ import annotations

import datetime
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from decplm.errors import CheckpointMismatchError
from decplm.provenance import software_versions
from decplm.train.checkpoint import actor_critic_from_checkpoint, load_checkpoint
from decplm.train.env import POLICY, ObservationLayout, ObservationTerm
from decplm.train.models import ModelConfig
from decplm.train.ppo import PPOConfig
from decplm.train.runner import Runner, RunnerConfig, train
from decplm.train.toy import TargetReachingEnv

ITERATIONS = 8
WORLDS, AGENTS, STEPS = 16, 2, 8


def _env() -> TargetReachingEnv:
    return TargetReachingEnv(WORLDS, agent_count=AGENTS, episode_length=10, seed=5)


def _config(max_iterations: int = ITERATIONS, save_interval: int = 2) -> RunnerConfig:
    # Normalizers on and an adaptive learning rate, so that their state must survive the resume too.
    return RunnerConfig(
        steps_per_env=STEPS,
        max_iterations=max_iterations,
        save_interval=save_interval,
        seed=11,
        progress_bar=False,
        ppo=PPOConfig(minibatch_count=2, epoch_count=2),
        model=ModelConfig(actor_hidden_sizes=(16,), critic_hidden_sizes=(16,), normalize_observations=True,
                          normalize_values=True),
    )


def _assert_same_training_state(a: Runner, b: Runner) -> None:
    assert (a.iteration, a.global_step) == (b.iteration, b.global_step)
    for (name, x), (_, y) in zip(a.actor_critic.state_dict().items(), b.actor_critic.state_dict().items()):
        assert torch.equal(x, y), f"{name} differs"
    assert a.algorithm.learning_rate == b.algorithm.learning_rate
    for state_a, state_b in zip(a.algorithm.optimizer.state.values(), b.algorithm.optimizer.state.values()):
        assert torch.equal(state_a["exp_avg_sq"], state_b["exp_avg_sq"])
    for key, value in a.env.state_dict().items():
        assert torch.equal(value, b.env.state_dict()[key]), f"env {key} differs"


def _next_second() -> None:
    """Wait for the clock's next whole second.

    TensorBoard reads a run's event files in name order, and names start with the whole second the writer
    opened; a resume in the same second as the first start could sort before it (a real resume comes later).
    """
    start = int(time.time())
    while int(time.time()) == start:
        time.sleep(0.01)


def _logged_steps(run_dir: Path) -> list[int]:
    events = EventAccumulator(str(run_dir))
    events.Reload()
    return [event.step for event in events.Scalars("charts/iteration")]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> tuple[Runner, list[int], torch.Tensor]:
    run_dir = tmp_path_factory.mktemp("uninterrupted")
    runner = train(_env(), _config(), run_dir)
    return runner, _logged_steps(run_dir), torch.get_rng_state()


def test_checkpoint_round_trip(uninterrupted, tmp_path):
    reference, _, _ = uninterrupted
    checkpoint = load_checkpoint(reference.run_dir / "checkpoints" / "last.pt")
    assert checkpoint["iteration"] == ITERATIONS and checkpoint["global_step"] == ITERATIONS * WORLDS * STEPS
    assert checkpoint["git_commit"] == "unknown" or len(checkpoint["git_commit"].removesuffix("+dirty")) == 40
    assert checkpoint["software"] == software_versions() and checkpoint["software"]["torch"] == torch.__version__
    assert checkpoint["config"] == _config().to_dict()
    assert RunnerConfig.from_dict(checkpoint["config"]) == _config()
    assert checkpoint["observation_layout"] == _env().observation_layout.to_dict()
    assert (reference.run_dir / "checkpoints" / "iteration_000004.pt").exists()

    restored = Runner(_env(), _config(), tmp_path)
    restored.load(reference.run_dir / "checkpoints" / "last.pt")
    _assert_same_training_state(reference, restored)
    assert restored.actor_critic.policy_normalizer.count.item() == ITERATIONS * STEPS * WORLDS * AGENTS
    assert torch.equal(torch.get_rng_state(), uninterrupted[2])  # the RNG state at the end of the run

    actor_critic = actor_critic_from_checkpoint(checkpoint)
    observation = torch.randn(3, AGENTS, 4)
    torch.testing.assert_close(actor_critic.actor(observation), reference.actor_critic.actor(observation))


def test_mismatched_observation_layout_or_action_size_raises(uninterrupted, tmp_path):
    path = uninterrupted[0].run_dir / "checkpoints" / "last.pt"
    env = _env()
    env.observation_layout = ObservationLayout(
        {**env.observation_layout.groups, POLICY: (ObservationTerm("target_offset", 2), ObservationTerm("velocity", 2))}
    )
    expected = "'policy' term 1: checkpoint has 'position' \\(2\\), environment has 'velocity'"
    with pytest.raises(CheckpointMismatchError, match=expected):
        Runner(env, _config(), tmp_path).load(path)

    env = _env()
    env.action_size = 3
    with pytest.raises(CheckpointMismatchError, match="action size: checkpoint has 2, environment has 3"):
        Runner(env, _config(), tmp_path).load(path)

    wider = RunnerConfig(**{**_config().__dict__, "model": ModelConfig(actor_hidden_sizes=(32,))})
    with pytest.raises(CheckpointMismatchError, match="model.actor_hidden_sizes"):
        Runner(_env(), wider, tmp_path).load(path)
    # How a network starts and the ceiling on its noise shape no weight: those may differ.
    bounded = RunnerConfig(**{**_config().__dict__, "model": replace(_config().model, init_noise_std=0.3, max_noise_std=5.0)})
    Runner(_env(), bounded, tmp_path / "bounded").load(path)


def test_stopped_then_resumed_run_equals_uninterrupted(uninterrupted, tmp_path):
    reference, reference_steps, _ = uninterrupted
    first = train(_env(), _config(max_iterations=3), tmp_path)  # stops off the save interval: saved on exit
    assert first.iteration == 3
    _next_second()
    resumed = train(_env(), _config(), tmp_path, resume=True)
    assert torch.equal(torch.get_rng_state(), uninterrupted[2])
    _assert_same_training_state(reference, resumed)
    assert _logged_steps(tmp_path) == reference_steps


class _TerminatedAt:
    """The toy env, which sends this process SIGTERM (as a scheduler would) at a given step."""

    def __init__(self, env: TargetReachingEnv, step: int):
        self.env, self.step_to_signal, self.step_count = env, step, 0
        for name in ("world_count", "agent_count", "action_size", "device", "observation_layout"):
            setattr(self, name, getattr(env, name))

    def reset(self):
        return self.env.reset()

    def step(self, actions):
        self.step_count += 1
        if self.step_count == self.step_to_signal:
            os.kill(os.getpid(), signal.SIGTERM)
        return self.env.step(actions)

    def state_dict(self):
        return self.env.state_dict()

    def load_state_dict(self, state):
        self.env.load_state_dict(state)


def test_sigterm_finishes_the_iteration_saves_and_resumes(uninterrupted, tmp_path):
    handler_before = signal.getsignal(signal.SIGTERM)
    env = _TerminatedAt(_env(), step=2 * STEPS + 3)  # in the middle of iteration 3
    stopped = train(env, _config(), tmp_path)
    assert stopped.iteration == 3
    assert load_checkpoint(tmp_path / "checkpoints" / "last.pt")["iteration"] == 3
    assert signal.getsignal(signal.SIGTERM) is handler_before  # the runner's handler is gone again
    resumed = train(_env(), _config(), tmp_path, resume=True)
    _assert_same_training_state(uninterrupted[0], resumed)


_CHILD = """
import sys
from tests.test_train_checkpoint import _config, _env
from decplm.train.runner import train
train(_env(), _config(max_iterations=100000), sys.argv[1])
"""


def test_killed_run_resumes_from_its_last_checkpoint(uninterrupted, tmp_path):
    repository = Path(__file__).resolve().parents[1]
    child = subprocess.Popen([sys.executable, "-c", _CHILD, str(tmp_path)], cwd=repository,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    last = tmp_path / "checkpoints" / "last.pt"
    deadline = time.monotonic() + 60
    while not last.exists() and child.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    child.kill()  # SIGKILL: no handler runs, nothing is saved on the way out
    _, stderr = child.communicate()
    assert last.exists(), stderr.decode()
    killed_at = load_checkpoint(last)["iteration"]
    assert 2 <= killed_at < ITERATIONS, "the child ran past the reference length before it was killed"
    _next_second()

    resumed = train(_env(), _config(), tmp_path, resume=True)
    _assert_same_training_state(uninterrupted[0], resumed)
    assert _logged_steps(tmp_path) == uninterrupted[1]  # events the child wrote after its checkpoint are purged


def test_resume_with_another_world_count_keeps_the_learned_state(tmp_path, capsys):
    # E.g. a stage trained on the CPU with few worlds, continued on a GPU with many.
    first = train(_env(), _config(max_iterations=3), tmp_path)
    saved = {name: value.clone() for name, value in first.actor_critic.state_dict().items()}
    wider = TargetReachingEnv(2 * WORLDS, agent_count=AGENTS, episode_length=10, seed=5)
    resumed = Runner(wider, _config(max_iterations=5), tmp_path)
    resumed.load(tmp_path / "checkpoints" / "last.pt")
    assert "saved with 16 worlds, this run has 32" in capsys.readouterr().out
    assert resumed.iteration == 3 and resumed.observations is None  # fresh episodes, not the saved ones
    for name, value in resumed.actor_critic.state_dict().items():
        assert torch.equal(value, saved[name]), f"{name} was not restored"
    resumed.learn()
    assert resumed.iteration == 5 and resumed.episode_return.shape == (2 * WORLDS, AGENTS)


def test_a_shipping_copy_resumes_with_the_learned_state_and_fresh_episodes(tmp_path, capsys):
    from decplm.train.checkpoint import save_checkpoint, shipping_copy

    first = train(_env(), _config(max_iterations=3), tmp_path / "run")
    original = load_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt")
    save_checkpoint(tmp_path / "ship.pt", shipping_copy(original))
    shipped = load_checkpoint(tmp_path / "ship.pt")
    assert shipped["runner"] is None and shipped["env"] is None and shipped["pending_episodes"] is None
    assert original["pending_episodes"] is not None  # the toy env's episodes: beside last.pt, not in the copy
    resumed = Runner(_env(), _config(max_iterations=5), tmp_path / "resumed")
    resumed.load(tmp_path / "ship.pt")
    assert "worlds" not in capsys.readouterr().out  # no world-count message: there were no episodes to match
    assert resumed.iteration == 3 and resumed.observations is None
    for name, value in resumed.actor_critic.state_dict().items():
        assert torch.equal(value, first.actor_critic.state_dict()[name]), f"{name} was not restored"
    assert resumed.algorithm.learning_rate == first.algorithm.learning_rate
    resumed.learn()
    assert resumed.iteration == 5


def test_checkpoints_record_the_commit_the_run_started_from(tmp_path, monkeypatch):
    """A commit made while a run trains does not relabel its checkpoints: the code they came from is the start's."""
    import decplm.train.runner as runner_module

    commits = iter(["a" * 40, "b" * 40])
    monkeypatch.setattr(runner_module, "git_commit", lambda: next(commits))
    train(_env(), _config(), tmp_path)
    assert load_checkpoint(tmp_path / "checkpoints" / "last.pt")["git_commit"] == "a" * 40


def test_the_commit_is_read_once_per_process(tmp_path):
    """Evaluation reports and sweeps call git_commit() when they finish: a commit made meanwhile must not show."""
    import shutil
    import subprocess

    from decplm.provenance import git_commit

    if shutil.which("git") is None:
        pytest.skip("git is not installed")

    def commit(message: str) -> None:
        (tmp_path / "file.txt").write_text(message)
        subprocess.run(["git", "add", "file.txt"], cwd=tmp_path, check=True)
        subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", message], cwd=tmp_path, check=True)

    subprocess.run(["git", "init", "-q"], cwd=tmp_path, check=True)
    commit("first")
    first = git_commit(tmp_path)
    commit("second")
    assert git_commit(tmp_path) == first and len(first) == 40


def test_the_commit_says_when_the_tracked_code_differs_from_it(tmp_path):
    """A working tree with uncommitted edits (e.g. copied to a GPU machine) records ``<commit>+dirty``; untracked files
    and edits outside the directory asked about do not count."""
    import shutil
    import subprocess

    from decplm.provenance import DIRTY_SUFFIX, git_commit

    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    read = git_commit.__wrapped__  # past the once-per-process cache
    package = tmp_path / "package"
    package.mkdir()
    (package / "code.py").write_text("x = 1\n")
    (tmp_path / "notes.md").write_text("notes\n")
    subprocess.run(["git", "init", "-q"], cwd=tmp_path, check=True)
    subprocess.run(["git", "add", "."], cwd=tmp_path, check=True)
    subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "c"], cwd=tmp_path, check=True)
    clean = read(package)
    assert len(clean) == 40
    (package / "new.py").write_text("y = 2\n")  # untracked
    (tmp_path / "notes.md").write_text("edited\n")  # tracked, outside the package
    assert read(package) == clean
    (package / "code.py").write_text("x = 2\n")
    assert read(package) == clean + DIRTY_SUFFIX
    assert read(tmp_path / "not-a-directory") == "unknown"


def test_an_unreadable_checkpoint_fails_with_a_message_naming_it(tmp_path):
    with pytest.raises(CheckpointMismatchError, match="missing.pt does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointMismatchError, match="junk.pt is not a readable decplm checkpoint: not the zip archive"):
        load_checkpoint(tmp_path / "junk.pt")
    torch.save({"format_version": 1}, tmp_path / "whole.pt")
    (tmp_path / "cut.pt").write_bytes((tmp_path / "whole.pt").read_bytes()[:40])  # a copy cut short
    with pytest.raises(CheckpointMismatchError, match="cut.pt is not a readable decplm checkpoint: not the zip archive"):
        load_checkpoint(tmp_path / "cut.pt")
    torch.save({"format_version": 1, "when": datetime.date(2026, 1, 1)}, tmp_path / "objects.pt")  # not weights only
    with pytest.raises(CheckpointMismatchError, match="objects.pt is not a readable decplm checkpoint: it holds Python objects") as caught:
        load_checkpoint(tmp_path / "objects.pt")
    assert "weights_only set to False" not in str(caught.value)  # not torch's advice to load it unsafely
    torch.save(torch.zeros(3), tmp_path / "tensor.pt")
    with pytest.raises(CheckpointMismatchError, match="tensor.pt holds a Tensor, not a decplm checkpoint"):
        load_checkpoint(tmp_path / "tensor.pt")


class _Clock:
    """A fake :func:`decplm.time_limit.clock`: one second per env step, nothing else takes time."""

    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class _TimedSteps(_TerminatedAt):
    """The toy env, each step of which takes one second of ``clock``."""

    def __init__(self, env: TargetReachingEnv, clock: _Clock):
        super().__init__(env, step=-1)
        self.clock = clock

    def step(self, actions):
        self.clock.now += 1.0
        return self.env.step(actions)


def test_time_limit_stops_before_it_with_a_checkpoint_that_resumes_at_the_next_iteration(uninterrupted, tmp_path,
                                                                                            monkeypatch, capsys):
    """An iteration takes 8 s (8 steps), a save none: after iteration 3 (24 s) the next one and its checkpoint
    (1.5 x 8 s + the 5 s slack) would end past 40 s, so the run stops there, saved; its resume is the uninterrupted run."""
    from decplm import time_limit

    clock = _Clock()
    monkeypatch.setattr(time_limit, "clock", clock)
    stopped = train(_TimedSteps(_env(), clock), _config(), tmp_path, time_limit_s=40.0)
    assert stopped.stop_reason == "time_limit" and clock.now <= 40.0
    expected = next(n for n in range(1, ITERATIONS) if 40.0 - STEPS * n <= time_limit.SAFETY_FACTOR * STEPS + time_limit.SLACK)
    assert stopped.iteration == expected == 3 < ITERATIONS
    assert load_checkpoint(tmp_path / "checkpoints" / "last.pt")["iteration"] == expected
    out = capsys.readouterr().out
    assert f"stopped for the time limit after iteration {expected} of {ITERATIONS}" in out and "last.pt" in out
    _next_second()
    monkeypatch.undo()
    resumed = train(_env(), _config(max_iterations=expected + 1), tmp_path, resume=True)
    assert resumed.iteration == expected + 1 and resumed.stop_reason is None
    resumed = train(_env(), _config(), tmp_path, resume=True)
    _assert_same_training_state(uninterrupted[0], resumed)
    assert _logged_steps(tmp_path) == uninterrupted[1]  # the curves go on where the stopped run left them


def test_a_time_limit_used_up_before_the_first_iteration_fails_and_saves_nothing(tmp_path, monkeypatch):
    from decplm import time_limit
    from decplm.errors import DecplmError

    clock = _Clock()
    monkeypatch.setattr(time_limit, "clock", clock)
    with pytest.raises(DecplmError, match="time limit of 4 s was used up before the first iteration"):
        train(_TimedSteps(_env(), clock), _config(), tmp_path, time_limit_s=time_limit.SLACK - 1.0)
    assert not (tmp_path / "checkpoints").exists()
    clock.now = 100.0  # the limit counts from the start given, e.g. the command's
    with pytest.raises(DecplmError, match="100 s went to starting up"):
        train(_TimedSteps(_env(), clock), _config(), tmp_path, time_limit_s=60.0, time_limit_start=0.0)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(DecplmError, match="positive number of seconds"):
            train(_env(), _config(), tmp_path, time_limit_s=bad)
