"""``decplm eval plm --diagnose``: the drop and tracking diagnoses read from hand-made traces, and from the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from decplm.errors import DecplmError
from decplm.evaluation_metrics import EpisodeTraces, MetricWindows
from decplm.sim.evaluation_diagnosis import drop_diagnosis, drop_rate_by_command, release_time, tracking_diagnosis

DT = 0.02


def _traces() -> EpisodeTraces:
    """Two 14 s episodes of 2 robots, both lifted 0.1 m by 5 s and commanded to move.

    Episode 0 holds to the end, its pads at 20 N. Episode 1 tilts about the payload's x axis from 6 s at 0.25 rad/s,
    robot 1's pad lets go at 7 s, robots touch at 7.5 s, and the drop check ends it at 8 s (the sample at 8 s is the next
    episode's), robot 1 fallen too."""
    time = np.arange(round(14.0 / DT)) * DT
    E, T, R = 2, len(time), 2
    alive = np.ones((E, T), dtype=bool)
    alive[1, time >= 8.0] = False
    position = np.zeros((E, T, 3))
    position[..., 2] = 0.2 + np.clip(time / 5.0, 0.0, 1.0) * 0.1  # rest 0.2 m, raised 0.1 m by 5 s
    angle = np.zeros((E, T))
    angle[1] = np.clip(time - 6.0, 0.0, None) * 0.25
    rotation = np.zeros((E, T, 4))
    rotation[..., 0], rotation[..., 3] = np.sin(angle / 2), np.cos(angle / 2)
    command = np.zeros((E, T, 4))
    command[..., 3] = 0.1
    command[:, time >= 5.0, :3] = [[0.2, -0.1, 0.3], [0.0, 0.3, -0.1]][0]
    command[1, time >= 5.0, :3] = [0.0, 0.3, -0.1]
    force = np.full((E, T, R), 20.0)
    force[:, time < 1.0] = 0.0
    force[1, time >= 7.0, 1] = 0.0
    angular_velocity = np.zeros((E, T, 3))
    angular_velocity[:, :, 2] = 0.5 * command[:, :, 2]  # the payload turns at half its commanded rate
    return EpisodeTraces(
        time=time, alive=alive, payload_position=position, payload_rotation=rotation,
        payload_linear_velocity=np.zeros((E, T, 3)), payload_angular_velocity=angular_velocity, command=command,
        rest_height=np.full(E, 0.2), normal_force=force, payload_dropped=np.array([False, True]),
        robot_fallen=np.array([[False, False], [False, True]]), robot_contact=np.array([[False, False], [True, True]]),
        unstable=np.zeros(E, dtype=bool), robot_contact_time=np.array([np.nan, 7.5]), least_robot_gap=np.array([0.14, 0.02]),
        pad_shift=np.array([[[0.0, 0.0, 0.002], [0.0, 0.0, 0.002]], [[0.0, 0.0, 0.0], [0.0, 0.03, 0.04]]]),
        pad_slide_time=np.array([[np.nan, np.nan], [np.nan, 7.04]]), robot_contact_pair=np.array([[-1, -1], [0, 1]]),
    )


def test_drop_diagnosis_tells_how_each_episode_ended():
    out = drop_diagnosis(_traces(), MetricWindows(), tilt_limit=0.5, roll_axis=np.zeros(3))
    held, dropped = out["per_episode"]
    assert held["outcome"] == "held" and held["cause"] is None and held["tilt_0.2_time"] is None
    assert held["pad_first_press_time"] == [1.0, 1.0] and held["pad_release_time"] == [None, None]
    assert held["pad_force_last_second"] == [20.0, 20.0] and held["move_command"] == [0.2, -0.1, 0.3]
    assert held["raised"] == pytest.approx(0.1) and held["commanded_height"] == 0.1
    assert held["fallen_robots"] == [] and dropped["fallen_robots"] == [1]  # a drop outranks the fall that came with it
    assert held["robot_contact_time"] is None and dropped["robot_contact_time"] == 7.5
    assert held["touching_robots"] is None and dropped["touching_robots"] == [0, 1]
    assert held["least_robot_gap"] == 0.14 and dropped["least_robot_gap"] == 0.02
    assert dropped["outcome"] == "dropped" and dropped["end_time"] == 8.0
    assert dropped["cause"] == "tilt" and dropped["tilt_at_end"] == 0.495  # at 7.98 s, past 0.9 of the 0.5 rad limit
    assert dropped["tilt_0.2_time"] == 6.82 and dropped["tilt_0.4_time"] == 7.62  # 0.25 rad/s from 6 s
    assert dropped["turn_0.2_time"] == 6.82 and dropped["turn_0.5_time"] is None
    assert dropped["turn_axis_payload_frame"] == [1.0, 0.0, 0.0] and dropped["turn_angle"] == 0.495
    assert dropped["yaw_turn"] == pytest.approx(0.0, abs=1e-6)
    assert dropped["pad_release_time"] == [None, 7.0] and dropped["pad_force_last_second"] == [20.0, 0.0]
    assert held["pad_slide"] == [0.002, 0.002] and dropped["pad_slide"] == [0.0, 0.05]
    assert dropped["pad_shift"] == [[0.0, 0.0, 0.0], [0.0, 0.03, 0.04]]
    assert held["pad_slide_time"] == [None, None] and dropped["pad_slide_time"] == [None, 7.04]
    # A log may roll about its length: the same turn about the roll axis is no tilt.
    rolled = drop_diagnosis(_traces(), MetricWindows(), tilt_limit=0.5, roll_axis=np.array([1.0, 0.0, 0.0]))
    assert rolled["per_episode"][1]["tilt_at_end"] == 0.0 and rolled["per_episode"][1]["cause"] == "lagging its height"
    assert rolled["per_episode"][1]["turn_0.2_time"] == 6.82 and rolled["payload_roll_axis"] == [1.0, 0.0, 0.0]
    by_command = out["drop_rate_by_command"]
    assert by_command["v_y"] == {"median": 0.2, "drop_rate_low": 0.0, "drop_rate_high": 100.0, "episodes_low": 1, "episodes_high": 1}


def test_tracking_diagnosis_fits_the_achieved_yaw_rate_against_the_commanded():
    out = tracking_diagnosis(_traces(), MetricWindows())
    assert out["episodes_in_the_move"] == 2 and out["move_window"] == [5.0, 14.0]
    assert out["yaw_rate"]["gain"] == 0.5 and out["yaw_rate"]["offset"] == 0.0 and out["yaw_rate"]["correlation"] == 1.0
    assert out["speed"] == {"gain": 0.0, "offset": 0.0, "correlation": None}  # the payload never moves
    assert out["yaw_rate_rms_within"] == 0.0
    assert [e["yaw_rate_commanded"] for e in out["per_episode"]] == [0.3, -0.1]


def test_release_time_is_when_a_pad_that_held_first_lets_go():
    time = np.arange(8) * 0.5
    assert release_time(time, np.array([0.0, 5.0, 6.0, 0.5, 7.0, 0.0, 0.0, 0.0])) == 1.5  # the first let-go
    assert release_time(time, np.array([0.0, 5.0, 6.0, 7.0, 7.0, 8.0, 8.0, 8.0])) is None  # pressed to the end
    assert release_time(time, np.zeros(8)) is None  # never pressed
    # A first touch that bounces off is not a release: held 1 s on end before it lets go at 3 s.
    bounce = np.array([5.0, 0.0, 5.0, 5.0, 5.0, 5.0, 0.0, 5.0])
    assert release_time(time, bounce, held=1.0) == 3.0
    assert release_time(time, bounce, held=0.5) == 0.5


def test_drop_rate_by_command_splits_the_moved_episodes_at_each_median():
    episodes = [  # the fast sideways ones drop; one ends before the move and counts in no half
        {"outcome": "held", "move_command": [0.1, 0.0, 0.3]},
        {"outcome": "held", "move_command": [-0.2, 0.1, -0.3]},
        {"outcome": "dropped", "move_command": [0.1, 0.4, 0.3]},
        {"outcome": "dropped", "move_command": [0.2, -0.3, -0.3]},
        {"outcome": "never lifted", "move_command": None},
    ]
    out = drop_rate_by_command(episodes)
    assert out["v_y"] == {"median": 0.2, "drop_rate_low": 0.0, "drop_rate_high": 100.0, "episodes_low": 2, "episodes_high": 2}
    assert out["w_z"]["median"] == 0.3 and out["w_z"]["drop_rate_low"] == 50.0 and out["w_z"]["episodes_high"] == 0
    assert out["w_z"]["drop_rate_high"] is None
    assert out["v_x"]["episodes_low"] + out["v_x"]["episodes_high"] == 4
    assert drop_rate_by_command(episodes[-1:]) == {}


def test_eval_plm_diagnose_adds_the_diagnoses_to_the_json(tmp_path, decplm_cli):
    """The reference on the box, 2 episodes of 6 s: one row per episode in each diagnosis; an unknown name is refused."""
    out = tmp_path / "eval.json"
    args = ["eval", "plm", "--policy", "reference", "--payload", "box", "--robots", "2", "--episodes", "2", "--worlds", "2",
            "--device", "cpu", "--json", out]
    result = decplm_cli(*args, "--diagnose", "drops,tracking", DECPLM_EVAL_EPISODE_LENGTH="6")
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(out.read_text())
    drops, tracking = report["diagnosis"]["drops"], report["diagnosis"]["tracking"]
    assert [e["episode"] for e in drops["per_episode"]] == [0, 1]
    dropped = sum(e["outcome"] == "dropped" for e in drops["per_episode"])
    assert report["drop_rate"] >= 100.0 * dropped / 2  # never-lifted episodes count as drops too
    assert all(len(e["pad_first_press_time"]) == 2 for e in drops["per_episode"])
    # Each pad's shift is measured on the payload: a pad holding a raised box moves far less than the box rose (in
    # the world frame it would move with it).
    raised = [e for e in drops["per_episode"] if e["outcome"] == "held" and e["raised"] > 0.05]
    assert raised, drops["per_episode"]
    assert all(len(e["pad_slide"]) == 2 and max(e["pad_slide"]) < 0.5 * e["raised"] for e in raised)
    # A pad that ends more than 3 cm from its lift-start place got there at a time between the lift start and the end.
    for e in drops["per_episode"]:
        for slide, when in zip(e["pad_slide"] or [], e["pad_slide_time"]):
            assert (when is not None) >= (slide > 0.03) and (when is None or 3.0 <= when <= e["end_time"])
    assert tracking["episodes_in_the_move"] == len(tracking["per_episode"]) <= 2
    refused = decplm_cli(*args, "--diagnose", "drops,pinch")
    assert refused.returncode == 2 and "expected distinct names among drops, tracking" in refused.stderr


def test_diagnose_refuses_an_unknown_name():
    from decplm.sim.evaluation_diagnosis import diagnose

    with pytest.raises(DecplmError, match="unknown diagnosis pinch"):
        diagnose(None, MetricWindows(), ("pinch",))


def test_drop_diagnosis_has_no_pad_shift_for_an_episode_ended_before_the_lift():
    traces = _traces()
    traces.pad_shift[1] = np.nan  # ended before the lift start: nothing to compare with
    out = drop_diagnosis(traces, MetricWindows(), tilt_limit=0.5, roll_axis=np.zeros(3))["per_episode"]
    assert out[1]["pad_shift"] is None and out[1]["pad_slide"] is None and out[0]["pad_slide"] == [0.002, 0.002]


def test_rotate_into_frame_is_the_inverse_rotation():
    from scipy.spatial.transform import Rotation

    from decplm.evaluation_metrics import rotate_into_frame

    rng = np.random.default_rng(0)
    q = Rotation.random(5, random_state=1).as_quat()  # (x, y, z, w)
    v = rng.normal(size=(5, 3, 3))  # 3 vectors in each of 5 frames
    expected = np.stack([Rotation.from_quat(q[i]).inv().apply(v[i]) for i in range(5)])
    assert np.allclose(rotate_into_frame(q, v), expected)
