"""``decplm train locomotion`` runs in this process (the CLI's own calls: :func:`start_locomotion_run`,
:func:`train_locomotion_run`), stopped and resumed: the resumed run continues its episodes as if never stopped."""

from __future__ import annotations

import json

from grouped_state_checks import assert_same_tensors

from decplm.train.checkpoint import load_checkpoint, save_checkpoint
from decplm.train.distributed import DistributedContext
from decplm.train.locomotion_task import start_locomotion_run, train_locomotion_run


def _train(run_dir, iterations: int, resume: bool):
    """A 2-world CPU run of ``iterations`` in all, as ``decplm train locomotion`` starts (or resumes) it."""
    run = start_locomotion_run(device="cpu", worlds=None if resume else 2, iterations=iterations,
                               resume=str(run_dir) if resume else None, out=str(run_dir), context=DistributedContext())
    return train_locomotion_run(run, DistributedContext())


def test_a_resumed_run_continues_its_episodes_as_if_never_stopped_and_an_old_checkpoint_starts_fresh_ones(
    tmp_path, monkeypatch, capsys
):
    """A run stopped after its first iteration and resumed by a new env continues the episodes it had in progress
    (``checkpoints/last_env.pt``: the env's state and the episode counters): its second iteration is the uninterrupted
    run's, bit for bit (weights, optimizer, every number of the env's state), with pushes, pad forces and command
    draws frequent and an episode ending inside it. A checkpoint from before the env kept a state (the counters and
    observations inside it, the env's state empty) resumes with fresh episodes, saying why in one line."""
    from decplm.sim.locomotion_env import LocomotionEnv, LocomotionEnvConfig
    from decplm.sim.torch_bridge import TorchVecEnv
    from decplm.train.runner import Runner, RunnerConfig

    overrides = tmp_path / "overrides.json"
    overrides.write_text(json.dumps({
        "runner": {"steps_per_env": 4, "progress_bar": False, "save_interval": 100},
        "env": {"pushes": {"pad_force_hold_time": 0.06, "push_interval": 0.06}, "commands": {"resample_time": 0.1},
                "terminations": {"episode_length": 0.1}},
    }))
    monkeypatch.setenv("DECPLM_LOCOMOTION_CONFIG", str(overrides))
    reference_dir, run_dir = tmp_path / "uninterrupted", tmp_path / "run"
    _train(reference_dir, 2, resume=False)
    _train(run_dir, 1, resume=False)
    checkpoints = run_dir / "checkpoints"
    stopped = load_checkpoint(checkpoints / "last.pt")
    assert stopped["iteration"] == 1 and stopped["runner"] is None and stopped["pending_episodes"]["file"] == "last_env.pt"
    pending = load_checkpoint(checkpoints / "last_env.pt")
    assert pending["token"] == stopped["pending_episodes"]["token"] and pending["env"]["episode"]["episode_step"].tolist() == [4, 4]

    _train(run_dir, 2, resume=True)
    assert "fresh episodes" not in capsys.readouterr().out
    reference = load_checkpoint(reference_dir / "checkpoints" / "last.pt")
    resumed = load_checkpoint(checkpoints / "last.pt")
    assert resumed["iteration"] == reference["iteration"] == 2
    for part in ("model", "algorithm", "rng"):
        assert_same_tensors(resumed[part], reference[part], part)
    saved_episodes = load_checkpoint(checkpoints / "last_env.pt")
    assert_same_tensors(saved_episodes, load_checkpoint(reference_dir / "checkpoints" / "last_env.pt"))
    assert saved_episodes["env"]["episode"]["episode_step"].tolist() == [3, 3]  # 8 steps: one 5-step episode ended

    # A checkpoint from before: the runner's counters and observations inside it, the env's state empty.
    env = TorchVecEnv(LocomotionEnv(LocomotionEnvConfig.from_dict(json.loads((run_dir / "locomotion_env.json").read_text())),
                                    device="cpu"))
    old = {key: value for key, value in stopped.items() if key != "pending_episodes"}
    old.update(env={}, runner={"episode_return": pending["episode_return"], "episode_length": pending["episode_length"],
                               "observations": {group: value.clone() for group, value in env.observe().items()}})
    save_checkpoint(tmp_path / "old" / "checkpoints" / "last.pt", old)
    runner = Runner(env, RunnerConfig.from_dict(stopped["config"]), tmp_path / "old")
    runner.load(tmp_path / "old" / "checkpoints" / "last.pt")
    out = capsys.readouterr().out
    assert runner.observations is None, "the saved observations belong to episodes this env does not have"
    assert "a checkpoint from before a LocomotionEnv kept one" in out and "starting fresh episodes" in out, out
