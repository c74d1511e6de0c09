"""CLI smoke test: ``decplm train locomotion`` (2 short iterations, then a resume continuing its episodes) and ``decplm eval locomotion``
on the checkpoint it wrote (in the test's process), a missing policy refused by ``python -m decplm``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from decplm.errors import DecplmError


def test_train_resume_and_eval_locomotion(tmp_path, decplm_cli):
    overrides = tmp_path / "overrides.json"
    overrides.write_text(json.dumps({"runner": {"steps_per_env": 4, "progress_bar": False}, "eval_episode_length": 0.3}))

    def run_cli(args):  # on the CPU even where the test process sees a GPU (DECPLM_TEST_DEVICES=cuda)
        result = decplm_cli(*args, "--device", "cpu", DECPLM_LOCOMOTION_CONFIG=overrides)
        assert result.returncode == 0, result.stderr[-3000:]
        return result

    run_dir = tmp_path / "run"
    run_cli(["train", "locomotion", "--worlds", "4", "--iterations", "2", "--out", str(run_dir)])
    assert (run_dir / "config.json").exists() and (run_dir / "locomotion_env.json").exists()
    assert list(run_dir.glob("events.out.tfevents.*"))
    checkpoint = torch.load(run_dir / "checkpoints" / "last.pt", weights_only=False)
    assert checkpoint["iteration"] == 2 and checkpoint["global_step"] == 2 * 4 * 4
    assert checkpoint["observation_layout"]["policy"][-1] == ["arm_joint_pos", 6]
    assert json.loads((run_dir / "locomotion_env.json").read_text())["world_count"] == 4

    assert checkpoint["pending_episodes"]["file"] == "last_env.pt" and (run_dir / "checkpoints" / "last_env.pt").exists()

    resumed = run_cli(["train", "locomotion", "--resume", str(run_dir), "--iterations", "3"])
    assert "fresh episodes" not in resumed.stdout, resumed.stdout[-2000:]  # the episodes in progress continue
    assert torch.load(run_dir / "checkpoints" / "last.pt", weights_only=False)["iteration"] == 3

    out = tmp_path / "eval.json"
    evaluated = run_cli(["eval", "locomotion", "--policy", str(run_dir / "checkpoints" / "last.pt"), "--episodes", "3",
                         "--json", str(out), "--walk-check", "--diagnose-falls"])
    report = json.loads(out.read_text())
    # Inside its run directory the checkpoint is evaluated under the run's env config, and both the JSON and the
    # output say so.
    assert report["env_config"] == str(run_dir / "locomotion_env.json")
    assert "evaluated under the run's env config" in evaluated.stdout
    copy = tmp_path / "copy.pt"
    copy.write_bytes((run_dir / "checkpoints" / "last.pt").read_bytes())
    outside = run_cli(["eval", "locomotion", "--policy", str(copy), "--episodes", "1", "--conditions", "undisturbed",
                       "--carry-check", "--json", str(tmp_path / "copy.json")])
    copied = json.loads((tmp_path / "copy.json").read_text())
    assert copied["env_config"] == "defaults" and "env config" not in outside.stdout
    # --carry-check: the IK reference carried the 2-robot box on these legs, one protocol episode (shortened here).
    carry = copied["carry_check"]
    assert (carry["payload"], carry["robots"], carry["episodes"]) == ("box", 2, 1)
    assert carry["low_level"].startswith("copy.pt@")  # on the legs evaluated, not the shipped ones
    assert 0.0 <= carry["drop_rate"] <= 100.0 and len(carry["normal_force_per_robot"]) == 2
    assert "carry check (the IK reference on the 2-robot box, 1 episodes)" in outside.stdout
    walk = report["walk_check"]
    assert (walk["speed"], walk["seconds"], walk["worlds"]) == (0.3, 3.0, 4)
    for row in (walk["forward"], walk["stand"]):
        assert len(row["distance"]) == len(row["fell"]) == len(row["base_height"]) == len(row["hip_offset"]) == 4
        assert all(isinstance(f, bool) for f in row["fell"]) and all(h >= 0.0 for h in row["hip_offset"])
    for key in ("lin_vel_error", "ang_vel_error", "fall_rate", "episodes", "policy", "seed", "device", "commit"):
        assert key in report
    assert set(report["command_sets"]) == {"uniform_0.4", "uniform_1.0"}
    for row in report["command_sets"].values():
        assert row["episodes"] == 3 and 0.0 <= row["fall_rate"] <= 100.0
        assert 0.0 < row["lin_vel_error"] < 5.0 and 0.0 < row["ang_vel_error"] < 5.0
    assert report["lin_vel_error"] == report["command_sets"]["uniform_0.4"]["lin_vel_error"]
    assert report["episodes"] == 3 and report["device"] == "cpu"
    # Each condition by name: undisturbed first (the top level's figures), then the disturbed ones on the ±0.4 set.
    assert report["conditions"] == ["undisturbed", "disturbed", "pinch_load"]
    assert report["undisturbed"]["command_sets"] == report["command_sets"]
    for condition in ("disturbed", "pinch_load"):
        assert set(report[condition]["command_sets"]) == {"uniform_0.4"} and report[condition]["episodes"] == 3
    # --diagnose-falls: each condition's falls split by command, and under the pinch load by the load too.
    for condition in report["conditions"]:
        falls = report[condition]["falls"]
        assert falls["episodes"] == 3 and falls["falls"] == round(report[condition]["fall_rate"] * 3 / 100)
        assert sum(r["episodes"] for r in falls["by_command"]["abs_wz"]) == 3 and len(falls["fallen"]) == falls["falls"]
        assert ("by_pinch_load" in falls) == (condition == "pinch_load")
    assert sum(r["episodes"] for r in report["pinch_load"]["falls"]["by_pinch_load"]["back"]) == 3


def test_time_limit_stops_the_cli_run_with_a_checkpoint_its_resume_continues(tmp_path, decplm_cli, env_step_clock):
    """``--time-limit``: on a clock where each env step takes one second (4 a world's iteration), a 20 s limit leaves
    room for iterations 1-3 (after the third, 8 s are left, less than 1.5 x 4 s + the 5 s slack): the run saves
    iteration 3 and exits 0, and ``--resume`` goes on at iteration 4. A limit used up before the first iteration
    fails in one line and writes nothing."""
    now = env_step_clock
    overrides = tmp_path / "overrides.json"
    overrides.write_text(json.dumps({"runner": {"steps_per_env": 4, "save_interval": 100, "progress_bar": False}}))
    run_dir = tmp_path / "run"
    args = ["train", "locomotion", "--device", "cpu", "--worlds", "2", "--iterations", "50", "--out", run_dir]

    short = decplm_cli(*args, "--time-limit", "4", DECPLM_LOCOMOTION_CONFIG=overrides)
    assert short.returncode == 2 and "used up before the first iteration" in short.stderr, short.stderr[-2000:]
    assert not (run_dir / "checkpoints" / "last.pt").exists()

    limited = decplm_cli(*args, "--time-limit", "20")
    assert limited.returncode == 0, limited.stderr[-3000:]
    assert "stopped for the time limit after iteration 3 of 50" in limited.stdout and now[0] <= 20.0
    stopped = torch.load(run_dir / "checkpoints" / "last.pt", weights_only=False)
    assert stopped["iteration"] == 3 and stopped["global_step"] == 3 * 2 * 4

    resumed = decplm_cli("train", "locomotion", "--device", "cpu", "--resume", run_dir, "--iterations", "4")
    assert resumed.returncode == 0 and "time limit" not in resumed.stdout, resumed.stderr[-3000:]
    final = torch.load(run_dir / "checkpoints" / "last.pt", weights_only=False)
    assert final["iteration"] == 4 and final["global_step"] == 4 * 2 * 4
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run_dir))
    events.Reload()
    assert [e.value for e in events.Scalars("charts/iteration")] == [1.0, 2.0, 3.0, 4.0]
    for bad in ("0", "-5", "nan", "soon"):
        code = decplm_cli(*args, "--time-limit", bad).returncode
        assert code == 2


def test_locomotion_conditions_set_the_disturbances():
    """The named conditions switch the arm motions, pad forces, kicks and pinch load, and nothing else; the CLI's
    list of names is the library's."""
    from decplm import cli
    from decplm.kernels.locomotion import ArmDisturbanceConfig, PushConfig
    from decplm.sim.evaluation_diagnosis import DIAGNOSES
    from decplm.sim.locomotion_env import LOCOMOTION_EVAL_CONDITIONS, LocomotionEnvConfig, evaluation_condition_config

    assert cli._LOCOMOTION_CONDITIONS == LOCOMOTION_EVAL_CONDITIONS and cli._DIAGNOSES == DIAGNOSES
    parser = cli.build_parser()
    args = parser.parse_args(["eval", "locomotion", "--policy", "p.pt", "--json", "o.json", "--conditions", "pinch_load, undisturbed"])
    assert args.conditions == ("pinch_load", "undisturbed")
    assert parser.parse_args(["eval", "locomotion", "--policy", "p.pt", "--json", "o.json"]).conditions == LOCOMOTION_EVAL_CONDITIONS
    for bad in ("windy", "disturbed,disturbed", ""):
        with pytest.raises(SystemExit):
            parser.parse_args(["eval", "locomotion", "--policy", "p.pt", "--json", "o.json", "--conditions", bad])
    base = LocomotionEnvConfig(world_count=3, seed=7)
    still = evaluation_condition_config(base, "undisturbed")
    assert still.arm.range_fraction == 0.0 and still.arm.folded_probability == 1.0
    assert still.pushes.pad_force == 0.0 and still.pushes.push_velocity == 0.0 and still.pinch_load.probability == 0.0
    shaken = evaluation_condition_config(base, "disturbed")
    assert shaken.arm == ArmDisturbanceConfig() and shaken.pushes == PushConfig() and shaken.pinch_load.probability == 0.0
    loaded = evaluation_condition_config(base, "pinch_load")
    assert loaded.pushes == PushConfig() and loaded.pinch_load.probability == 1.0
    assert (loaded.world_count, loaded.seed, loaded.rewards) == (3, 7, base.rewards)
    with pytest.raises(DecplmError, match="unknown locomotion evaluation condition"):
        evaluation_condition_config(base, "windy")


def test_eval_rejects_missing_policy(tmp_path):
    env = dict(os.environ, CUDA_VISIBLE_DEVICES="")
    result = subprocess.run(
        [sys.executable, "-m", "decplm", "eval", "locomotion", "--policy", str(tmp_path / "nope.pt"), "--json", str(tmp_path / "x.json")],
        env=env, capture_output=True, text=True, timeout=120,
    )
    assert result.returncode != 0 and "does not exist" in result.stderr


def test_a_misspelt_override_is_an_error_that_names_it(tmp_path, monkeypatch, capsys):
    """A field of DECPLM_LOCOMOTION_CONFIG that names nothing fails before any training, saying which and what exists
    (it used to be dropped without a word, so a staged run trained on the defaults)."""
    from decplm.cli import main

    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "")
    overrides = tmp_path / "overrides.json"
    for bad, named in [
        ({"env": {"comands": {"lin_vel_x": 0.5}}}, "env.comands"),
        ({"env": {"commands": {"lin_vel": 0.5}}}, "env.commands.lin_vel"),
        ({"runner": {"steps_per_environment": 4}}, "runner.steps_per_environment"),
        ({"envs": {}}, "envs"),
    ]:
        overrides.write_text(json.dumps(bad))
        monkeypatch.setenv("DECPLM_LOCOMOTION_CONFIG", str(overrides))
        assert main(["train", "locomotion", "--device", "cpu", "--worlds", "2", "--out", str(tmp_path / "run")]) != 0
        err = capsys.readouterr().err
        assert named in err, err
        assert not (tmp_path / "run" / "checkpoints").exists()
    overrides.write_text(json.dumps({"env": {"comands": {}}}))
    assert main(["eval", "locomotion", "--policy", str(Path(__file__).resolve().parents[1] / "assets" / "policies" / "locomotion.pt"), "--json", str(tmp_path / "e.json")]) != 0
    assert "env.comands" in capsys.readouterr().err


def test_carry_check_takes_its_own_episode_count_or_eval_s():
    """``--carry-check N`` runs N carry episodes; bare, as many as ``--episodes``; absent, none; 0 is refused."""
    from decplm.cli import _carry_check_episodes, build_parser

    parser = build_parser()
    base = ["eval", "locomotion", "--policy", "p.pt", "--json", "o.json", "--episodes", "40"]
    assert _carry_check_episodes(parser.parse_args([*base, "--carry-check", "8"])) == 8
    assert _carry_check_episodes(parser.parse_args([*base, "--carry-check"])) == 40
    assert _carry_check_episodes(parser.parse_args(base)) is None
    with pytest.raises(SystemExit):
        parser.parse_args([*base, "--carry-check", "0"])
