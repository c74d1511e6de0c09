"""CLI smoke test: ``decplm train locomotion`` (2 short iterations, then a resume) and ``decplm eval locomotion``
on the checkpoint it wrote, as subprocesses."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import torch


def run_cli(args, env, cwd):
    result = subprocess.run([sys.executable, "-m", "decplm", *args], env=env, cwd=cwd, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    return result


def test_train_resume_and_eval_locomotion(tmp_path):
    overrides = tmp_path / "overrides.json"
    overrides.write_text(json.dumps({"runner": {"steps_per_env": 4, "progress_bar": False}, "eval_episode_length": 0.3}))
    env = dict(os.environ, CUDA_VISIBLE_DEVICES="", DECPLM_LOCOMOTION_CONFIG=str(overrides))
    run_dir = tmp_path / "run"
    run_cli(["train", "locomotion", "--worlds", "4", "--iterations", "2", "--out", str(run_dir)], env, tmp_path)
    assert (run_dir / "config.json").exists() and (run_dir / "locomotion_env.json").exists()
    assert list(run_dir.glob("events.out.tfevents.*"))
    checkpoint = torch.load(run_dir / "checkpoints" / "last.pt", weights_only=False)
    assert checkpoint["iteration"] == 2 and checkpoint["global_step"] == 2 * 4 * 4
    assert checkpoint["observation_layout"]["policy"][-1] == ["arm_joint_pos", 6]
    assert json.loads((run_dir / "locomotion_env.json").read_text())["world_count"] == 4

    run_cli(["train", "locomotion", "--resume", str(run_dir), "--iterations", "3"], env, tmp_path)
    assert torch.load(run_dir / "checkpoints" / "last.pt", weights_only=False)["iteration"] == 3

    out = tmp_path / "eval.json"
    run_cli(["eval", "locomotion", "--policy", str(run_dir / "checkpoints" / "last.pt"), "--episodes", "3", "--json", str(out)], env, tmp_path)
    report = json.loads(out.read_text())
    for key in ("lin_vel_error", "ang_vel_error", "fall_rate", "episodes", "policy", "seed", "device", "commit"):
        assert key in report
    assert set(report["command_sets"]) == {"uniform_0.4", "uniform_1.0"}
    for row in report["command_sets"].values():
        assert row["episodes"] == 3 and 0.0 <= row["fall_rate"] <= 100.0
        assert 0.0 < row["lin_vel_error"] < 5.0 and 0.0 < row["ang_vel_error"] < 5.0
    assert report["lin_vel_error"] == report["command_sets"]["uniform_0.4"]["lin_vel_error"]
    assert report["episodes"] == 3 and report["device"] == "cpu"


def test_eval_rejects_missing_policy(tmp_path):
    env = dict(os.environ, CUDA_VISIBLE_DEVICES="")
    result = subprocess.run(
        [sys.executable, "-m", "decplm", "eval", "locomotion", "--policy", str(tmp_path / "nope.pt"), "--json", str(tmp_path / "x.json")],
        env=env, capture_output=True, text=True, timeout=120,
    )
    assert result.returncode != 0 and "does not exist" in result.stderr
