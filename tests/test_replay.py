"""Replays: the USD holds one evaluated episode, time-sampled, with visible shapes; the snapshot reads it back."""

from __future__ import annotations

import numpy as np
import pytest

from decplm.sim.evaluation import EvaluationConfig, ScriptedPolicy, evaluate_plm
from decplm.sim.replay import render_replay_png, replay_triangles, write_replay_from_result


@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    folder = tmp_path_factory.mktemp("replay")
    config = EvaluationConfig(payload="box", robot_count=2, episodes=1, world_count=1, device="cpu", episode_length=0.6)
    result = evaluate_plm(config, ScriptedPolicy(), record_replay=True, work_dir=folder)
    return result, write_replay_from_result(folder / "episode.usda", result, {"policy": "scripted"})


def test_replay_is_time_sampled_usd_with_every_body_and_shape(replay):
    from pxr import Usd, UsdGeom

    result, path = replay
    stage = Usd.Stage.Open(str(path))
    frames = len(result.replay_body_q)
    assert frames == 31  # t = 0 and 30 control steps
    assert stage.GetStartTimeCode() == 0 and stage.GetEndTimeCode() == frames - 1
    assert stage.GetTimeCodesPerSecond() == pytest.approx(50.0)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    bodies = [p for p in stage.Traverse() if p.IsA(UsdGeom.Xform) and p.GetAttribute("xformOp:translate").GetNumTimeSamples() == frames]
    model = result.env.model
    assert len(bodies) == model.body_count // result.env.world_count
    shapes = [p for p in stage.Traverse() if p.HasAttribute("decplm:shapeIndex")]
    world0_shapes = np.flatnonzero((model.shape_body.numpy() >= 0) & (model.shape_body.numpy() < len(bodies)))
    assert sorted(p.GetAttribute("decplm:shapeIndex").Get() for p in shapes) == sorted(world0_shapes.tolist())
    # The payload prim follows the recorded pose frame by frame.
    payload = stage.GetPrimAtPath("/Replay/payload")
    index = int(result.env.scene.payload_body[0])
    for frame in (0, frames - 1):
        position = np.array(payload.GetAttribute("xformOp:translate").Get(frame))
        np.testing.assert_allclose(position, result.replay_body_q[frame, index, :3], atol=1e-6)


def test_snapshot_draws_the_shapes_where_the_file_puts_them(replay, tmp_path):
    result, path = replay
    triangles, _colors = replay_triangles(path, 0)
    corners = triangles.reshape(-1, 3)
    body_corners = corners[np.abs(corners[:, 2] + 0.005) > 0.006]  # leave the ground slab out
    # Everything stands on the ground and within the team's footprint at t = 0.
    assert body_corners[:, 2].min() > -0.02 and body_corners[:, 2].max() < 1.0
    bases = result.replay_body_q[0, result.env.scene.base_body[0], :2]
    assert np.abs(body_corners[:, :2]).max() < np.abs(bases).max() + 0.6
    png = render_replay_png(path, tmp_path / "snap.png", title="test")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
