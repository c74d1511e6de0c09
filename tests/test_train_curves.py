"""Learning curves: a toy run's TensorBoard scalars come back as a PNG and a CSV with one row per iteration."""

from __future__ import annotations

import csv

import pytest

from decplm.cli import main
from decplm.train.curves import plot_curves, read_scalars, window_table
from decplm.train.models import ModelConfig
from decplm.train.ppo import PPOConfig
from decplm.train.runner import RunnerConfig, train
from decplm.train.toy import TargetReachingEnv

ITERATIONS, WORLDS, STEPS = 4, 8, 6


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("run")
    config = RunnerConfig(steps_per_env=STEPS, max_iterations=ITERATIONS, save_interval=2, seed=3, progress_bar=False,
                          ppo=PPOConfig(minibatch_count=1, epoch_count=1),
                          model=ModelConfig(actor_hidden_sizes=(8,), critic_hidden_sizes=(8,)))
    train(TargetReachingEnv(WORLDS, agent_count=1, episode_length=4, seed=1), config, run_dir)
    return run_dir


def test_curves_hold_every_iteration(run_dir, tmp_path):
    scalars = read_scalars(run_dir)
    steps = [step for step, _ in scalars["perf/steps_per_second"]]
    assert steps == [WORLDS * STEPS * (i + 1) for i in range(ITERATIONS)]

    png, table = plot_curves(run_dir, tmp_path / "curve.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.reader(table.open()))
    assert rows[0][:2] == ["step", "charts/episode_return"]
    assert [int(row[0]) for row in rows[1:]] == steps
    # The CSV holds the logged numbers themselves.
    speed_column = rows[0].index("perf/steps_per_second")
    assert [float(row[speed_column]) for row in rows[1:]] == pytest.approx([v for _, v in scalars["perf/steps_per_second"]])


def test_cli_names_what_is_missing(run_dir, tmp_path, capsys):
    assert main(["plot", "curves", str(run_dir), "--png", str(tmp_path / "a.png"), "--tags", "charts/nope"]) == 2
    assert "charts/nope" in capsys.readouterr().err
    assert main(["plot", "curves", str(tmp_path), "--png", str(tmp_path / "b.png")]) == 2
    assert "no TensorBoard event files" in capsys.readouterr().err
    assert main(["plot", "curves", str(run_dir), "--png", str(tmp_path / "c.png"), "--tags", "losses/value_loss"]) == 0
    assert (tmp_path / "c.csv").exists()


def test_window_table_holds_the_means_of_each_window(run_dir, tmp_path, capsys):
    scalars = read_scalars(run_dir)
    speeds = [value for _, value in scalars["perf/steps_per_second"]]
    # A tag logged at only some iterations is averaged over those.
    sparse = {**scalars, "curriculum/x": [(WORLDS * STEPS * 1, 1.0), (WORLDS * STEPS * 2, 0.5)]}
    table = window_table(sparse, ["perf/steps_per_second", "curriculum/x"], every=3).splitlines()
    assert table[0] == "| iterations | perf/steps_per_second | curriculum/x |"
    assert table[2] == f"| 1-3 | {sum(speeds[:3]) / 3:.4g} | 0.75 |"
    assert table[3] == f"| 4-4 | {speeds[3]:.4g} | – |"
    assert len(table) == 4
    with pytest.raises(ValueError, match="every"):
        window_table(scalars, ["perf/steps_per_second"], every=0)

    md = tmp_path / "t.md"
    assert main(["plot", "table", str(run_dir), "--every", "2", "--tags", "perf/steps_per_second", "--md", str(md)]) == 0
    printed = capsys.readouterr().out
    assert printed == md.read_text() and printed.splitlines()[2] == f"| 1-2 | {sum(speeds[:2]) / 2:.4g} |"
    assert main(["plot", "table", str(run_dir), "--tags", "charts/nope"]) == 2
    assert "charts/nope" in capsys.readouterr().err
