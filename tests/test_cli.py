"""The command line: help on every verb, authoring writes files, bad input exits non-zero with one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from decplm.cli import SHIPPED_POLICIES, build_parser, main
from decplm.errors import DecplmError
from decplm.usd.scene import read_scene


@pytest.mark.parametrize(
    "verb",
    [["author", "robot"], ["author", "payload"], ["author", "scene"], ["train", "locomotion"], ["train", "plm"],
     ["eval", "locomotion"], ["eval", "plm"], ["sweep"], ["bench"], ["export"], ["demo"]],
)
def test_every_verb_has_help(verb, capsys):
    with pytest.raises(SystemExit) as exit_info:
        build_parser().parse_args([*verb, "--help"])
    assert exit_info.value.code == 0
    assert "usage: decplm" in capsys.readouterr().out


def test_version_names_the_commit_and_the_stack(capsys):
    from importlib.metadata import version

    from decplm import __version__
    from decplm.provenance import git_commit

    with pytest.raises(SystemExit) as exit_info:
        build_parser().parse_args(["--version"])
    out = capsys.readouterr().out
    assert exit_info.value.code == 0
    assert out.startswith(f"decplm {__version__} (commit {git_commit()})\n")
    assert f"warp-lang {version('warp-lang')}" in out and f"newton {version('newton')}" in out and "torch " in out


def test_author_all_kinds(tmp_path):
    assert main(["author", "robot", "-o", str(tmp_path / "r.usda"), "--arm", "d1"]) == 0
    assert main(["author", "payload", "--kind", "couch", "-o", str(tmp_path / "c.usda")]) == 0
    assert main(["author", "scene", "--payload", "barrel", "--robots", "3", "-o", str(tmp_path / "s.usda")]) == 0
    assert main(["author", "scene", "--payload", str(tmp_path / "c.usda"), "--robots", "4", "-o", str(tmp_path / "s2.usda")]) == 0
    assert main(["author", "scene", "--payload", "box", "--robots", "2", "--contact-height", "0.44", "-o", str(tmp_path / "s3.usda")]) == 0
    for name in ("r.usda", "c.usda", "s.usda", "s2.usda", "s3.usda"):
        assert (tmp_path / name).stat().st_size > 1000
    high = read_scene(tmp_path / "s3.usda")
    np.testing.assert_allclose(high.pl_T_cf[:, 2, 3] + high.payload_rest_height, 0.44, atol=1e-6)


def test_bad_input_is_one_line_and_non_zero(tmp_path, decplm_cli):
    run = decplm_cli
    result = run("author", "scene", "--payload", "box", "--robots", "0", "-o", str(tmp_path / "x.usda"))
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and "robot count must be between 1 and 10" in result.stderr
    result = run("author", "scene", "--payload", "piano", "--robots", "2", "-o", str(tmp_path / "x.usda"))
    assert result.returncode == 2 and "unknown payload 'piano'" in result.stderr
    (tmp_path / "empty.usda").write_text("#usda 1.0\n")
    result = run("author", "scene", "--payload", str(tmp_path / "empty.usda"), "--robots", "2", "-o", str(tmp_path / "x.usda"))
    assert result.returncode == 2 and "no default prim" in result.stderr
    assert not (tmp_path / "x.usda").exists()
    for verb in (["train", "plm"], ["train", "locomotion"], ["demo"], ["bench", "env"]):
        result = run(*verb, "--device", "gpu", "--out" if verb != ["bench", "env"] else "--json", str(tmp_path / "run"))
        assert result.returncode == 2 and "argument --device: expected cpu, cuda or cuda:N, got 'gpu'" in result.stderr
        result = run(*verb, "--device", "cuda:99", "--out" if verb != ["bench", "env"] else "--json", str(tmp_path / "run"))
        # (Warp itself may print a line first, on a machine without a CUDA driver)
        assert result.returncode == 2 and "Traceback" not in result.stderr
        assert result.stderr.strip().splitlines()[-1].startswith("decplm: error: device 'cuda:99' asked for, but Warp sees")
    assert not (tmp_path / "run").exists()  # refused before anything was written
    result = run("author", "scene", "--payload", "box", "--robots", "2", "-o", str(tmp_path / "scene.txt"))
    assert result.returncode == 2 and "argument -o/--output: expected a .usda, .usdc or .usd path" in result.stderr
    result = run("eval", "plm", "--policy", "reference", "--payload", "box", "--robots", "2", "--json",
                 str(tmp_path / "e.json"), "--replay", str(tmp_path / "replay.txt"))
    assert result.returncode == 2 and "argument --replay: expected a .usda, .usdc or .usd path" in result.stderr
    high_level = str(SHIPPED_POLICIES / "high_level.pt")
    result = run("eval", "locomotion", "--policy", high_level, "--json", str(tmp_path / "e.json"))
    assert result.returncode == 2 and "is a pinch-lift-move (high-level) checkpoint" in result.stderr
    assert "decplm eval plm" in result.stderr and not (tmp_path / "e.json").exists()
    result = run("eval", "plm", "--policy", "scripted", "--payload", "box", "--robots", "2", "--reference-hold-gain", "0",
                 "--json", str(tmp_path / "e.json"))
    assert result.returncode == 2 and "a trained policy is evaluated with the gains it was trained with" in result.stderr
    result = run("eval", "plm", "--policy", "reference", "--payload", "box", "--robots", "2", "--reference-feedforward", "-1",
                 "--json", str(tmp_path / "e.json"))
    assert result.returncode == 2 and "--reference-feedforward must be a finite number >= 0, got -1.0" in result.stderr
    result = run("eval", "plm", "--policy", "scripted", "--payload", "box", "--robots", "2", "--solver", '{"impratio": "x"}',
                 "--json", str(tmp_path / "e.json"))
    assert result.returncode == 2 and "--solver impratio must be" in result.stderr
    assert not (tmp_path / "e.json").exists()


def test_train_plm_bad_variant_is_one_line_and_non_zero(tmp_path, decplm_cli):
    run = decplm_cli
    # run without arguments it would start a full training run.
    result = run("train", "plm", "--variant", "const+,cf_sometimes", "--device", "cpu", "--out", str(tmp_path / "run"))
    assert result.returncode != 0 and result.stderr.strip().count("\n") == 0 and "variant" in result.stderr


def test_evaluation_takes_the_contact_frame_mode_and_low_level_policy_from_the_checkpoint(tmp_path):
    import torch

    from decplm.cli import _policy_training_context
    from decplm.train.checkpoint import FORMAT_VERSION

    low = tmp_path / "locomotion.pt"
    low.write_bytes(b"x")
    for cf_init, expected in ((True, "cf_init"), (False, "cf+")):
        path = tmp_path / f"plm_{expected}.pt"
        torch.save({"format_version": FORMAT_VERSION, "plm": {"variant": {"constellation": True, "cf_init": cf_init}, "low_level_policy": str(low)}}, path)
        assert _policy_training_context(str(path)) == (str(low), expected)
    assert _policy_training_context("scripted") == (None, "cf+")


def test_evaluation_takes_the_arm_references_a_run_trained_with(tmp_path):
    import torch

    from decplm.cli import _evaluation_context
    from decplm.train.checkpoint import FORMAT_VERSION

    path = tmp_path / "plm.pt"
    env = {"arm_lift_reference": 0.2, "arm_squeeze_reference": 0.03, "arm_squeeze_ramp": 0.5, "arm_reference_ik": True,
           "arm_reference_base_hold_gain": 0.0, "arm_reference_feedforward": 1.0, "arm_reference_tangential_hold_gain": 0.5,
           "arm_reference_grip_gain": 0.002, "arm_reference_grip_margin": 3.0, "arm_reference_grip_floor": 15.0}
    torch.save({"format_version": FORMAT_VERSION, "plm": {"variant": {"cf_init": True}, "env": env}}, path)
    assert _evaluation_context(str(path)) == {"low_level_policy": None, "contact_frame_mode": "cf_init", "contact_frame_hold": "base", **env}
    torch.save({"format_version": FORMAT_VERSION, "plm": {"variant": {}, "env": {}}}, path)
    defaults = {"arm_lift_reference": 0.0, "arm_squeeze_reference": 0.0, "arm_squeeze_ramp": 1.0, "arm_reference_ik": False,
                "arm_reference_base_hold_gain": 3.0, "arm_reference_feedforward": 0.0, "arm_reference_tangential_hold_gain": 0.0,
                "arm_reference_grip_gain": 0.0, "arm_reference_grip_margin": 2.5, "arm_reference_grip_floor": 20.0}
    assert {k: _evaluation_context(str(path))[k] for k in env} == defaults  # a run from before a field: its default
    assert _evaluation_context("scripted") == {"low_level_policy": None, "contact_frame_mode": "cf+", "contact_frame_hold": "base", **defaults}


def test_evaluation_takes_the_contact_frame_hold_a_run_trained_with(tmp_path):
    import torch

    from decplm.cli import _evaluation_context
    from decplm.sim.evaluation import EvaluationConfig
    from decplm.train.checkpoint import FORMAT_VERSION

    path = tmp_path / "plm.pt"
    torch.save({"format_version": FORMAT_VERSION,
                "plm": {"variant": {"cf_init": True}, "annealing": {"contact_frame_hold": "odometry"}}}, path)
    context = _evaluation_context(str(path))
    assert (context["contact_frame_mode"], context["contact_frame_hold"]) == ("cf_init", "odometry")
    assert EvaluationConfig(payload="box", robot_count=2, **context).contact_frame_hold == "odometry"
    with pytest.raises(DecplmError, match="contact-frame hold must be one of base, odometry, lift, got 'world'"):
        EvaluationConfig(payload="box", robot_count=2, contact_frame_hold="world")


def test_a_low_level_path_from_another_machine_resolves_to_this_checkout(tmp_path):
    import torch

    from decplm.cli import SHIPPED_POLICIES, _policy_training_context
    from decplm.train.checkpoint import FORMAT_VERSION

    path = tmp_path / "plm.pt"
    elsewhere = "/nonexistent/gpu-machine/checkout/assets/policies/locomotion.pt"
    torch.save({"format_version": FORMAT_VERSION, "plm": {"variant": {"cf_init": False}, "low_level_policy": elsewhere}}, path)
    assert _policy_training_context(str(path)) == (str(SHIPPED_POLICIES / "locomotion.pt"), "cf+")
    torch.save({"format_version": FORMAT_VERSION, "plm": {"variant": {}, "low_level_policy": "/nonexistent/run/low.pt"}}, path)
    assert _policy_training_context(str(path)) == (None, "cf+")
    (tmp_path / "low.pt").write_bytes(b"x")
    assert _policy_training_context(str(path)) == (str(tmp_path / "low.pt"), "cf+")


def _record_sweep_contexts(monkeypatch, tmp_path) -> tuple[list[dict], Path]:
    """Stand in for ``run_sweep``: record each swept policy's training context, run nothing; ``(contexts, out dir)``."""
    from decplm.sim import sweep

    seen = []

    def fake_run_sweep(config, out_dir, make_policy, commit="unknown", on_job=None, progress=None, training_context=None,
                       time_limit=None):
        seen.extend({**training_context(spec), "time_limit": time_limit, "batch_jobs": config.batch_jobs} for _, spec in config.policies)
        (out_dir / "sweep.csv").write_text("")
        return out_dir / "sweep.csv"

    monkeypatch.setattr(sweep, "run_sweep", fake_run_sweep)
    monkeypatch.setattr(sweep, "write_sweep_outputs", lambda csv_path, out_dir: [])
    out = tmp_path / "sweep"
    out.mkdir()
    return seen, out


def test_sweep_low_level_reaches_every_policy_and_a_missing_one_fails_first(tmp_path, monkeypatch, capsys):
    """``sweep --low-level`` gives every swept policy that low level (the IK reference needs one to walk); a missing
    file fails before any job runs, with a message naming it."""
    from decplm.cli import SHIPPED_POLICIES

    low = tmp_path / "low.pt"
    low.write_bytes((SHIPPED_POLICIES / "locomotion.pt").read_bytes())
    seen, out = _record_sweep_contexts(monkeypatch, tmp_path)
    argv = ["sweep", "--policy", "ref=reference", "--policy", "s=scripted", "--parts", "team", "--robots", "2", "--out", str(out)]
    assert main([*argv, "--low-level", str(low)]) == 0
    assert [context["low_level_policy"] for context in seen] == [str(low), str(low)]
    assert seen[0]["arm_reference_ik"] and not seen[1]["arm_reference_ik"]  # the rest of the context is the policy's own
    seen.clear()
    assert main(argv) == 0  # without it: the reference walks on the shipped low level, the scripted bases stand
    assert [context["low_level_policy"] for context in seen] == [str(SHIPPED_POLICIES / "locomotion.pt"), None]
    assert seen[0]["time_limit"] is None and seen[0]["batch_jobs"]
    seen.clear()
    assert main([*argv, "--time-limit", "300", "--separate-jobs"]) == 0  # the limit counts from the command's start
    assert seen[0]["time_limit"].seconds == 300.0 and 0.0 < seen[0]["time_limit"].remaining() <= 300.0
    assert not seen[0]["batch_jobs"]
    seen.clear()
    assert main([*argv, "--low-level", str(tmp_path / "missing.pt")]) != 0
    assert not seen and "missing.pt does not exist" in capsys.readouterr().err
    (tmp_path / "junk.pt").write_bytes(b"x")
    assert main([*argv, "--low-level", str(tmp_path / "junk.pt")]) != 0  # read before any job runs, too
    assert not seen and "junk.pt" in capsys.readouterr().err


def test_sweep_reference_gains_reach_the_reference_alone_and_need_one(tmp_path, monkeypatch, capsys):
    """``sweep --reference-hold-gain/--reference-feedforward`` set the swept reference's gains and no other policy's;
    a sweep without the reference, or a negative gain, fails before any job runs."""
    seen, out = _record_sweep_contexts(monkeypatch, tmp_path)
    argv = ["sweep", "--parts", "team", "--robots", "2", "--out", str(out)]
    assert main([*argv, "--policy", "ref=reference", "--policy", "s=scripted", "--reference-hold-gain", "0",
                 "--reference-feedforward", "1", "--reference-tangential-hold-gain", "2"]) == 0
    gains = ("arm_reference_base_hold_gain", "arm_reference_feedforward", "arm_reference_tangential_hold_gain")
    assert tuple(seen[0][name] for name in gains) == (0.0, 1.0, 2.0)
    assert tuple(seen[1][name] for name in gains) == (3.0, 0.0, 0.0)  # as shipped
    seen.clear()
    assert main([*argv, "--policy", "s=scripted", "--reference-feedforward", "1"]) != 0
    assert not seen and "no swept policy is the reference" in capsys.readouterr().err
    assert main([*argv, "--policy", "ref=reference", "--reference-hold-gain", "-1"]) != 0
    assert not seen and "--reference-hold-gain must be a finite number >= 0, got -1.0" in capsys.readouterr().err


def test_sweep_contact_height_reaches_the_config_and_one_out_of_reach_fails_first(tmp_path, monkeypatch, capsys):
    from decplm.sim import sweep

    heights = []

    def fake_run_sweep(config, out_dir, make_policy, commit="unknown", on_job=None, progress=None, training_context=None,
                       time_limit=None):
        heights.append(config.contact_height)
        out_dir.mkdir(exist_ok=True)
        (out_dir / "sweep.csv").write_text("")
        return out_dir / "sweep.csv"

    monkeypatch.setattr(sweep, "run_sweep", fake_run_sweep)
    monkeypatch.setattr(sweep, "write_sweep_outputs", lambda csv_path, out_dir: [])
    argv = ["sweep", "--policy", "s=scripted", "--robots", "2", "--contact-height", "0.44", "--out", str(tmp_path / "sweep")]
    assert main([*argv, "--parts", "team,mass"]) == 0
    assert heights == [0.44]
    assert main([*argv, "--parts", "team,ood"]) != 0  # the log's sides reach 0.35 m
    assert heights == [0.44] and "the log with 2 robots cannot be set up" in capsys.readouterr().err


def test_eval_plm_arm_reference_overrides_the_trained_settings_and_bad_ones_fail(tmp_path, monkeypatch, capsys):
    """``eval plm --arm-reference`` runs a trained team with reference settings other than its own (an A/B); a field
    that is no arm-reference setting, or a value of the wrong type, fails with a message naming it."""
    from decplm import cli

    seen = []

    def fake_run(config, policy, replay=False):
        seen.append(config)
        raise SystemExit(0)  # nothing to simulate: the config is what this test reads

    monkeypatch.setattr(cli, "_run_plm_evaluation", fake_run)
    argv = ["eval", "plm", "--policy", str(SHIPPED_POLICIES / "high_level.pt"), "--payload", "box", "--robots", "2", "--episodes", "1",
            "--json", str(tmp_path / "e.json")]
    with pytest.raises(SystemExit):
        main([*argv, "--arm-reference", '{"arm_squeeze_reference": 0.03, "arm_reference_grip_gain": 0.005}'])
    assert seen[0].arm_squeeze_reference == 0.03 and seen[0].arm_reference_grip_gain == 0.005
    assert seen[0].arm_reference_ik  # the rest as the team trained
    for text, message in (('{"impratio": 1}', "--arm-reference takes an object of arm-reference fields"),
                          ('{"arm_squeeze_reference": "deep"}', "--arm-reference arm_squeeze_reference must be a number, got 'deep'"),
                          ('{"arm_reference_ik": 1}', "--arm-reference arm_reference_ik must be true or false, got 1"),
                          ("{squeeze", "--arm-reference is not JSON")):
        assert main([*argv, "--arm-reference", text]) != 0
        assert message in capsys.readouterr().err
    assert len(seen) == 1


def test_sweep_arm_reference_reaches_every_policy_and_one_a_policy_cannot_run_fails_first(tmp_path, monkeypatch, capsys):
    """``sweep --arm-reference`` runs every swept policy on those reference settings over its own; one a policy cannot
    run with (the grip loop without the IK reference: the scripted controller) fails before any job runs."""
    seen, out = _record_sweep_contexts(monkeypatch, tmp_path)
    argv = ["sweep", "--parts", "team", "--robots", "2", "--out", str(out), "--policy", f"shipped={SHIPPED_POLICIES / 'high_level.pt'}"]
    assert main([*argv, "--policy", "ref=reference", "--arm-reference", '{"arm_squeeze_reference": 0.03}']) == 0
    assert [context["arm_squeeze_reference"] for context in seen] == [0.03, 0.03]
    assert all(context["arm_reference_ik"] for context in seen)  # the rest of each context is the policy's own
    seen.clear()
    assert main([*argv, "--policy", "s=scripted", "--arm-reference", '{"arm_reference_grip_gain": 0.005}']) != 0
    assert not seen
    assert "s cannot run on that arm reference: arm_reference_grip_gain needs the IK arm reference" in capsys.readouterr().err
