"""The episode animation: drawn from the recorded trajectory, at the episode's real time, frames that move."""

from __future__ import annotations

import math

import numpy as np
import pytest

from decplm.errors import DecplmError
from decplm.sim.animation import RecordedEpisode, body_triangles, check_animation_path, write_animation_from_result
from decplm.sim.evaluation import EvaluationConfig, ScriptedPolicy, evaluate_plm


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    folder = tmp_path_factory.mktemp("animation")
    config = EvaluationConfig(payload="box", robot_count=2, episodes=1, world_count=1, device="cpu", episode_length=0.4)
    return evaluate_plm(config, ScriptedPolicy(), record_replay=True, work_dir=folder)


def test_the_recording_holds_time_command_target_and_pads_beside_the_poses(recorded):
    result = recorded
    samples = len(result.replay_body_q)
    steps = samples - 1
    assert steps == round(0.4 / result.control_dt)
    np.testing.assert_allclose(result.replay_time, np.arange(samples) * result.control_dt, atol=1e-5)
    # After the start, sample k + 1 is what the traces hold for step k.
    np.testing.assert_allclose(result.replay_command[1:], result.traces.command[0, :steps])
    np.testing.assert_allclose(result.replay_pad_force[1:], result.traces.normal_force[0, :steps])
    payload = int(result.env.scene.payload_body[0])
    np.testing.assert_allclose(result.replay_target_pose[0], result.replay_body_q[0, payload], atol=1e-5)  # it starts at the payload
    # Before the lift (3 s) the command is zero and the target stays where it started.
    assert not result.replay_command.any()
    np.testing.assert_allclose(result.replay_target_pose, np.broadcast_to(result.replay_target_pose[0], (samples, 7)), atol=1e-6)
    # Each pad's contact point is a few centimetres off the link that carries the pad.
    pad_links = result.env.scene.pad_body[0]
    gaps = np.linalg.norm(result.replay_pad_position - result.replay_body_q[:, pad_links, :3], axis=-1)
    assert gaps.max() < 0.1 and gaps.min() > 0.0
    assert result.replay_pad_force[0].tolist() == [0.0, 0.0]


def test_the_shapes_are_the_bodies_collision_shapes(recorded):
    result = recorded
    episode = RecordedEpisode.from_result(result)
    geometry = body_triangles(result.env.model, result.env.world_count, episode.payload_body)
    bodies_per_world = result.env.model.body_count // result.env.world_count
    shape_body = result.env.model.shape_body.numpy()
    assert sorted(set(geometry.body.tolist())) == sorted(set(shape_body[(shape_body >= 0) & (shape_body < bodies_per_world)].tolist()))
    # The box payload: its 0.5 x 0.4 x 0.7 m solid and its 12 edges, in its own frame.
    box = geometry.triangles[geometry.body == episode.payload_body].reshape(-1, 3)
    np.testing.assert_allclose(box.max(axis=0) - box.min(axis=0), [0.5, 0.4, 0.7], atol=1e-6)
    assert geometry.payload_edges.shape == (12, 2, 3)


def test_a_large_mesh_is_drawn_as_a_hull_of_few_faces():
    import newton
    import trimesh

    from decplm.sim.animation import MAX_MESH_FACES, _shape_mesh

    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.3)  # 5120 faces, every vertex on its hull
    mesh = _shape_mesh(newton.GeoType.MESH, np.array([2.0, 1.0, 1.0]), newton.Mesh(sphere.vertices, sphere.faces.ravel()))
    assert len(mesh.faces) <= MAX_MESH_FACES and mesh.is_watertight
    np.testing.assert_allclose(mesh.bounds, [[-0.6, -0.3, -0.3], [0.6, 0.3, 0.3]], atol=0.03)  # the scale applies


def test_the_animation_plays_the_episode_at_real_time(recorded, tmp_path):
    from PIL import Image

    result = recorded
    path = write_animation_from_result(tmp_path / "episode.gif", result, title="scripted, box, 2 robots", fps=12.5)
    steps = len(result.replay_body_q) - 1
    stride = 4  # 12.5 frames a second of 50 Hz control steps
    with Image.open(path) as gif:
        assert gif.format == "GIF" and gif.n_frames == math.ceil(steps / stride)
        frames, durations = [], []
        for index in range(gif.n_frames):
            gif.seek(index)
            durations.append(gif.info["duration"])
            frames.append(np.asarray(gif.convert("RGB"), dtype=np.int16))
    assert durations == [stride * 20] * len(frames)
    assert sum(durations) == pytest.approx(1000 * RecordedEpisode.from_result(result).duration) == pytest.approx(1000 * 0.4)
    # Every frame differs from the one before (the clock at least), and the drawing below the title moves.
    for before, after in zip(frames, frames[1:]):
        assert np.any(before != after)
    drawing = slice(frames[0].shape[0] // 5, None)
    assert np.count_nonzero(np.any(frames[0][drawing] != frames[-1][drawing], axis=-1)) > 100


def test_an_animation_needs_a_gif_or_an_mp4_with_ffmpeg(monkeypatch, decplm_cli, tmp_path):
    with pytest.raises(DecplmError, match=r"as \.gif or \.mp4, got '.*episode\.avi'"):
        check_animation_path(tmp_path / "episode.avi")
    from matplotlib.animation import FFMpegWriter

    monkeypatch.setattr(FFMpegWriter, "isAvailable", classmethod(lambda cls: False))
    with pytest.raises(DecplmError, match="needs ffmpeg on the PATH"):
        check_animation_path(tmp_path / "episode.mp4")
    # The command line refuses it before running any episode.
    result = decplm_cli("eval", "plm", "--policy", "scripted", "--payload", "box", "--robots", "2", "--json", tmp_path / "m.json",
                        "--animate", tmp_path / "episode.avi")
    assert result.returncode == 2 and not (tmp_path / "m.json").exists()
    assert result.stderr.strip().splitlines()[-1].endswith(f"argument --animate: an animation is written as .gif or .mp4, got '{tmp_path / 'episode.avi'}'")
