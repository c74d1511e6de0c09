"""PLM training from the command line: a killed run resumed where it stopped, a frozen low-level checkpoint in the
step (and carried by every high-level checkpoint), two processes in lockstep, bad input in one line.

Apart from ``test_plm_training.py`` so that the two test workers (``pytest -n 2 --dist loadfile``) share the slow
training tests between them."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from decplm.errors import CheckpointMismatchError
from decplm.train.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parent.parent


def _env(overrides: Path, cache: Path) -> dict:
    return {"DECPLM_PLM_CONFIG": str(overrides), "DECPLM_CONTACT_BANK_CACHE": str(cache)}


def _cli(args, overrides: Path, cache: Path):
    env = {**os.environ, **_env(overrides, cache), "OMP_NUM_THREADS": "1", "CUDA_VISIBLE_DEVICES": ""}
    return subprocess.Popen([sys.executable, "-m", "decplm", "train", "plm", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def test_killed_cli_run_resumes_with_its_iteration_and_phase(tmp_path, decplm_cli):
    overrides = tmp_path / "overrides.json"
    overrides.write_text(json.dumps({
        "contact_set_count": 2,
        "runner": {"steps_per_env": 4, "save_interval": 1, "progress_bar": False, "ppo": {"epoch_count": 1, "minibatch_count": 1}},
        "curriculum": {"min_phase_iterations": 1, "max_phase_iterations": [2, 100]},
    }))
    run_dir = tmp_path / "run"
    process = _cli(["--worlds", "2", "--iterations", "200", "--device", "cpu", "--out", str(run_dir)], overrides, tmp_path)
    deadline = time.monotonic() + 150
    # iteration_<n>.pt is written before last.pt: once iteration 4's file exists, last.pt holds iteration >= 3.
    while not (run_dir / "checkpoints" / "iteration_000004.pt").exists():
        assert process.poll() is None, process.stdout.read()[-3000:]
        assert time.monotonic() < deadline, "the run wrote no fourth checkpoint in time"
        time.sleep(0.2)
    process.send_signal(signal.SIGKILL)  # no clean exit, no final save
    process.wait()
    killed_at = load_checkpoint(run_dir / "checkpoints" / "last.pt")
    stopped = killed_at["iteration"]
    assert stopped >= 3 and killed_at["curriculum"]["phase"] == 2 and killed_at["curriculum"]["switches"] == [[2, 1, 2]]

    # The resume needs no process of its own.
    resumed = decplm_cli("train", "plm", "--resume", run_dir, "--iterations", stopped + 2, **_env(overrides, tmp_path))
    assert resumed.returncode == 0, (resumed.stdout + resumed.stderr)[-3000:]
    final = load_checkpoint(run_dir / "checkpoints" / "last.pt")
    assert final["iteration"] == stopped + 2
    assert final["curriculum"]["phase"] == 2 and final["curriculum"]["switches"] == [[2, 1, 2]]
    assert final["curriculum"]["phase_iterations"] == killed_at["curriculum"]["phase_iterations"] + 2
    assert final["global_step"] == killed_at["global_step"] + 2 * 2 * 4
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run_dir))
    events.Reload()
    phases = [e.value for e in events.Scalars("curriculum/phase")]
    assert phases[:2] == [1.0, 1.0] and set(phases[2:]) == {2.0}


def test_time_limit_stops_a_plm_run_with_its_curriculum_and_the_resume_goes_on_at_the_next_iteration(
        tmp_path, decplm_cli, env_step_clock):
    """``train plm --time-limit 20`` on a clock where each env step takes one second (an iteration 4 s): after
    iteration 3 the next one would not end in time, so the run saves and exits 0 in phase 2 (switched after
    iteration 2); its resume runs iteration 4 in the same phase, the switch kept."""
    now = env_step_clock
    overrides = tmp_path / "overrides.json"
    overrides.write_text(json.dumps({
        "contact_set_count": 2,
        "runner": {"steps_per_env": 4, "save_interval": 100, "progress_bar": False, "ppo": {"epoch_count": 1, "minibatch_count": 1}},
        "curriculum": {"min_phase_iterations": 1, "max_phase_iterations": [2, 100]},
    }))
    run_dir = tmp_path / "run"
    limited = decplm_cli("train", "plm", "--worlds", "2", "--iterations", "50", "--device", "cpu", "--out", run_dir,
                         "--time-limit", "20", **_env(overrides, tmp_path))
    assert limited.returncode == 0, (limited.stdout + limited.stderr)[-3000:]
    assert "stopped for the time limit after iteration 3 of 50" in limited.stdout and now[0] <= 20.0
    stopped = load_checkpoint(run_dir / "checkpoints" / "last.pt")
    assert stopped["iteration"] == 3 and stopped["curriculum"]["phase"] == 2 and stopped["curriculum"]["switches"] == [[2, 1, 2]]

    resumed = decplm_cli("train", "plm", "--resume", run_dir, "--iterations", "4", **_env(overrides, tmp_path))
    assert resumed.returncode == 0, (resumed.stdout + resumed.stderr)[-3000:]
    final = load_checkpoint(run_dir / "checkpoints" / "last.pt")
    assert final["iteration"] == 4 and final["global_step"] == 4 * 2 * 4
    assert final["curriculum"]["switches"] == [[2, 1, 2]]
    assert final["curriculum"]["phase_iterations"] == stopped["curriculum"]["phase_iterations"] + 1


def test_cli_rejects_a_bad_variant_in_one_line(capsys):
    from decplm.cli import main

    assert main(["train", "plm", "--variant", "const+,cf_maybe", "--device", "cpu"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "variant" in err[0]


def test_train_plm_with_a_frozen_low_level_checkpoint(tmp_path, decplm_cli):
    """``--low-level`` plugs a ``decplm train locomotion`` checkpoint into the PLM step as Warp kernels."""
    import shutil

    # The shipped locomotion policy (a `decplm train locomotion` checkpoint without its pending episodes), copied:
    # this test replaces the file.
    checkpoint = tmp_path / "loco" / "checkpoints" / "last.pt"
    checkpoint.parent.mkdir(parents=True)
    shutil.copy(ROOT / "assets" / "policies" / "locomotion.pt", checkpoint)
    overrides = tmp_path / "plm.json"
    overrides.write_text(json.dumps({
        "contact_set_count": 2,
        "runner": {"steps_per_env": 4, "save_interval": 1, "progress_bar": False, "ppo": {"epoch_count": 1, "minibatch_count": 1}},
    }))
    env = _env(overrides, tmp_path)

    def run(args):  # this test's commands, in its process: (exit status, stdout, stderr)
        result = decplm_cli(*args, **env)
        return result.returncode, result.stdout, result.stderr

    code, out, err = run(["train", "plm", "--worlds", "2", "--iterations", "1", "--device", "cpu", "--phase", "3",
                          "--low-level", checkpoint, "--out", tmp_path / "plm"])
    assert code == 0, (out + err)[-3000:]
    config = json.loads((tmp_path / "plm" / "plm_config.json").read_text())
    assert config["low_level_policy"] == str(checkpoint.resolve())
    # The high-level checkpoint carries the low level it trained on: replacing the file (as shipping a better
    # locomotion policy replaces assets/policies/locomotion.pt) does not change what a resume, a warm start or an
    # evaluation of it drives.
    import hashlib

    from decplm.cli import _policy_training_context
    from decplm.sim.low_level import low_level_bundle

    original = hashlib.sha256(checkpoint.read_bytes()).hexdigest()
    first = torch.load(tmp_path / "plm" / "checkpoints" / "last.pt", weights_only=True)
    assert first["low_level"]["sha256"] == original and first["low_level"]["source"] == str(checkpoint.resolve())
    trained = torch.load(checkpoint, weights_only=True)
    replaced = {**trained, "model": {k: v + 1.0 if k.endswith("weight") else v for k, v in trained["model"].items()}}
    torch.save(replaced, checkpoint)
    code, out, err = run(["train", "plm", "--resume", tmp_path / "plm", "--iterations", "2"])
    assert code == 0 and "has changed since this run began" in out + err, (out + err)[-3000:]
    last = torch.load(tmp_path / "plm" / "checkpoints" / "last.pt", weights_only=True)
    assert last["iteration"] == 2 and last["low_level"]["sha256"] == original
    code, out, err = run(["train", "plm", "--resume", tmp_path / "plm", "--iterations", "3", "--low-level", checkpoint])
    assert code == 2 and "is not the low-level policy this run trained on" in err, (out + err)[-3000:]
    bundle = low_level_bundle(tmp_path / "plm" / "checkpoints" / "last.pt")
    for key, value in trained["model"].items():
        assert torch.equal(bundle["model"][key], value), key
    assert _policy_training_context(str(tmp_path / "plm" / "checkpoints" / "last.pt"))[0] == str(tmp_path / "plm" / "checkpoints" / "last.pt")
    from decplm.sim.low_level import FrozenLocomotionController

    provenance = FrozenLocomotionController.from_checkpoint(tmp_path / "plm" / "checkpoints" / "last.pt", 1, 2, "cpu").provenance
    assert provenance["sha256"] == original and provenance["source"] == str(checkpoint.resolve())  # what eval reports
    code, out, err = run(["train", "plm", "--init", tmp_path / "plm" / "checkpoints" / "last.pt", "--worlds", "2",
                          "--iterations", "1", "--device", "cpu", "--phase", "3", "--out", tmp_path / "plm_init"])
    assert code == 0, (out + err)[-3000:]
    warm_last = torch.load(tmp_path / "plm_init" / "checkpoints" / "last.pt", weights_only=True)
    assert warm_last["low_level"]["sha256"] == original
    assert json.loads((tmp_path / "plm_init" / "plm_config.json").read_text())["low_level_policy"] == str(
        (tmp_path / "plm" / "checkpoints" / "last.pt").resolve())
    # The warm start records the --init checkpoint, whose bundle is unchanged: its resume says nothing has changed.
    code, out, err = run(["train", "plm", "--resume", tmp_path / "plm_init", "--iterations", "2"])
    assert code == 0 and "has changed since" not in out + err, (out + err)[-3000:]
    with pytest.raises(CheckpointMismatchError, match="not a low-level locomotion checkpoint"):
        low_level_bundle(_strip_low_level(warm_last, tmp_path))
    code, out, err = run(["train", "plm", "--worlds", "2", "--iterations", "1", "--device", "cpu", "--low-level",
                          tmp_path / "none.pt", "--out", tmp_path / "plm2"])
    assert code == 2 and "does not exist" in err, (out + err)[-3000:]
    code, out, err = run(["train", "plm", "--init", checkpoint, "--iterations", "1", "--out", tmp_path / "plm3"])
    assert code == 2 and "is a low-level locomotion checkpoint" in err and "--low-level" in err, (out + err)[-3000:]
    assert err.count("term") == 0  # named for what it is, not as a list of every differing observation term
    for resume in (checkpoint, tmp_path / "plm" / "checkpoints" / "last.pt"):
        code, out, err = run(["train", "plm", "--resume", resume, "--iterations", "1"])
        assert code == 2 and "--resume takes a run directory" in err and "--init" in err, (out + err)[-3000:]
    assert not (tmp_path / "plm3").exists()


def _strip_low_level(checkpoint: dict, tmp_path: Path) -> Path:
    """A high-level checkpoint without its bundle: not a low-level policy."""
    import torch

    path = tmp_path / "no_low_level.pt"
    torch.save({key: value for key, value in checkpoint.items() if key != "low_level"}, path)
    return path


def test_distributed_train_plm_keeps_two_processes_in_lockstep(tmp_path):
    """``torchrun -m decplm train plm --distributed`` with 2 gloo processes on the CPU: one run directory, one
    checkpoint, each process with its own worlds (its own training scene folder) and the same networks."""
    overrides = tmp_path / "overrides.json"
    overrides.write_text(json.dumps({
        "contact_set_count": 2,
        "runner": {"steps_per_env": 4, "save_interval": 1, "progress_bar": False, "ppo": {"epoch_count": 1, "minibatch_count": 1}},
    }))
    env = {**os.environ, "DECPLM_PLM_CONFIG": str(overrides), "DECPLM_CONTACT_BANK_CACHE": str(tmp_path), "OMP_NUM_THREADS": "1",
           "CUDA_VISIBLE_DEVICES": ""}
    run_dir = tmp_path / "run"
    result = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "-m", "decplm", "train", "plm",
         "--distributed", "--device", "cpu", "--worlds", "2", "--iterations", "2", "--phase", "1", "--out", str(run_dir)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=400,
    )
    assert result.returncode == 0, (result.stdout + result.stderr)[-4000:]
    assert (run_dir / "rank_0").is_dir() and (run_dir / "rank_1").is_dir()
    checkpoint = load_checkpoint(run_dir / "checkpoints" / "last.pt")
    assert checkpoint["iteration"] == 2 and checkpoint["process_count"] == 2
    # Both processes' worlds count: 2 processes x 2 worlds x 4 steps x 2 iterations.
    assert checkpoint["global_step"] == 2 * 2 * 4 * 2
    assert len(list(run_dir.rglob("events.out.tfevents*"))) == 1


@pytest.mark.parametrize("phase", [None, 2])
def test_phase_on_the_command_line_holds_over_a_config_files_curriculum(tmp_path, monkeypatch, phase):
    """``DECPLM_PLM_CONFIG`` sets fields of a new run; ``--phase`` (given) holds over a file that starts elsewhere,
    and without it the file's curriculum stands (configs/high_level/train.json starts in phase 1, auto-advancing)."""
    from decplm.train.distributed import DistributedContext
    from decplm.train.plm_task import start_plm_run

    monkeypatch.setenv("DECPLM_PLM_CONFIG", str(Path(__file__).resolve().parent.parent / "configs/high_level/train.json"))
    run = start_plm_run(
        device="cpu", variant="const+,cf+", robot_count=2, baseline="mappo", seed=0, phase=phase, low_level=None,
        worlds=2, iterations=1, resume=None, init=None, init_noise="checkpoint", out=str(tmp_path / "run"),
        context=DistributedContext(),
    )
    curriculum = run.config.curriculum
    assert (curriculum.start_phase, curriculum.auto_advance) == ((1, True) if phase is None else (2, False))
    assert curriculum.min_phase_iterations == 100  # the file's own fields still apply
