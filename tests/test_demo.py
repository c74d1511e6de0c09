"""``decplm demo`` end to end on the CPU (short episodes): metrics, replay, snapshot and plot, honestly labelled."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from decplm.cli import SHIPPED_POLICIES


def test_demo_writes_metrics_replay_and_plots(tmp_path):
    out = tmp_path / "demo"
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": "", "DECPLM_EVAL_EPISODE_LENGTH": "2.0"}
    result = subprocess.run(
        [sys.executable, "-m", "decplm", "demo", "--out", str(out), "--episodes", "1", "--worlds", "1"],
        capture_output=True, text=True, timeout=600, env=env,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    metrics = json.loads((out / "metrics.json").read_text())
    shipped = (SHIPPED_POLICIES / "high_level.pt").exists() or (SHIPPED_POLICIES / "high_level.onnx").exists()
    if shipped:
        assert metrics["policy"] != "scripted"
    else:  # the IK reference's zero action, walking on the shipped low level, and saying so
        assert metrics["policy"] == "reference"
        assert metrics["low_level"]["source"] == str(SHIPPED_POLICIES / "locomotion.pt")
        assert "no shipped high-level policy" in result.stdout and "IK reference's zero action" in result.stdout
    assert metrics["robots"] == 2 and metrics["payload"] == "box" and metrics["episodes"] == 1
    assert "demo" in result.stderr  # the progress bar
    for name in ("replay.usda", "replay.png", "episode.png"):
        assert (out / name).stat().st_size > 10_000, name
