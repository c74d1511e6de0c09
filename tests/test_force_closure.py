"""The force-closure LP accepts graspable contact sets and refuses the rest, saying why."""

from __future__ import annotations

import numpy as np
import pytest

from decplm.errors import DecplmError, ForceClosureError
from decplm.usd.contacts import (
    SQUEEZE_SHARE_FLOOR,
    ForceClosureConfig,
    balanced_squeeze_shares,
    check_force_closure,
    contact_frame_rotation,
    place_contact_frames,
    require_force_closure,
    sample_box_contact_sets,
)
from decplm.usd.payload import make_payload


def test_antipodal_pair_is_accepted_with_the_expected_squeeze():
    positions = [[0.25, 0.0, 0.0], [-0.25, 0.0, 0.0]]
    normals = [[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
    result = check_force_closure(positions, normals, mass=2.0, config=ForceClosureConfig(friction=0.8))
    assert result.feasible, result.reason
    # Weight alone: friction 0.8 on two pads holds 2 kg with N = m g / (2 μ) = 19.62 / 1.6 = 12.26 N per pad.
    np.testing.assert_allclose(result.normal_forces, [2 * 9.81 / (2 * 0.8)] * 2, rtol=1e-6)


@pytest.mark.parametrize("yaw", [0.0, 0.7])
def test_squeeze_shares_balance_the_squeezes_in_the_plane(yaw):
    """Antipodal pads squeeze in full; a pad with no opposite only at the floor; two pads opposite one split the
    squeeze; a pair a few degrees off antipodal still squeezes almost in full (friction as slack). The same whatever
    the team's heading."""
    turn = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])

    def shares(normals, **kwargs):
        return balanced_squeeze_shares(np.asarray(normals, dtype=float) @ turn.T, **kwargs)

    minus_x, plus_x, minus_y, plus_y = [-1.0, 0, 0], [1.0, 0, 0], [0, -1.0, 0], [0, 1.0, 0]
    np.testing.assert_allclose(shares([minus_y, plus_y]), [1.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(shares([minus_y, minus_x, plus_x]), [SQUEEZE_SHARE_FLOOR, 1.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(shares([minus_y, minus_x, plus_x], floor=0.0), [0.0, 1.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(shares([minus_y, minus_x, plus_y, plus_x, plus_x]), [1.0, 1.0, 1.0, 0.5, 0.5], atol=1e-4)
    np.testing.assert_allclose(shares([minus_y, minus_x, plus_y, plus_x]), [1.0] * 4, atol=1e-6)
    # Two pads on one face with only the side pads' friction against them (a 4-robot box set that stalled SLSQP).
    np.testing.assert_allclose(shares([minus_y, minus_y, minus_x, plus_x], floor=0.0), [0.0, 0.0, 1.0, 1.0], atol=1e-4)
    angles = np.deg2rad(np.arange(5) * 72.0)  # five pads evenly round a cylinder balance by themselves
    np.testing.assert_allclose(shares(np.stack([-np.cos(angles), -np.sin(angles), 0 * angles], axis=1)), [1.0] * 5, atol=1e-4)
    off = np.deg2rad(3.0)
    assert np.all(shares([minus_y, [np.sin(off), np.cos(off), 0.0]]) > 0.95)
    np.testing.assert_allclose(shares([minus_y, minus_x], floor=0.0), [0.0, 0.0], atol=1e-6)  # nothing answers either


def test_two_pads_on_the_same_face_are_refused():
    positions = [[0.25, 0.1, 0.0], [0.25, -0.1, 0.0]]
    normals = [[-1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]
    result = check_force_closure(positions, normals, mass=2.0)
    assert not result.feasible and "cannot resist weight" in result.reason
    with pytest.raises(ForceClosureError, match="not force closure"):
        require_force_closure(positions, normals, mass=2.0)


def test_squeeze_limit_makes_heavy_payloads_infeasible():
    positions = [[0.25, 0.0, 0.0], [-0.25, 0.0, 0.0]]
    normals = [[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
    # 50 kg needs 306 N per pad at μ 0.8; a 200 N limit cannot hold it.
    result = check_force_closure(positions, normals, mass=50.0, config=ForceClosureConfig(max_normal_force=200.0))
    assert not result.feasible and "200 N" in result.reason


def test_contact_frame_axes():
    rotation = contact_frame_rotation(np.array([0.0, -1.0, 0.0]))
    np.testing.assert_allclose(rotation[:, 0], [0, -1, 0])
    np.testing.assert_allclose(rotation[:, 2], [0, 0, 1])
    np.testing.assert_allclose(np.cross(rotation[:, 2], rotation[:, 0]), rotation[:, 1])
    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)


def test_random_box_sets_are_force_closure_and_on_faces():
    rng = np.random.default_rng(3)
    size = np.array([1.0, 1.5, 0.7])
    for frames in sample_box_contact_sets(size, robot_count=3, set_count=8, rng=rng):
        assert check_force_closure(frames.positions, frames.normals, mass=2.0).feasible
        # Each contact lies on the face its normal points into.
        for p, n in zip(frames.positions, frames.normals):
            axis = int(np.argmax(np.abs(n)))
            assert p[axis] == pytest.approx(-np.sign(n[axis]) * size[axis] / 2)
            assert np.all(np.abs(p) <= size / 2 + 1e-9)


def test_a_holding_force_limit_keeps_only_sets_that_hold_the_weight_with_it():
    size, config = np.array([0.5, 0.4, 0.7]), ForceClosureConfig(friction=0.6)
    held = sample_box_contact_sets(size, 2, 12, np.random.default_rng(4), mass=2.0, config=config, max_tries=2000, max_holding_force=20.0)
    free = sample_box_contact_sets(size, 2, 12, np.random.default_rng(4), mass=2.0, config=config)
    need = lambda frames: check_force_closure(frames.positions, frames.normals, 2.0, config=config).normal_forces.max()
    assert max(need(frames) for frames in held) <= 20.0
    assert max(need(frames) for frames in free) > 20.0  # without the limit the sampler keeps sets that need more
    # 2 kg on friction 0.6 needs 16.35 N a pad even when the pinch axis passes through the centre of mass.
    with pytest.raises(DecplmError, match="holding 2 kg with at most 15 N a pad"):
        sample_box_contact_sets(size, 2, 1, np.random.default_rng(4), mass=2.0, config=config, max_holding_force=15.0)


@pytest.mark.parametrize("kind,count", [("barrel", 4), ("log", 2), ("couch", 5)])
def test_automatic_placement_is_force_closure(kind, count):
    payload = make_payload(kind)
    frames = place_contact_frames(payload, count)
    com, _ = payload.mass_properties()
    assert check_force_closure(frames.positions, frames.normals, payload.mass, com).feasible


def test_placement_says_why_a_payload_is_out_of_the_pads_reach():
    with pytest.raises(DecplmError, match="this payload is 0.08 m tall: a pad needs a side taller than 10 cm"):
        place_contact_frames(make_payload("box", size=(0.5, 0.5, 0.08)), 2)
    # 0.2 m tall, resting on the ground: its sides, 5 cm clear of the edges, span 0.05-0.15 m, below the reach
    with pytest.raises(DecplmError, match=r"its sides .* span 0.05 to 0.15 m above the ground, the pads reach 0.29 to 0.45 m"):
        place_contact_frames(make_payload("box", size=(0.6, 0.6, 0.2)), 2)


@pytest.mark.parametrize("robots", [8, 10])
def test_a_large_team_is_spaced_around_the_box_pad_by_pad_where_independent_draws_fail(robots):
    """With 8 robots and more, independent draws almost never keep every standoff 0.45 m apart; the sampler then
    places pad after pad. Every set is spaced and holds the weight within the pad-force cap."""
    from decplm.train.plm_task import training_scene_config
    from decplm.usd.scene import resolve_payload

    box = resolve_payload(training_scene_config(robots, "box"))
    size, config = box.bounds[1] - box.bounds[0], ForceClosureConfig(friction=0.6)
    sets = sample_box_contact_sets(size, robots, 3, np.random.default_rng(0), mass=2.0, rest_height=box.rest_height,
                                   config=config, max_tries=200, max_holding_force=20.0)
    for frames in sets:
        standoff = frames.positions[:, :2] - 0.6 * frames.normals[:, :2]
        gaps = np.linalg.norm(standoff[:, None] - standoff[None], axis=-1) + np.eye(robots) * 1e9
        assert gaps.min() >= 0.45
        assert check_force_closure(frames.positions, frames.normals, 2.0, config=config).normal_forces.max() <= 20.0
    with pytest.raises(DecplmError, match=f"no force-closure set of {robots} pads holding 2 kg"):  # independent draws only
        sample_box_contact_sets(size, robots, 3, np.random.default_rng(0), mass=2.0, rest_height=box.rest_height,
                                config=config, max_tries=200, max_holding_force=20.0, pad_by_pad=False)
