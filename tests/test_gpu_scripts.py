"""``scripts/gpu/train.sh`` starts or resumes a run under a time limit; the configs that reproduce the shipped policies."""

from __future__ import annotations

from tests.helpers import ROOT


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
    assert [p.name for p in plm] == ["finetune.json", "finetune_box_log.json", "finetune_cylinder.json", "paper.json", "train.json"]
    assert len(locomotion) == 7
    for path in plm:
        overrides = json.loads(path.read_text())
        rest = {key: value for key, value in overrides.items() if key != "env"}
        config = apply_overrides(PLMTrainingConfig(), rest, path.name)
        apply_overrides(PLMEnvConfig(), overrides.get("env", {}), f"{path.name}: env")
        if path.name.startswith("finetune"):  # phase 3 only, from the run before (--init)
            assert config.curriculum.start_phase == 3 and not config.curriculum.auto_advance
        else:  # phases 1 -> 2 -> 3
            assert config.curriculum.start_phase == 1 and config.curriculum.auto_advance
    # The fine-tune is the base run's recipe on a shallower squeeze, with a short critic warm-up.
    train, finetune = (json.loads((ROOT / "configs" / "high_level" / name).read_text()) for name in ("train.json", "finetune.json"))
    assert finetune["env"] == {**train["env"], "arm_squeeze_reference": 0.03} and train["env"]["arm_squeeze_reference"] == 0.06
    assert finetune["runner"] == {**train["runner"], "critic_warmup_iterations": 5}
    assert finetune["curriculum"] == {**train["curriculum"], "start_phase": 3, "auto_advance": False}
    # The second fine-tune is that recipe on the box and the log together.
    box_log = json.loads((ROOT / "configs" / "high_level" / "finetune_box_log.json").read_text())
    assert box_log == {**finetune, "training_payload": ["box", "log"]}
    # The shipped team's last fine-tune is the second with an upright cylinder (a file in configs/) and payloads to 4 kg.
    cylinder = json.loads((ROOT / "configs" / "high_level" / "finetune_cylinder.json").read_text())
    *built_in, cylinder_file = cylinder["training_payload"]
    assert built_in == ["box", "log"] and (ROOT / cylinder_file).is_file()
    assert cylinder["env"] == {**box_log["env"], "randomization": {"payload_mass_range": [0.1, 4.0]}}
    assert {k: v for k, v in cylinder.items() if k not in ("env", "training_payload")} == {
        k: v for k, v in box_log.items() if k not in ("env", "training_payload")}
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
