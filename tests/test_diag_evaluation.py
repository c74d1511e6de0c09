"""``scripts/diag_evaluation.py pinch``: the pinch-release report adds up, and keeps its per-step arrays."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.helpers import load_script


def test_pinch_report_counts_held_steps_releases_and_feet_consistently(tmp_path):
    diag = load_script("scripts/diag_evaluation.py")
    npz = tmp_path / "pinch.npz"
    out = diag.main(["pinch", "--episodes", "2", "--worlds", "2", "--seconds", "6", "--npz", str(npz), "--json", str(tmp_path / "p.json")])
    episodes = out["per_episode"]
    assert len(episodes) == 2 and out["robots"] == 2
    assert out["held_steps"] == sum(e["held_steps"] for e in episodes) > 0  # the reference lifts the box by 6 s
    releases = sum(e.get("release_steps", 0) for e in episodes)
    assert out["release_share"] == round(releases / out["held_steps"], 4)
    shares = [v for group in out["foot_up_share_per_robot"].values() for robot in group.values() for v in robot.values()]
    assert len(shares) == 2 * 2 * 4 and all(0.0 <= v <= 1.0 for v in shares)
    arrays = np.load(npz)
    steps = arrays["normal_force"].shape[0]
    assert arrays["normal_force"].shape == (steps, 2, 2) and arrays["foot_height"].shape == (steps, 2, 2, 4)
    assert steps == round(6 / 0.02)
    # Standing, every foot is down at the start: the foot spheres' centres sit at about their radius.
    assert np.all(arrays["foot_height"][0] < diag.FOOT_UP)
    assert np.all(arrays["foot_height"][0] > 0.0)


def test_reference_gains_reach_the_evaluation_config_for_the_reference_only():
    from decplm.errors import DecplmError

    diag = load_script("scripts/diag_evaluation.py")
    seen = {}

    def record(args):
        _, config = diag._evaluation(args)
        seen.update(gain=config.arm_reference_base_hold_gain, feedforward=config.arm_reference_feedforward,
                    tangential=config.arm_reference_tangential_hold_gain)
        return {}

    diag.pinch = record
    diag.main(["pinch", "--feedforward", "0.25", "--base-hold-gain", "0.5", "--tangential-hold-gain", "2"])
    assert seen == {"gain": 0.5, "feedforward": 0.25, "tangential": 2.0}
    diag.main(["pinch"])
    assert seen == {"gain": 3.0, "feedforward": 0.0, "tangential": 0.0}  # the shipped reference
    with pytest.raises(DecplmError, match="trained with"):
        diag.main(["pinch", "--policy", "scripted", "--base-hold-gain", "0"])
    with pytest.raises(DecplmError, match="--reference-feedforward must be a finite number"):
        diag.main(["pinch", "--feedforward", "nan"])
    with pytest.raises(DecplmError, match="--reference-tangential-hold-gain must be a finite number"):
        diag.main(["pinch", "--tangential-hold-gain", "-0.5"])


def test_the_pinch_load_low_level_holds_the_box_without_the_base_hold_and_the_shipped_one_cannot():
    """``locomotion_pinch.pt`` leans into the pinch's load by itself, so the reference lifts and holds with its base hold
    off; on the shipped low level, which needs the hold to walk back against the pads' push, the box drops
    (``docs/results/loco_pinch_load.md``)."""
    diag = load_script("scripts/diag_evaluation.py")
    policies = Path(__file__).resolve().parent.parent / "assets" / "policies"
    run = ["pinch", "--episodes", "2", "--worlds", "2", "--seconds", "6", "--contact-height", "0.44", "--base-hold-gain", "0"]
    pinch = diag.main([*run, "--low-level", str(policies / "locomotion_pinch.pt")])
    assert pinch["drop_rate"] == 0.0 and pinch["height_error"] < 0.05 and pinch["release_share"] < 0.02
    assert all(e["held_steps"] > 100 for e in pinch["per_episode"])
    shipped = diag.main([*run, "--low-level", str(policies / "locomotion.pt")])
    assert shipped["drop_rate"] == 100.0 and shipped["height_error"] > 0.1


def test_release_time_is_when_a_pad_that_held_first_lets_go():
    diag = load_script("scripts/diag_evaluation.py")
    time = np.arange(8) * 0.5
    assert diag._release_time(time, np.array([0.0, 5.0, 6.0, 0.5, 7.0, 0.0, 0.0, 0.0])) == 1.5  # the first let-go
    assert diag._release_time(time, np.array([0.0, 5.0, 6.0, 7.0, 7.0, 8.0, 8.0, 8.0])) is None  # pressed to the end
    assert diag._release_time(time, np.zeros(8)) is None  # never pressed
    # A first touch that bounces off is not a release: held 1 s on end before it lets go at 3 s.
    bounce = np.array([5.0, 0.0, 5.0, 5.0, 5.0, 5.0, 0.0, 5.0])
    assert diag._release_time(time, bounce, held=1.0) == 3.0
    assert diag._release_time(time, bounce, held=0.5) == 0.5


def test_tracking_fits_what_the_payload_does_against_its_commands():
    """``tracking``: the reference's zero action stands still, so whatever it is commanded its payload neither turns
    nor walks: gains near 0, and one row per episode that reached the move."""
    diag = load_script("scripts/diag_evaluation.py")
    out = diag.main(["tracking", "--episodes", "3", "--worlds", "3", "--seconds", "7"])
    assert out["episodes_in_the_move"] == len(out["per_episode"]) == 3 and out["move_window"] == [5.0, 14.0]
    commanded = [e["yaw_rate_commanded"] for e in out["per_episode"]]
    assert max(commanded) - min(commanded) > 0.1 and all(abs(c) <= 0.4 for c in commanded)  # U(-0.4, 0.4)
    assert all(abs(e["yaw_rate"]) < 0.1 and e["speed"] < 0.1 for e in out["per_episode"])
    assert abs(out["yaw_rate"]["gain"]) < 0.3 and abs(out["speed"]["gain"]) < 0.3


def test_held_arm_policy_freezes_or_zeroes_the_arm_actions_only_from_its_start():
    """``armhold``'s wrapper: before ``start`` the policy's actions pass; from it ``freeze`` repeats each world's
    first held arm action (entries 0-5) and ``zero`` writes zeros, the base command (6-8) stays the policy's, and a world whose
    episode starts again lets its frozen value go."""
    import warp as wp

    diag = load_script("scripts/diag_evaluation.py")
    W, R = 2, 2

    class Env:
        def __init__(self):
            self.actions = wp.zeros((W, R, 9), dtype=float, device="cpu")
            self.episode_time = wp.zeros(W, dtype=float, device="cpu")

    class Counting:
        """Writes the step count into every entry: a fresh value each call."""

        name = "counting"

        def __init__(self):
            self.calls = 0

        def bind(self, env):
            pass

        def reset(self, env):
            pass

        def act(self, env):
            self.calls += 1
            env.actions.fill_(float(self.calls))

    with pytest.raises(ValueError, match="freeze, zero or off"):
        diag.HeldArmPolicy(Counting(), 5.0, "hold")
    env = Env()
    held = diag.HeldArmPolicy(Counting(), 5.0, "freeze")
    held.bind(env)
    assert "freeze from 5 s" in held.name
    times = [4.98, 5.0, 5.02, 5.04]
    seen = []
    for k, t in enumerate(times):
        clock = np.array([t, t if k < 3 else 0.02], dtype=np.float32)  # world 1 starts a new episode at the last step
        env.episode_time.assign(clock)
        held.act(env)
        seen.append(env.actions.numpy().copy())
    seen = np.stack(seen)  # (step, world, robot, action)
    assert np.all(seen[0] == 1.0)  # before the hold: the policy's own
    assert np.all(seen[1:, 0, :, :6] == 2.0)  # world 0 keeps its value at 5 s
    assert np.all(seen[1:3, 1, :, :6] == 2.0)
    assert np.all(seen[3, 1] == 4.0)  # world 1's new episode: the policy's own again
    assert np.all(seen[:, :, :, 6:] == np.arange(1, 5, dtype=np.float32)[:, None, None, None])  # base commands pass
    # A world that holds again freezes its new value, not the old one.
    env.episode_time.assign(np.array([5.06, 5.0], dtype=np.float32))
    held.act(env)
    now = env.actions.numpy()
    assert np.all(now[0, :, :6] == 2.0) and np.all(now[1, :, :6] == 5.0)

    zero = diag.HeldArmPolicy(Counting(), 5.0, "zero")
    zero.bind(env)
    env.episode_time.assign(np.array([4.0, 6.0], dtype=np.float32))
    zero.act(env)
    now = env.actions.numpy()
    assert np.all(now[0] == 1.0) and np.all(now[1, :, 6:] == 1.0) and np.all(now[1, :, :6] == 0.0)

    off = diag.HeldArmPolicy(Counting(), 5.0, "off")
    off.bind(env)
    off.act(env)
    assert np.all(env.actions.numpy() == 1.0)


def test_drop_rate_by_command_splits_the_moved_episodes_at_each_median():
    diag = load_script("scripts/diag_evaluation.py")
    episodes = [  # the fast sideways ones drop; one ends before the move and counts in no half
        {"outcome": "held", "move_command": [0.1, 0.0, 0.3]},
        {"outcome": "held", "move_command": [-0.2, 0.1, -0.3]},
        {"outcome": "dropped", "move_command": [0.1, 0.4, 0.3]},
        {"outcome": "dropped", "move_command": [0.2, -0.3, -0.3]},
        {"outcome": "never lifted", "move_command": None},
    ]
    out = diag.drop_rate_by_command(episodes)
    assert out["v_y"] == {"median": 0.2, "drop_rate_low": 0.0, "drop_rate_high": 100.0, "episodes_low": 2, "episodes_high": 2}
    assert out["w_z"]["median"] == 0.3 and out["w_z"]["drop_rate_low"] == 50.0 and out["w_z"]["episodes_high"] == 0
    assert out["w_z"]["drop_rate_high"] is None
    assert out["v_x"]["episodes_low"] + out["v_x"]["episodes_high"] == 4
    assert diag.drop_rate_by_command(episodes[-1:]) == {}
