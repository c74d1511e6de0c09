"""``decplm demo`` end to end on the CPU (short episodes): metrics, replay, snapshot and plot, honestly labelled."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from decplm.cli import SHIPPED_POLICIES
from decplm.train.checkpoint import load_checkpoint


def test_demo_writes_metrics_replay_and_plots(tmp_path):
    out = tmp_path / "demo"
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": "", "DECPLM_EVAL_EPISODE_LENGTH": "2.0"}
    result = subprocess.run(
        [sys.executable, "-m", "decplm", "demo", "--out", str(out), "--episodes", "1", "--worlds", "1"],
        capture_output=True, text=True, timeout=600, env=env,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    metrics = json.loads((out / "metrics.json").read_text())
    # The shipped team, on the low level it bundles (byte for byte assets/policies/locomotion.pt).
    assert metrics["policy"] == str(SHIPPED_POLICIES / "high_level.pt")
    assert metrics["low_level"]["sha256"] == load_checkpoint(SHIPPED_POLICIES / "high_level.pt")["low_level"]["sha256"]
    assert "no shipped high-level policy" not in result.stdout
    assert metrics["robots"] == 2 and metrics["payload"] == "box" and metrics["episodes"] == 1
    assert "demo" in result.stderr  # the progress bar
    for name in ("replay.usda", "replay.png", "episode.png", "episode.gif"):
        assert (out / name).stat().st_size > 10_000, name


def test_demo_runs_a_given_team_on_a_given_payload(tmp_path, decplm_cli):
    """``--policy``/``--payload``: a team given by its checkpoint (here the shipped one) on the log, with the low level
    it trained on (in this process: the README's demo above runs in one of its own)."""
    out = tmp_path / "demo"
    policy = SHIPPED_POLICIES / "high_level.pt"
    result = decplm_cli("demo", "--out", out, "--episodes", "1", "--worlds", "1", "--policy", policy, "--payload", "log",
                        "--no-animate", DECPLM_EVAL_EPISODE_LENGTH="1.0")
    assert result.returncode == 0, result.stderr[-2000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["policy"] == str(policy) and metrics["payload"] == "log" and metrics["robots"] == 2
    assert metrics["low_level"]["sha256"] == load_checkpoint(policy)["low_level"]["sha256"]  # the one it trained on
    assert "no shipped high-level policy" not in result.stdout
    assert (out / "replay.usda").stat().st_size > 10_000 and not (out / "episode.gif").exists()
    bad = decplm_cli("demo", "--out", out, "--payload", "lgo")
    assert bad.returncode != 0 and "lgo" in bad.stderr
