"""Sweeps: jobs run once (a second run skips what the CSV holds); the page, its figures and the summary come from the
CSV through :mod:`decplm.sim.report`, the same set after a run and after ``--plot-only``."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from decplm.errors import DecplmError
from decplm.sim.sweep import (
    COLUMNS,
    SweepConfig,
    job_batches,
    pending_jobs,
    read_rows,
    run_sweep,
    solver_label,
    sweep_jobs,
    write_sweep_outputs,
)
from tests.helpers import StillPolicy


def test_jobs_cover_team_mass_and_ood_parts_per_policy():
    config = SweepConfig(policies=(("a", "x"), ("b", "y")), team_sizes=(2, 5), masses=(2.0, 15.0), ood_payloads=("log", "couch"))
    jobs = sweep_jobs(config)
    assert len(jobs) == 2 * (2 + 2 + 2)
    assert {(j["payload"], j["robots"]) for j in jobs if j["part"] == "ood"} == {("log", 2), ("couch", 5)}
    assert {j["mass"] for j in jobs if j["part"] == "mass"} == {2.0, 15.0}
    with pytest.raises(Exception, match="unknown sweep part 'teams'"):
        SweepConfig(parts=("teams",))


def test_the_friction_hold_force_is_the_weight_over_mu_and_the_pads():
    from decplm.usd.contacts import friction_hold_force

    assert friction_hold_force(5.0, 2, 0.8) == pytest.approx(30.65625)  # 5 kg · 9.81 m/s² / (0.8 · 2 pads)
    assert friction_hold_force(15.0, 10, 0.6) == pytest.approx(24.525)  # 147.15 N / 6


def test_the_mass_part_runs_every_mass_at_each_of_its_team_sizes():
    config = SweepConfig(policies=(("a", "x"),), parts=("mass",), masses=(2.0, 15.0, 20.0), mass_team_sizes=(2, 3, 10))
    assert [(j["part"], j["payload"], j["robots"], j["mass"]) for j in sweep_jobs(config)] == [
        ("mass", "box", n, m) for n in (2, 3, 10) for m in (2.0, 15.0, 20.0)]
    assert [(j["robots"], j["mass"]) for j in sweep_jobs(SweepConfig(parts=("mass",), masses=(5.0,)))] == [(2, 5.0)]  # default


@pytest.mark.parametrize(("argv", "message"), [
    (["--mass-robots", "1"], "decplm: error: team sizes of the mass part must be between 2 and 10 robots, got 1"),
    (["--mass-robots", "2,11"], "decplm: error: team sizes of the mass part must be between 2 and 10 robots, got 11"),
    (["--robots", "1,2"], "decplm: error: team sizes of the team part must be between 2 and 10 robots, got 1"),
    (["--mass-robots", "2,x"], "argument --mass-robots: expected a comma-separated list of integers, got '2,x'"),
])
def test_bad_team_sizes_are_a_one_line_error_before_anything_runs(tmp_path, capsys, argv, message):
    from decplm.cli import main

    out = tmp_path / "sweep"
    try:
        code = main(["sweep", "--parts", "team,mass", *argv, "--out", str(out)])
    except SystemExit as exit:  # argparse's refusal: its usage line, then the error
        code = exit.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith(message) and "Traceback" not in "".join(err)
    assert not out.exists()


def test_a_team_sizes_team_mass_and_lose_jobs_run_together_and_ood_jobs_alone(tmp_path, monkeypatch):
    config = SweepConfig(policies=(("a", "x"), ("b", "y")), parts=("team", "mass", "ood", "lose"), team_sizes=(2, 3),
                         masses=(5.0, 20.0), mass_team_sizes=(3, 4), ood_payloads=("log",), lose_team_sizes=(3,))
    batches = [[(j["part"], j["robots"], j["mass"]) for j in batch] for batch in job_batches(sweep_jobs(config))]
    per_policy = [[("team", 2, None)], [("team", 3, None), ("mass", 3, 5.0), ("mass", 3, 20.0), ("lose", 3, None)],
                  [("mass", 4, 5.0), ("mass", 4, 20.0)], [("ood", 2, None)]]
    assert batches == per_policy + per_policy
    assert [j["policy"] for batch in job_batches(sweep_jobs(config)) for j in batch] == ["a"] * 8 + ["b"] * 8

    from decplm.sim import sweep

    calls = []
    real = sweep.evaluate_plm_together
    monkeypatch.setattr(sweep, "evaluate_plm_together", lambda config, blocks, *a, **k: calls.append(blocks) or real(config, blocks, *a, **k))
    small = SweepConfig(policies=(("still", "still"),), parts=("team", "mass", "lose"), team_sizes=(2,), masses=(5.0, 9.0),
                        lose_team_sizes=(2,), lose_time=0.05, episodes=1, world_count=1, device="cpu", episode_length=0.1)
    progress = []
    rows = read_rows(run_sweep(small, tmp_path / "together", lambda name, spec: StillPolicy(),
                               on_job=lambda batch, done, total: progress.append((len(batch), done, total))))
    assert progress == [(4, 0, 4)]  # one batch of the four, nothing done before it
    assert [[(b.mass, b.robot_loss_time) for b in blocks] for blocks in calls] == [[(None, None), (5.0, None), (9.0, None), (None, 0.05)]]
    assert [(r["part"], r["mass"], r["robot_loss_time"]) for r in rows] == [
        ("team", 2.0, None), ("mass", 5.0, None), ("mass", 9.0, None), ("lose", 2.0, 0.05)]
    progress.clear()
    rows = read_rows(run_sweep(dataclasses.replace(small, batch_jobs=False), tmp_path / "apart", lambda name, spec: StillPolicy(),
                               on_job=lambda batch, done, total: progress.append((len(batch), done, total))))
    assert progress == [(1, 0, 4), (1, 1, 4), (1, 2, 4), (1, 3, 4)]
    assert len(calls) == 1 and [(r["part"], r["mass"], r["robot_loss_time"]) for r in rows] == [
        ("team", 2.0, None), ("mass", 5.0, None), ("mass", 9.0, None), ("lose", 2.0, 0.05)]


def test_a_time_limit_starts_only_the_batches_that_fit_and_the_same_call_goes_on(tmp_path, monkeypatch, capsys):
    """A fake clock: each evaluation takes 10 s a configuration-robot; a batch starts only where 1.5 times the last
    batch's cost per configuration-robot, times its own, plus the slack fits in what is left."""
    from types import SimpleNamespace

    import numpy as np

    from decplm import time_limit
    from decplm.sim import sweep
    from decplm.sim.evaluation import EvaluationResult

    now = [0.0]
    monkeypatch.setattr(time_limit, "clock", lambda: now[0])
    monkeypatch.setattr(sweep.time, "perf_counter", lambda: now[0])

    def fake(config, *args, blocks=None, **kwargs):
        count = 1 if blocks is None else len(blocks)
        now[0] += 10.0 * count * config.robot_count
        summary = {"mass": 2.0, "episodes": config.episodes, "lin_vel_error": 0.1, "ang_vel_error": 0.1, "height_error": 0.01,
                   "drop_rate": 0.0, "fall_rate": 0.0, "normal_force_per_robot": [10.0] * config.robot_count, "unstable_episodes": 0, "device": "cpu",
                   "never_lifted_episodes": 0, "fallen_episodes": 0, "robot_contact_episodes": 0}
        env = SimpleNamespace(scene=SimpleNamespace(pad_shape=np.zeros((1, config.robot_count), dtype=np.int32)))
        masses = [config.mass or 2.0] if blocks is None else [b.mass or 2.0 for b in blocks]
        return [EvaluationResult(summary={**summary, "mass": m}, traces=None, env=env) for m in masses]

    monkeypatch.setattr(sweep, "evaluate_plm", lambda config, policy, **k: fake(config)[0])
    monkeypatch.setattr(sweep, "evaluate_plm_together", lambda config, blocks, policy, **k: fake(config, blocks=blocks))
    monkeypatch.setattr(sweep, "pad_payload_friction", lambda env: (0.8, 0.6, 1.0))
    config = SweepConfig(policies=(("a", "x"),), parts=("team", "mass"), team_sizes=(2, 3, 4), masses=(5.0,), mass_team_sizes=(2,))
    # 2 robots x 2 configurations: 40 s; then 3 robots: 30 s, expected 1.5 x 10 x 3 + 5 = 50 s; then 4 robots: 40 s
    run_sweep(config, tmp_path, lambda name, spec: None, time_limit=time_limit.TimeLimit(100.0, start=0.0))
    assert [(r["robots"], r["mass"]) for r in read_rows(tmp_path / "sweep.csv")] == [(2, 2.0), (2, 5.0), (3, 2.0)]
    # On stderr, beside the progress bar: the CLI silences stdout's descriptor while jobs run. 30 s left < 65 s.
    assert "stopped before the time limit with 1 of 4 jobs to run" in capsys.readouterr().err
    run_sweep(config, tmp_path, lambda name, spec: None, time_limit=time_limit.TimeLimit(100.0, start=now[0]))
    assert [(r["robots"], r["mass"]) for r in read_rows(tmp_path / "sweep.csv")][3:] == [(4, 2.0)]
    with pytest.raises(ValueError, match="positive number of seconds"):
        time_limit.TimeLimit(0.0)
    # A call's first batch has no estimate: its first configuration runs alone (10 robots: 100 s), and the other four
    # (1.5 x 10 x 4 x 10 + 5 = 605 s) do not start with 200 s left, where all five together would have taken 500 s.
    heavy = SweepConfig(policies=(("a", "x"),), parts=("mass",), masses=(2.0, 5.0, 10.0, 15.0, 20.0), mass_team_sizes=(10,))
    start = now[0]
    run_sweep(heavy, tmp_path / "heavy", lambda name, spec: None, time_limit=time_limit.TimeLimit(300.0, start=start))
    assert [(r["robots"], r["mass"]) for r in read_rows(tmp_path / "heavy" / "sweep.csv")] == [(10, 2.0)]
    assert now[0] - start == 100.0


def test_the_command_line_runs_a_batch_and_its_progress_bar_counts_its_jobs(tmp_path, monkeypatch, capsys):
    from decplm.cli import main

    monkeypatch.setenv("DECPLM_EVAL_EPISODE_LENGTH", "0.2")
    out = tmp_path / "sweep"
    argv = ["sweep", "--policy", "s=scripted", "--parts", "team,mass,lose", "--robots", "2", "--masses", "5",
            "--lose-robots", "2", "--lose-robot", "0.1", "--episodes", "1", "--worlds", "1", "--device", "cpu", "--out", str(out)]
    assert main(argv) == 0
    rows = read_rows(out / "sweep.csv")
    assert [(r["part"], r["mass"], r["robot_loss_time"]) for r in rows] == [("team", 2.0, None), ("mass", 5.0, None), ("lose", 2.0, 0.1)]
    err = capsys.readouterr().err
    assert "(+2 together)" in err and "3/3" in err  # one batch of three: the bar ends with all three jobs done


def test_sweep_appends_rows_and_resumes(tmp_path):
    made = []

    def make_policy(name, spec):
        made.append(name)
        return StillPolicy()

    config = SweepConfig(policies=(("still", "still"),), parts=("team", "mass"), team_sizes=(2,), masses=(5.0,),
                         episodes=1, world_count=1, device="cpu", episode_length=0.3)
    csv_path = run_sweep(config, tmp_path, make_policy, commit="abc")
    rows = read_rows(csv_path)
    assert [(r["part"], r["robots"], r["mass"]) for r in rows] == [("team", 2, 2.0), ("mass", 2, 5.0)]
    assert all(r["commit"] == "abc" and r["episodes"] == 1 and len(r["normal_force_per_robot"]) == 2 for r in rows)
    assert {r["low_level"] for r in rows} == {"held stance"}  # no low-level policy: the stand-in's legs hold
    assert rows[0]["wall_s"] == rows[1]["wall_s"]  # one environment ran both: its wall time shared out
    assert {r["arm_reference"] for r in rows} == {"none"}  # neither the IK reference nor static poses
    assert all(r["fallen_episodes"] == 0 and r["robot_contact_episodes"] == 0 for r in rows)  # the box rests
    # friction alone: m g / (μ · 2 pads) at the evaluation's pad friction U(0.6, 1.0): its middle, highest and lowest μ
    for row, mass in zip(rows, (2.0, 5.0)):
        expected = (mass * 9.81 / (0.8 * 2), mass * 9.81 / (1.0 * 2), mass * 9.81 / (0.6 * 2))
        assert [row[k] for k in ("friction_hold_force", "friction_hold_force_min", "friction_hold_force_max")] == \
            pytest.approx(expected, abs=1e-4)
    assert pending_jobs(config, csv_path) == []
    run_sweep(config, tmp_path, make_policy)
    assert len(read_rows(csv_path)) == 2 and made == ["still"]  # nothing ran the second time
    # each row names its solver settings in absolute values; the same policy on other settings is refused
    assert {r["solver"] for r in rows} == {solver_label(None)} and '"impratio":10.0' in rows[0]["solver"]
    assert '"algorithm"' not in solver_label(None) and solver_label({"algorithm": "cg"}).endswith(',"algorithm":"cg"}')
    stiff = dataclasses.replace(config, team_sizes=(3,), solver={"impratio": 100.0})
    with pytest.raises(DecplmError, match=r"'still' rows evaluated with the solver settings \{.*\"impratio\":10\.0.*\}, and this "
                                          r"sweep runs it with \{.*\"impratio\":100\.0.*the --solver those rows used"):
        pending_jobs(stiff, csv_path)
    assert [job["robots"] for job in pending_jobs(dataclasses.replace(config, team_sizes=(3,), solver={"impratio": 10.0}), csv_path)] == [3]


def test_an_evaluation_json_joins_the_sweep_as_the_row_the_sweep_would_write(tmp_path):
    """``--add-eval team=box2.json``: a configuration evaluated on its own (``decplm eval plm``) becomes the row the sweep
    writes for it (all but the wall time, which a JSON does not have), the sweep then skips it, and a JSON that does not
    fit the sweep is refused with what differs."""
    import json

    from decplm.sim.evaluation import EvaluationConfig, evaluate_plm, report
    from decplm.sim.sweep import add_evaluations

    config = SweepConfig(policies=(("still", "still"),), parts=("team",), team_sizes=(2,), episodes=1, world_count=1,
                         device="cpu", episode_length=0.3)
    swept = read_rows(run_sweep(config, tmp_path / "swept", lambda name, spec: StillPolicy(), commit="abc"))
    result = evaluate_plm(EvaluationConfig(payload="box", robot_count=2, episodes=1, world_count=1, device="cpu",
                                           episode_length=0.3), StillPolicy())
    evaluation = tmp_path / "box2.json"
    evaluation.write_text(json.dumps(report(result, "abc")))
    csv_path = tmp_path / "added" / "sweep.csv"
    csv_path.parent.mkdir()
    added = add_evaluations(config, csv_path, [("team", evaluation)])
    assert len(added) == 1
    [row] = read_rows(csv_path)
    assert math.isnan(row["wall_s"]) and row["commit"] == "abc"
    for column in COLUMNS:
        if column != "wall_s":
            assert row[column] == pytest.approx(swept[0][column], nan_ok=True) if isinstance(row[column], (float, list)) else row[column] == swept[0][column], column
    assert pending_jobs(config, csv_path) == []

    def refused(part, match, **change):
        path = tmp_path / f"{part}_{len(change)}.json"
        path.write_text(json.dumps({**json.loads(evaluation.read_text()), **change}))
        with pytest.raises(DecplmError, match=match):
            add_evaluations(config, tmp_path / "other.csv", [(part, path)])

    with pytest.raises(DecplmError, match="has this row already"):
        add_evaluations(config, csv_path, [("team", evaluation)])
    refused("team", "1 episodes at seed 3, and this sweep runs 1 at seed 0", seed=3)
    refused("ood", "a ood row on the box", )
    refused("team", "evaluated 'mover', which is none of this sweep's policies", policy="mover")
    refused("lose", "a lose row needs a robot lost")
    refused("team", r"low_level 'locomotion.pt@0123456789ab', and this sweep expects 'held stance'",
            low_level={"source": "locomotion.pt", "sha256": "0123456789abcdef"})
    refused("teams", "unknown sweep part 'teams'")
    with pytest.raises(DecplmError, match="cannot read it as a decplm eval plm JSON"):
        add_evaluations(config, csv_path, [("team", tmp_path / "missing.json")])
    assert len(read_rows(csv_path)) == 1  # nothing written by a refused call


def test_sweep_upgrades_an_old_csv_and_refuses_to_mix_low_levels(tmp_path):
    import csv

    from decplm.errors import DecplmError
    from decplm.sim.sweep import COLUMNS, COUNTS

    config = SweepConfig(policies=(("still", "still"),), parts=("team", "mass"), team_sizes=(2,), masses=(5.0,),
                         episodes=1, world_count=1, device="cpu", episode_length=0.1)
    old = dict(part="team", policy="still", payload="box", robots=2, mass=2.0, episodes=1, seed=0, lin_vel_error=0.1,
               ang_vel_error=0.2, height_error=0.01, drop_rate=0.0, fall_rate=0.0, normal_force_mean=1.0,
               normal_force_per_robot="1;1", unstable_episodes=0, device="cpu", wall_s=1.0, commit="old")
    csv_path = tmp_path / "sweep.csv"
    with open(csv_path, "w", newline="") as file:  # a CSV from before the low_level column
        writer = csv.DictWriter(file, fieldnames=[c for c in COLUMNS if c not in ("low_level", *COUNTS)])
        writer.writeheader()
        writer.writerow(old)
    run_sweep(config, tmp_path, lambda name, spec: StillPolicy())
    with open(csv_path, newline="") as file:
        assert csv.DictReader(file).fieldnames == list(COLUMNS)
    rows = read_rows(csv_path)
    assert [(r["part"], r["commit"], r["low_level"]) for r in rows] == [("team", "old", ""), ("mass", "unknown", "held stance")]
    assert rows[0]["fallen_episodes"] is None and rows[1]["fallen_episodes"] == 0  # unknown in the old row

    with open(csv_path, "a", newline="") as file:  # a row of the same policy from another low level
        csv.DictWriter(file, fieldnames=COLUMNS).writerow({**old, "robots": 3, "low_level": "locomotion.pt@0123456789ab"})
    with pytest.raises(DecplmError, match="'still' rows evaluated on the low level locomotion.pt@0123456789ab"):
        run_sweep(SweepConfig(policies=(("still", "still"),), parts=("team",), team_sizes=(4,), episodes=1, world_count=1,
                              device="cpu", episode_length=0.1), tmp_path, lambda name, spec: StillPolicy())
    assert len(read_rows(csv_path)) == 3  # nothing ran


def test_sweep_evaluates_each_policy_as_it_was_trained(tmp_path, monkeypatch):
    """``training_context`` (the CLI passes the checkpoint's low level, contact-frame mode and lift reference)
    reaches every job's evaluation config."""
    from decplm.sim import sweep

    seen = []
    real = sweep.evaluate_plm

    def recording(evaluation, policy, **kwargs):
        seen.append(evaluation)
        return real(evaluation, policy, **kwargs)

    monkeypatch.setattr(sweep, "evaluate_plm", recording)
    config = SweepConfig(policies=(("still", "still.pt"),), parts=("team",), team_sizes=(2,), episodes=1, world_count=1,
                         device="cpu", episode_length=0.1)
    specs = []

    def context(spec):
        specs.append(spec)
        return {"contact_frame_mode": "cf_init", "arm_lift_reference": 0.2}

    run_sweep(config, tmp_path, lambda name, spec: StillPolicy(), training_context=context)
    (evaluation,) = seen
    assert specs == ["still.pt"] * 3  # once each for the low level and the arm reference it runs on, once for its one job
    assert evaluation.contact_frame_mode == "cf_init" and evaluation.arm_lift_reference == 0.2


def test_sweep_records_the_arm_reference_and_refuses_a_policys_rows_with_other_gains(tmp_path):
    """Each row names the arm reference and gains it ran with, from the evaluated env's config; a sweep of the same
    policy with other gains into that CSV is refused before anything runs, naming both."""
    from decplm.errors import DecplmError
    from decplm.sim.sweep import arm_reference_label, expected_arm_references

    carry = {"arm_reference_ik": True, "arm_squeeze_reference": 0.06, "arm_reference_base_hold_gain": 0.0, "arm_reference_feedforward": 1.0}
    config = SweepConfig(policies=(("ref", "reference"),), parts=("team",), team_sizes=(2,), episodes=1, world_count=1,
                         device="cpu", episode_length=0.1)
    made = []

    def make_policy(name, spec):
        made.append(name)
        return StillPolicy()

    csv_path = run_sweep(config, tmp_path, make_policy, training_context=lambda spec: carry)
    (row,) = read_rows(csv_path)
    assert row["arm_reference"] == "ik: squeeze 0.06 m, hold 0/s, feed-forward 1"
    assert expected_arm_references(config, lambda spec: carry) == {"ref": row["arm_reference"]}
    shipped = {**carry, "arm_reference_base_hold_gain": 3.0, "arm_reference_feedforward": 0.0}
    more = SweepConfig(policies=config.policies, parts=("team",), team_sizes=(3,), episodes=1, world_count=1, device="cpu",
                       episode_length=0.1)
    with pytest.raises(DecplmError, match=r"'ref' rows evaluated with the arm reference 'ik: squeeze 0.06 m, hold 0/s, "
                                          r"feed-forward 1', and this sweep runs it with 'ik: squeeze 0.06 m, hold 3/s, feed-forward 0'"):
        run_sweep(more, tmp_path, make_policy, training_context=lambda spec: shipped)
    assert made == ["ref"] and len(read_rows(csv_path)) == 1  # nothing ran
    assert pending_jobs(more, csv_path, arm_references={"ref": row["arm_reference"]}) != []  # the same gains pass
    assert arm_reference_label({"arm_reference_ik": False, "arm_squeeze_reference": 0.02, "arm_lift_reference": 0.1}) == \
        "static: squeeze 0.02 m, lift 0.1 m"
    assert arm_reference_label({**carry, "arm_reference_tangential_hold_gain": 2.0}) == \
        "ik: squeeze 0.06 m, hold 0/s, feed-forward 1, along the face 2/s"
    assert arm_reference_label(None) == ""


def test_sweep_at_a_contact_height_records_it_and_keeps_one_height_a_csv(tmp_path, monkeypatch):
    """``--contact-height`` puts every job's pads there, the CSV records it, and rows at another height (or the
    default) are refused; a height one payload cannot take fails before anything runs, naming that payload."""
    from decplm.errors import DecplmError
    from decplm.sim import sweep
    from decplm.sim.sweep import check_contact_height

    placed = []
    real = sweep.evaluate_plm

    def recording(evaluation, policy, **kwargs):
        result = real(evaluation, policy, **kwargs)
        placed.append(result.summary["contact_heights"])
        return result

    monkeypatch.setattr(sweep, "evaluate_plm", recording)
    config = SweepConfig(policies=(("still", "still"),), parts=("team",), team_sizes=(2,), episodes=1, world_count=1,
                         device="cpu", episode_length=0.1, contact_height=0.44)
    check_contact_height(config)
    csv_path = run_sweep(config, tmp_path, lambda name, spec: StillPolicy())
    assert placed == [[0.44, 0.44]]
    (row,) = read_rows(csv_path)
    assert row["contact_height"] == 0.44
    assert pending_jobs(config, csv_path) == []
    with pytest.raises(DecplmError, match="rows at contact height 0.44 m, and this sweep runs at the default contact heights"):
        pending_jobs(SweepConfig(policies=config.policies, parts=("team",), team_sizes=(3,)), csv_path)
    with pytest.raises(DecplmError, match="contact height 0.4 m: give the sweep another --out"):
        run_sweep(SweepConfig(policies=config.policies, parts=("team",), team_sizes=(2,), episodes=1, world_count=1,
                              device="cpu", episode_length=0.1, contact_height=0.4), tmp_path, lambda name, spec: StillPolicy())
    assert len(read_rows(csv_path)) == 1 and len(placed) == 1  # nothing ran
    with pytest.raises(DecplmError, match=r"contact height 0.6 m: the box with 2 robots cannot be set up: contact height 0.600 m is out of reach"):
        check_contact_height(SweepConfig(parts=("team",), team_sizes=(2,), contact_height=0.6))
    with pytest.raises(DecplmError, match="contact height must be a finite height"):
        SweepConfig(contact_height=float("nan"))


def write_synthetic_csv(path) -> None:
    """A sweep CSV of every part for two policies, without running anything."""
    import csv

    rows = []
    for policy, scale in (("const+,cf+", 1.0), ("const+,cf_init", 2.0)):
        for n in range(2, 11):
            rows.append(dict(part="team", policy=policy, payload="box", robots=n, mass=2.0, lin_vel_error=scale * 0.2 / n,
                             drop_rate=scale * 10 / n, normal_force_mean=40.0 / n, normal_force_per_robot=";".join([f"{40.0 / n:g}"] * n)))
        for mass in (2.0, 10.0, 20.0):
            rows.append(dict(part="mass", policy=policy, payload="box", robots=2, mass=mass, lin_vel_error=0.1,
                             drop_rate=scale * mass, normal_force_mean=10 * mass, normal_force_per_robot=f"{10 * mass:g};{10 * mass:g}"))
    rows.append(dict(part="ood", policy="const+,cf+", payload="log", robots=2, mass=2.0, lin_vel_error=0.111, drop_rate=1.25,
                     fall_rate=math.nan, normal_force_mean=20.0, normal_force_per_robot="20;20"))
    defaults = dict(episodes=500, seed=0, ang_vel_error=0.3, height_error=0.02, fall_rate=1.0, unstable_episodes=0, device="cpu",
                    wall_s=1.0, commit="abc", contact_height="")
    with open(path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=COLUMNS, restval="")
        writer.writeheader()
        writer.writerows({**defaults, **row} for row in rows)


def test_a_sweep_and_its_plot_only_write_the_reports_page_figures_and_the_summary(tmp_path, monkeypatch, capsys):
    """``decplm sweep`` draws its outputs with :mod:`decplm.sim.report` (the page, the paper's figures, the pad forces)
    and adds the summary; ``--plot-only`` redraws the same set from the CSV."""
    import json

    from decplm.cli import main
    from decplm.sim import sweep

    expected = {"report.md", "team_size.png", "mass.png", "pad_force.png", "sweep_summary.json"}

    def fake_run_sweep(config, out_dir, make_policy, commit="unknown", on_job=None, progress=None, training_context=None,
                       time_limit=None):
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        write_synthetic_csv(out_dir / "sweep.csv")
        return out_dir / "sweep.csv"

    monkeypatch.setattr(sweep, "run_sweep", fake_run_sweep)
    out = tmp_path / "sweep"
    assert main(["sweep", "--policy", "s=scripted", "--parts", "team", "--robots", "2", "--out", str(out)]) == 0
    written = {line.removeprefix("wrote ") for line in capsys.readouterr().out.splitlines() if line.startswith("wrote ")}
    assert {Path(p).name for p in written} == expected == {p.name for p in out.iterdir()} - {"sweep.csv", "scenes"}
    page = (out / "report.md").read_text()
    assert "ours: const+,cf+ (500 episodes) | 0.111 | 0.300 | 0.020 | 1.2 | — |" in page  # the paper's table, ours in it
    assert "![pad forces](pad_force.png)" in page and "![masses](mass.png)" in page
    summary = json.loads((out / "sweep_summary.json").read_text())
    assert len(summary) == 2 * (9 + 3) + 1 and summary[0]["normal_force_per_robot"] == [20.0, 20.0]

    for path in out.iterdir():
        if path.name != "sweep.csv":
            path.unlink()
    assert main(["sweep", "--plot-only", "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} - {"sweep.csv"} == expected
    assert sorted(p.name for p in write_sweep_outputs(out / "sweep.csv", tmp_path / "again")) == sorted(expected)
    assert (tmp_path / "again" / "report.md").read_text().replace(str(out / "sweep.csv"), "") == page.replace(str(out / "sweep.csv"), "")
