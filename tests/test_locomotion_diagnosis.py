"""``decplm eval locomotion --diagnose-falls``: the fall splits against hand cases, and each recorded episode's
command and pinch load against what the env held during that episode, read step by step."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from decplm.kernels import locomotion as L
from decplm.sim.locomotion_diagnosis import fall_diagnosis, fall_rate_by
from decplm.sim.locomotion_env import LocomotionEnv, LocomotionEnvConfig, LocomotionEvalConfig, evaluate_locomotion


def test_fall_rate_by_counts_each_bin_and_clips_the_ends():
    values = np.array([0.0, 0.05, 0.1, 0.15, 0.2, 0.35, 0.4, 0.5, -0.1])
    fell = np.array([0, 0, 1, 0, 1, 1, 1, 0, 1], dtype=bool)
    rows = fall_rate_by(values, fell, 0.0, 0.4, bins=4)
    assert [r["range"] for r in rows] == [[0.0, 0.1], [0.1, 0.2], [0.2, 0.3], [0.3, 0.4]]
    # [0, 0.1): 0.0, 0.05 and -0.1 (clipped in); [0.1, 0.2): 0.1, 0.15; [0.2, 0.3): 0.2; [0.3, 0.4]: 0.35, 0.4, 0.5.
    assert [r["episodes"] for r in rows] == [3, 2, 1, 3] and [r["falls"] for r in rows] == [1, 1, 1, 2]
    assert rows[0]["fall_rate"] == pytest.approx(100 / 3) and rows[2]["fall_rate"] == 100.0
    assert fall_rate_by(np.array([0.5]), np.array([True]), 0.0, 0.4, bins=2)[0]["fall_rate"] is None
    fixed = fall_rate_by(np.array([40.0, 40.0]), np.array([True, False]), 40.0, 40.0, bins=2)  # a fixed draw
    assert [r["episodes"] for r in fixed] == [2, 0]
    with pytest.raises(ValueError, match="shape"):
        fall_rate_by(values, fell[:3], 0.0, 0.4)


def test_fall_diagnosis_splits_loaded_episodes_by_the_push_back_and_down():
    episodes = {
        "fell": np.array([True, False, True, False]),
        "command": np.array([[0.3, 0.0, -0.1], [0.1, 0.2, 0.0], [-0.05, 0.0, 0.39], [0.0, 0.0, 0.0]]),
        "pinch_loaded": np.array([True, True, True, False]),
        "pinch_load": np.array([[-55.0, 1.0, -2.0], [-30.0, 0.0, -15.0], [-40.0, 0.0, -9.0], [0.0, 0.0, 0.0]]),
        "seconds": np.array([3.2, 14.0, 7.5, 14.0]),
    }
    d = fall_diagnosis(episodes, 0.4, {"back": (25.0, 57.0), "down": (0.0, 18.0)})
    assert (d["episodes"], d["falls"]) == (4, 2)
    assert [r["falls"] for r in d["by_command"]["abs_vx"]] == [1, 0, 0, 1]  # |v_x| 0.05 and 0.3
    back = d["by_pinch_load"]["back"]  # bins of 8 N from 25 N: 30 N, 40 N and 55 N
    assert [r["episodes"] for r in back] == [1, 1, 0, 1] and [r["falls"] for r in back] == [0, 1, 0, 1]
    assert [r["episodes"] for r in d["by_pinch_load"]["down"]] == [1, 0, 1, 1]
    assert d["fallen"] == [{"command": [0.3, 0.0, -0.1], "seconds": 3.2, "pinch_load": [-55.0, 1.0, -2.0]},
                           {"command": [-0.05, 0.0, 0.39], "seconds": 7.5, "pinch_load": [-40.0, 0.0, -9.0]}]
    no_load = fall_diagnosis({**episodes, "pinch_loaded": np.zeros(4, dtype=bool)}, 0.4, {"back": (25, 57), "down": (0, 18)})
    assert "by_pinch_load" not in no_load and "pinch_load" not in no_load["fallen"][0]


class _Zero:
    def evaluate(self, observations, actions):
        actions.zero_()


def test_recorded_episodes_hold_the_command_and_load_each_episode_ran_with():
    # Episodes of 5 steps on 2 worlds, 3 a world: each record must be its own episode's draw, not the next one's.
    config = LocomotionEnvConfig(world_count=2, seed=11, pinch_load=L.PinchLoadConfig(probability=1.0),
                                 terminations=replace(LocomotionEnvConfig().terminations, episode_length=0.1))
    commands = L.VelocityCommandConfig(0.4, 0.4, 0.4, 0.0, math.inf)
    recorded = evaluate_locomotion(LocomotionEnv(config, device="cpu"), _Zero(),
                                   LocomotionEvalConfig(episodes=6, command_sets=(("u", 0.4),), progress_bar=False,
                                                        record_episodes=True))["u"]["records"]
    env = LocomotionEnv(config, device="cpu")  # the same seed, stepped by hand
    env.set_command_config(commands)
    env.reset()
    held = {"command": [], "pinch_load": [], "seconds": []}
    taken = np.zeros(2, dtype=int)
    while (taken < 3).any():
        command, load = env.actuation.commands.numpy()[:, 0].copy(), env.disturbances.pinch_load.numpy()[:, 0].copy()
        env.actions.zero_()
        env.step()
        take = (env.terminated.numpy() | env.truncated.numpy()) & (taken < 3)
        held["command"].extend(command[take])
        held["pinch_load"].extend(load[take])
        held["seconds"].extend(env.episode_stats["steps"].numpy()[take] * config.control_dt)
        taken += take
    assert len(recorded["command"]) == 6 and recorded["pinch_loaded"].all()
    for key, values in held.items():
        np.testing.assert_allclose(recorded[key], np.asarray(values), atol=1e-6, err_msg=key)
    assert len({tuple(c) for c in recorded["command"]}) == 6  # every episode drew its own command
