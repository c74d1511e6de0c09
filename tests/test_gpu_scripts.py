"""``scripts/gpu/``: the ahead-of-time kernel cache notes the block size each launch asks for and runs the sweep it is
asked for; ``train.sh`` starts or resumes a run under a time limit; the configs that reproduce the shipped policies."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from tests.helpers import ROOT, load_script


@wp.kernel(module="unique")
def _plain(values: wp.array(dtype=float)):
    values[wp.tid()] += 1.0


@wp.kernel(module="unique")
def _tiled(values: wp.array(dtype=float)):
    i, lane = wp.tid()
    if lane == 0:
        values[i] += 1.0


def test_aot_cache_builds_each_module_for_the_block_sizes_its_launches_ask_for(tmp_path):
    aot = load_script("scripts/gpu/aot_cache.py")
    values = wp.zeros(4, dtype=float, device="cpu")
    launch, launch_tiled = wp.launch, wp.launch_tiled
    with aot.recording_block_dims() as requested:
        wp.launch(_plain, dim=4, inputs=[values], device="cpu")
        wp.launch(_plain, dim=4, inputs=[values], device="cpu", block_dim=128)
        # The CPU runs it with a block of 1; a GPU would launch it with 64, and its cache entry is named by that.
        wp.launch_tiled(_tiled, dim=[4], inputs=[values], block_dim=64, device="cpu")
    assert requested[_plain.module] == {aot.CUDA_DEFAULT_BLOCK_DIM, 128}
    assert requested[_tiled.module] == {64}
    assert np.allclose(values.numpy(), 3.0)  # the launches ran
    assert wp.launch is launch and wp.launch_tiled is launch_tiled  # Warp's own functions are back

    aot.compile_for_block_dim(_tiled.module, 64, 90, tmp_path)
    identifier = _tiled.module.get_module_identifier(block_dim=64)
    assert identifier != _tiled.module.get_module_identifier(block_dim=aot.CUDA_DEFAULT_BLOCK_DIM)
    built = sorted(p.name for p in (tmp_path / identifier).iterdir())
    assert any(name.endswith(".sm90.cubin") for name in built) and any(name.endswith(".meta") for name in built), built


def test_aot_cache_runs_the_sweep_it_is_asked_for_inside_the_recording_and_stops_on_its_failure(tmp_path, monkeypatch):
    """``AOT_SWEEP_POLICY`` adds a one-episode sweep of team sizes and other payloads after the training iteration, so
    the modules MuJoCo-Warp specializes to each team size are loaded (and built) too; a failing sweep stops the build."""
    import decplm.cli

    aot = load_script("scripts/gpu/aot_cache.py")
    monkeypatch.setattr(aot, "compile_for_block_dim", lambda *args: None)  # no cubins: only the calls are checked
    calls, recording = [], []
    codes = {"train": 0, "sweep": 0}

    def fake_main(argv):
        calls.append(argv)
        recording.append(wp.launch.__name__ == "recording_launch")  # the recorder has replaced Warp's launch
        return codes[argv[0]]

    monkeypatch.setattr(decplm.cli, "main", fake_main)
    aot.main(str(tmp_path / "train_only.tgz"))
    assert [argv[0] for argv in calls] == ["train"]

    calls.clear()
    recording.clear()
    aot.main(str(tmp_path / "with_sweep.tgz"), sweep_policy="assets/policies/high_level.pt")
    assert [argv[0] for argv in calls] == ["train", "sweep"]
    sweep = calls[1]
    assert sweep[sweep.index("--policy") + 1] == "aot=assets/policies/high_level.pt"
    assert sweep[sweep.index("--parts") + 1] == "team,ood"
    assert sweep[sweep.index("--episodes") + 1] == "1" and sweep[sweep.index("--device") + 1] == "cpu"
    assert all(recording)  # both ran while the block sizes were being recorded
    assert (tmp_path / "with_sweep.tgz").is_file()

    codes["sweep"] = 3
    with pytest.raises(SystemExit, match="one-episode CPU sweep failed"):
        aot.main(str(tmp_path / "failed.tgz"), sweep_policy="x.pt")


def test_the_shipped_configs_name_only_fields_that_exist():
    """Every file in ``configs/`` (what reproduces the shipped policies) overrides fields that exist: the PLM training
    config's (``env``: the environment's) or the locomotion env's and runner's; a misspelt key would only fail on the
    machine that trains."""
    import json

    from decplm.cli import LOCOMOTION_OVERRIDE_KEYS
    from decplm.overrides import apply_overrides
    from decplm.sim.locomotion_env import LocomotionEnvConfig
    from decplm.sim.plm_env import PLMEnvConfig
    from decplm.train import RunnerConfig
    from decplm.train.plm import PLMTrainingConfig

    plm = sorted((ROOT / "configs" / "high_level").glob("*.json"))
    locomotion = sorted((ROOT / "configs" / "locomotion").glob("*.json"))
    assert [p.name for p in plm] == ["paper.json", "train.json"] and len(locomotion) == 7
    for path in plm:
        overrides = json.loads(path.read_text())
        rest = {key: value for key, value in overrides.items() if key != "env"}
        config = apply_overrides(PLMTrainingConfig(), rest, path.name)
        apply_overrides(PLMEnvConfig(), overrides.get("env", {}), f"{path.name}: env")
        assert config.curriculum.start_phase == 1 and config.curriculum.auto_advance  # phases 1 -> 2 -> 3
    for path in locomotion:
        overrides = json.loads(path.read_text())
        assert set(overrides) <= set(LOCOMOTION_OVERRIDE_KEYS), path.name
        env = apply_overrides(LocomotionEnvConfig(), overrides.get("env", {}), f"{path.name}: env")
        apply_overrides(RunnerConfig(), overrides.get("runner", {}), f"{path.name}: runner")
        if path.name.startswith("stage"):  # the hip term came with stage 5
            assert (env.rewards.hip_deviation > 0) == (path.name in ("stage5_moderate_hips.json", "stage6_robust.json")), path.name


def test_train_sh_starts_a_run_then_resumes_it_under_the_time_limit(tmp_path):
    """``scripts/gpu/train.sh KIND RUN ARGS``: ``--out RUN ARGS`` while RUN has no checkpoint, then ``--resume RUN
    RESUME_ARGS`` alone; always ``--time-limit TIME_LIMIT`` (3600 s unless set). ``python`` is a stand-in here that
    prints what it was given."""
    import os
    import subprocess

    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "python").write_text('#!/bin/sh\necho "$@"\n')
    (bin_dir / "python").chmod(0o755)
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}"}
    env.pop("TIME_LIMIT", None)
    env.pop("RESUME_ARGS", None)
    script = ROOT / "scripts" / "gpu" / "train.sh"
    run = tmp_path / "run"

    def call(*args, **extra):
        return subprocess.run(["bash", str(script), *map(str, args)], env={**env, **extra}, capture_output=True, text=True)

    new = call("plm", run, "--variant", "const+,cf+", "--worlds", "8")
    assert new.returncode == 0, new.stderr
    assert new.stdout.split() == ["-m", "decplm", "train", "plm", "--time-limit", "3600", "--out", str(run),
                                  "--variant", "const+,cf+", "--worlds", "8"]
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "last.pt").write_bytes(b"")
    resumed = call("plm", run, "--variant", "const+,cf+", "--worlds", "8", TIME_LIMIT="540", RESUME_ARGS="--iterations 900")
    assert resumed.stdout.split() == ["-m", "decplm", "train", "plm", "--time-limit", "540", "--resume", str(run),
                                      "--iterations", "900"]
    missing = call("locomotion")
    assert missing.returncode != 0 and "usage: " in missing.stderr and missing.stdout == ""
