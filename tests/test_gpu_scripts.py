"""The GPU runbook's CPU-side helpers: the ahead-of-time kernel cache notes the block size each launch asks for and runs the sweep it is asked for."""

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
    aot.main(str(tmp_path / "with_sweep.tgz"), sweep_policy="assets/policies/plm_gpu_run4.pt")
    assert [argv[0] for argv in calls] == ["train", "sweep"]
    sweep = calls[1]
    assert sweep[sweep.index("--policy") + 1] == "aot=assets/policies/plm_gpu_run4.pt"
    assert sweep[sweep.index("--parts") + 1] == "team,ood"
    assert sweep[sweep.index("--episodes") + 1] == "1" and sweep[sweep.index("--device") + 1] == "cpu"
    assert all(recording)  # both ran while the block sizes were being recorded
    assert (tmp_path / "with_sweep.tgz").is_file()

    codes["sweep"] = 3
    with pytest.raises(SystemExit, match="one-episode CPU sweep failed"):
        aot.main(str(tmp_path / "failed.tgz"), sweep_policy="x.pt")


def test_the_gpu_training_configs_name_only_fields_that_exist():
    """Every ``scripts/gpu/configs/plm_*.json`` (``DECPLM_PLM_CONFIG`` of the GPU runs) overrides fields of the
    PLM training config and, under ``env``, of the environment's: a misspelt key would only fail on the GPU."""
    import json

    from decplm.overrides import apply_overrides
    from decplm.sim.plm_env import PLMEnvConfig
    from decplm.train.plm import PLMTrainingConfig

    paths = sorted((ROOT / "scripts" / "gpu" / "configs").glob("plm_*.json"))
    assert len(paths) >= 4
    for path in paths:
        overrides = json.loads(path.read_text())
        rest = {key: value for key, value in overrides.items() if key != "env"}
        apply_overrides(PLMTrainingConfig(), rest, path.name)
        apply_overrides(PLMEnvConfig(), overrides.get("env", {}), f"{path.name}: env")


def test_the_gpu_locomotion_configs_name_only_fields_that_exist():
    """Every ``scripts/gpu/configs/loco_*.json`` (``DECPLM_LOCOMOTION_CONFIG`` of ``loco.sh``) overrides fields of the
    locomotion environment's config (``env``) and the runner's (``runner``), and nothing else."""
    import json

    from decplm.cli import LOCOMOTION_OVERRIDE_KEYS
    from decplm.overrides import apply_overrides
    from decplm.sim.locomotion_env import LocomotionEnvConfig
    from decplm.train import RunnerConfig

    paths = sorted((ROOT / "scripts" / "gpu" / "configs").glob("loco_*.json"))
    assert {"loco_easy.json", "loco_mid2.json", "loco_pinch.json"} <= {p.name for p in paths}
    for path in paths:
        overrides = json.loads(path.read_text())
        assert set(overrides) <= set(LOCOMOTION_OVERRIDE_KEYS), path.name
        env = apply_overrides(LocomotionEnvConfig(), overrides.get("env", {}), f"{path.name}: env")
        apply_overrides(RunnerConfig(), overrides.get("runner", {}), f"{path.name}: runner")
        if path.name == "loco_pinch.json":
            assert env.pinch_load.probability == 0.5


def test_seed_run_makes_a_run_directory_that_resume_reads_and_never_overwrites_one(tmp_path):
    import json

    from decplm.errors import CheckpointMismatchError
    from decplm.train.checkpoint import FORMAT_VERSION, load_checkpoint, save_checkpoint
    from decplm.train.plm import PLMTrainingConfig

    seed = load_script("scripts/gpu/seed_run.py")
    plm = PLMTrainingConfig(world_count=7).to_dict()
    resumable = {"format_version": FORMAT_VERSION, "iteration": 807, "plm": plm, "algorithm": {"optimizer": {}}}
    save_checkpoint(tmp_path / "resumable.pt", resumable)
    run = tmp_path / "run"
    assert seed.seed_run(tmp_path / "resumable.pt", run)
    assert load_checkpoint(run / "checkpoints" / "last.pt")["iteration"] == 807
    assert PLMTrainingConfig.from_dict(json.loads((run / "plm_config.json").read_text())).world_count == 7
    # A run already there (going on on a warm machine) is left as it is.
    save_checkpoint(tmp_path / "other.pt", {**resumable, "iteration": 1})
    assert not seed.seed_run(tmp_path / "other.pt", run)
    assert load_checkpoint(run / "checkpoints" / "last.pt")["iteration"] == 807
    # Weights alone cannot be resumed; a checkpoint of another trainer has no PLM config.
    save_checkpoint(tmp_path / "weights.pt", {**resumable, "algorithm": None})
    with pytest.raises(CheckpointMismatchError, match="weights only"):
        seed.seed_run(tmp_path / "weights.pt", tmp_path / "run2")
    save_checkpoint(tmp_path / "loco.pt", {k: v for k, v in resumable.items() if k != "plm"})
    with pytest.raises(CheckpointMismatchError, match="not a PLM training checkpoint"):
        seed.seed_run(tmp_path / "loco.pt", tmp_path / "run3")
    assert not (tmp_path / "run2").exists() and not (tmp_path / "run3").exists()
    # Another world count (a GPU run going on on a CPU).
    assert seed.seed_run(tmp_path / "resumable.pt", tmp_path / "run4", world_count=64)
    assert PLMTrainingConfig.from_dict(json.loads((tmp_path / "run4" / "plm_config.json").read_text())).world_count == 64
    with pytest.raises(ValueError, match="world_count"):
        seed.seed_run(tmp_path / "resumable.pt", tmp_path / "run5", world_count=0)


def test_check_deps_fails_on_a_missing_package_and_warns_on_an_optional_one_or_a_version_out_of_range(tmp_path, capsys):
    check = load_script("scripts/gpu/check_deps.py")
    assert check.problems() == {}  # this environment was installed from pyproject.toml
    assert check.main([]) == 0
    pyproject = tmp_path / "pyproject.toml"
    pyproject.write_text('[project]\ndependencies = ["numpy>=1.0", "no-such-package-decplm>=1", "numpy-x>=0", '
                         '"pytest<1"]\n')
    found = check.problems(pyproject)
    assert set(found) == {"no-such-package-decplm", "numpy-x", "pytest"}
    assert found["no-such-package-decplm"].startswith("missing") and "installed" in found["pytest"]
    assert check.main(["--pyproject", str(pyproject)]) == 1
    err = capsys.readouterr().err
    assert "no-such-package-decplm: missing" in err and "pytest: " in err and "needs pytest<1 (passes here)" in err
    args = ["--pyproject", str(pyproject), "--optional", "no-such-package-decplm", "numpy-x"]
    assert check.main(args) == 0  # what is missing is optional; pytest's version only warns
    assert check.main([*args, "--strict"]) == 1  # unless strict
    assert "(passes here)" in capsys.readouterr().err
