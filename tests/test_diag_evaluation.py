"""``scripts/diag_evaluation.py pinch``: the pinch-release report adds up, and keeps its per-step arrays."""

from __future__ import annotations

import numpy as np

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


def test_reference_gains_hold_for_the_run_only(monkeypatch):
    from decplm.kernels import arm_ik

    diag = load_script("scripts/diag_evaluation.py")
    shipped = arm_ik.BASE_FEEDFORWARD, arm_ik.BASE_HOLD_GAIN

    def seen(args):
        diag._evaluation(args)
        return {"feedforward": arm_ik.BASE_FEEDFORWARD, "base_hold_gain": arm_ik.BASE_HOLD_GAIN}

    monkeypatch.setattr(diag, "pinch", seen)
    assert diag.main(["pinch", "--feedforward", "0.25", "--base-hold-gain", "0.5"]) == {"feedforward": 0.25, "base_hold_gain": 0.5}
    assert (arm_ik.BASE_FEEDFORWARD, arm_ik.BASE_HOLD_GAIN) == shipped == (0.0, 3.0)
    assert diag.main(["pinch"]) == {"feedforward": 0.0, "base_hold_gain": 3.0}
