"""Actions to joint targets and base commands against a NumPy reference written with the named action layout."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from test_kernels_reference import SIZES, from_warp, to_warp

from decplm.kernels import actuation
from decplm.kernels.action_layout import ACTION_SIZE, ARM_ACTION_COUNT, ARM_ACTIONS, BASE_ACTIONS, per_action


def compose_reference(actions, contact, squeezed, lifted, s, f, legs, scale, lower, upper, limits, base_reference):
    """The arm pose blended by the squeeze and lift fractions plus the scaled arm actions, the legs as the low level
    gives them, both clipped to the joint limits; the base command plus its reference, clipped to the limits."""
    s, f = s[:, None, None], f[:, None, None]
    reference = contact + s * (squeezed - contact) + f * (lifted - squeezed)
    arm = reference + scale * actions[..., ARM_ACTIONS]
    targets = np.clip(np.concatenate([legs, arm], axis=-1), lower, upper)
    commands = np.clip(actions[..., BASE_ACTIONS] + base_reference, -np.asarray(limits), np.asarray(limits))
    return targets, commands


def test_the_action_layout_is_arm_offsets_then_the_base_command():
    assert (ARM_ACTIONS.start, ARM_ACTIONS.stop, BASE_ACTIONS.start, BASE_ACTIONS.stop) == (0, ARM_ACTION_COUNT, ARM_ACTION_COUNT, ACTION_SIZE)
    assert BASE_ACTIONS.stop - BASE_ACTIONS.start == 3  # (v_x, v_y, w_z)
    assert per_action(arm=0.1, base=0.05) == (0.1,) * ARM_ACTION_COUNT + (0.05,) * 3


@pytest.mark.parametrize("world_count,robot_count", SIZES)
def test_compose_joint_targets_matches_numpy(device, world_count, robot_count):
    rng = np.random.default_rng(world_count * 7 + robot_count)
    shape = (world_count, robot_count)
    actions = rng.normal(size=(*shape, ACTION_SIZE))
    contact, squeezed, lifted = (rng.normal(scale=0.5, size=(*shape, ARM_ACTION_COUNT)) for _ in range(3))
    s, f = rng.uniform(0, 1, world_count), rng.uniform(0, 1.5, world_count)
    legs = rng.normal(scale=0.5, size=(*shape, 12))
    lower = rng.uniform(-1.5, -0.5, size=(*shape, 18))
    upper = rng.uniform(0.5, 1.5, size=(*shape, 18))
    base_reference = rng.normal(scale=0.3, size=(*shape, 3))
    limits, scale = (0.8, 0.6, 0.9), 0.5
    f32 = lambda a: to_warp(a, float, device)
    targets = wp.zeros((*shape, 18), dtype=float, device=device)
    commands = wp.zeros(shape, dtype=wp.vec3, device=device)
    actuation.compose_joint_targets(
        actions=f32(actions), arm_reference=f32(contact), arm_squeeze_reference=f32(squeezed), arm_lift_reference=f32(lifted),
        squeeze_fraction=f32(s), lift_fraction=f32(f), leg_targets=f32(legs), arm_action_scale=scale, lower=f32(lower),
        upper=f32(upper), base_command_limits=limits, base_reference=to_warp(base_reference, wp.vec3, device),
        joint_targets=targets, base_commands=commands,
    )
    expected_targets, expected_commands = compose_reference(actions, contact, squeezed, lifted, s, f, legs, scale, lower, upper, limits, base_reference)
    np.testing.assert_allclose(from_warp(targets), expected_targets, atol=1e-5)
    np.testing.assert_allclose(from_warp(commands), expected_commands, atol=1e-6)
