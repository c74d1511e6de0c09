"""Evaluation metrics on synthetic trajectories whose answers are known by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from decplm import evaluation_metrics as m

DT = 0.02


def make_traces(episodes: int = 2, seconds: float = 14.0, robots: int = 2, yaw: float = 0.0) -> m.EpisodeTraces:
    """Episodes that track a command perfectly: payload at rest height + h, moving at the command."""
    T = int(round(seconds / DT))
    time = np.arange(1, T + 1) * DT
    command = np.zeros((episodes, T, 4))
    command[:, :, 3] = np.where(time >= 3.0, 0.2, 0.0)
    command[:, :, :3] = np.where((time >= 5.0)[:, None], np.array([0.3, -0.1, 0.2]), 0.0)
    rest = np.full(episodes, 0.35)
    position = np.zeros((episodes, T, 3))
    position[..., 2] = rest[:, None] + command[..., 3]
    rotation = np.zeros((episodes, T, 4))
    rotation[..., 2], rotation[..., 3] = math.sin(yaw / 2), math.cos(yaw / 2)
    c, s = math.cos(yaw), math.sin(yaw)
    linear = np.zeros((episodes, T, 3))
    linear[..., 0] = c * command[..., 0] - s * command[..., 1]  # heading-frame command rotated into the world
    linear[..., 1] = s * command[..., 0] + c * command[..., 1]
    angular = np.zeros((episodes, T, 3))
    angular[..., 2] = command[..., 2]
    return m.EpisodeTraces(
        time=time, alive=np.ones((episodes, T), dtype=bool), payload_position=position, payload_rotation=rotation,
        payload_linear_velocity=linear, payload_angular_velocity=angular, command=command, rest_height=rest,
        normal_force=np.full((episodes, T, robots), 30.0), payload_dropped=np.zeros(episodes, dtype=bool),
        robot_fallen=np.zeros((episodes, robots), dtype=bool), robot_contact=np.zeros((episodes, robots), dtype=bool),
        unstable=np.zeros(episodes, dtype=bool), robot_contact_time=np.full(episodes, np.nan),
        least_robot_gap=np.full(episodes, np.nan), pad_shift=np.full((episodes, robots, 3), np.nan),
        pad_slide_time=np.full((episodes, robots), np.nan), robot_contact_pair=np.full((episodes, 2), -1),
    )


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_perfect_tracking_scores_zero_in_any_heading(yaw):
    summary = m.summarize(make_traces(yaw=yaw))
    assert summary["lin_vel_error"] == pytest.approx(0.0, abs=1e-12)
    assert summary["ang_vel_error"] == pytest.approx(0.0, abs=1e-12)
    assert summary["height_error"] == pytest.approx(0.0, abs=1e-12)
    assert summary["drop_rate"] == 0.0 and summary["fall_rate"] == 0.0
    assert summary["normal_force_per_robot"] == pytest.approx([30.0, 30.0])


def test_velocity_error_is_rms_over_x_and_y_in_the_move_window_only():
    traces = make_traces(yaw=0.9)
    move = m.window_mask(traces.time, (5.0, 14.0))
    # A heading-frame x error of 0.2 m/s inside the move window, and a huge error before it (ignored).
    c, s = math.cos(0.9), math.sin(0.9)
    traces.payload_linear_velocity[:, move, 0] += 0.2 * c
    traces.payload_linear_velocity[:, move, 1] += 0.2 * s
    traces.payload_linear_velocity[:, ~move, 0] += 5.0
    # RMS over both axes: sqrt((0.2^2 + 0^2) / 2).
    np.testing.assert_allclose(m.linear_velocity_errors(traces), 0.2 / math.sqrt(2.0), rtol=1e-9)
    traces.payload_angular_velocity[0, move, 2] += 0.3
    np.testing.assert_allclose(m.yaw_rate_errors(traces), [0.3, 0.0], atol=1e-12)


def test_height_error_rms_and_samples_after_the_end_are_ignored():
    traces = make_traces(episodes=1)
    hold = m.window_mask(traces.time, (5.0, 14.0))
    index = np.flatnonzero(hold)
    half = index[: len(index) // 2]
    traces.payload_position[0, half, 2] -= 0.04  # 4 cm low for half the window, exact for the other half
    assert m.height_errors(traces)[0] == pytest.approx(0.04 * math.sqrt(len(half) / len(index)), rel=1e-9)
    traces.alive[0, index[len(index) // 2] :] = False  # the episode ended halfway: only the low half counts
    traces.payload_position[0, index[len(index) // 2] :, 2] = 99.0
    assert m.height_errors(traces)[0] == pytest.approx(0.04, rel=1e-9)


def test_never_lifted_counts_as_a_drop_and_termination_flags_count():
    traces = make_traces(episodes=4)
    traces.payload_position[0, :, 2] = traces.rest_height[0] + 0.10  # command 0.2, tolerance 0.05: never lifted
    traces.payload_position[1, :, 2] = traces.rest_height[1] + 0.16  # within 5 cm: lifted
    traces.payload_dropped[2] = True
    np.testing.assert_array_equal(m.never_lifted(traces), [True, False, False, False])
    np.testing.assert_array_equal(m.dropped_episodes(traces), [True, False, True, False])
    assert m.summarize(traces)["drop_rate"] == pytest.approx(50.0)


def test_an_episode_that_ends_before_the_hold_window_is_not_never_lifted():
    traces = make_traces(episodes=1)
    traces.alive[0, traces.time > 4.0] = False
    traces.payload_position[0, :, 2] = traces.rest_height[0]
    assert not m.never_lifted(traces)[0]
    assert math.isnan(m.height_errors(traces)[0]) and math.isnan(m.summarize(traces)["lin_vel_error"])


def test_robot_failure_is_a_fall_or_a_robot_robot_contact():
    traces = make_traces(episodes=5, robots=3)
    traces.robot_fallen[1, 2] = True
    traces.robot_contact[3, [0, 1]] = True
    np.testing.assert_array_equal(m.failed_episodes(traces), [False, True, False, True, False])
    summary = m.summarize(traces)
    assert summary["fall_rate"] == pytest.approx(40.0) and summary["robot_contact_episodes"] == 1
    assert summary["fallen_episodes"] == 1


def test_the_nearest_pair_is_the_two_robots_of_the_least_gaps():
    gaps = np.array([[0.5, 0.02, 0.03, 0.9], [0.1, 0.4, 0.3, 0.1], [0.2, 0.2, 0.2, 0.2]])
    assert m.nearest_pair(gaps).tolist() == [[1, 2], [0, 3], [0, 1]]


def test_least_robot_gap_is_the_median_over_the_episodes_that_measured_it():
    traces = make_traces(episodes=4, robots=3)
    assert math.isnan(m.summarize(traces)["least_robot_gap"])  # not measured
    traces.least_robot_gap[:] = [0.02, np.nan, 0.10, 0.16]
    assert m.summarize(traces)["least_robot_gap"] == pytest.approx(0.10)


def test_normal_force_is_the_hold_window_mean_per_robot():
    traces = make_traces(episodes=2, robots=2)
    hold = m.window_mask(traces.time, (5.0, 14.0))
    traces.normal_force[:, ~hold, :] = 1000.0  # before lift: ignored
    traces.normal_force[0, hold, 1] = 50.0
    traces.normal_force[1, hold, 1] = 10.0
    np.testing.assert_allclose(m.normal_force_per_robot(traces), [30.0, 30.0])
    traces.normal_force[1, hold, 0] = 20.0
    np.testing.assert_allclose(m.normal_force_per_robot(traces), [25.0, 30.0])


def test_yaw_and_heading_frame_helpers():
    q = np.array([[0.0, 0.0, math.sin(0.6), math.cos(0.6)]])  # yaw 1.2 rad
    assert m.yaw_of_quaternions(q)[0] == pytest.approx(1.2)
    v = m.heading_frame_planar_velocity(np.array([[math.cos(1.2), math.sin(1.2), 0.0]]), np.array([1.2]))
    np.testing.assert_allclose(v, [[1.0, 0.0]], atol=1e-12)


def test_concatenate_keeps_every_episode():
    a, b = make_traces(episodes=2), make_traces(episodes=3)
    b.payload_dropped[:] = True
    merged = m.concatenate([a, b])
    assert merged.episode_count == 5 and m.summarize(merged)["drop_rate"] == pytest.approx(60.0)
