"""The layout of one robot's high-level action, named once for the kernels, the environment and the trainer.

A robot's action is ``ACTION_SIZE`` numbers [-]: first ``ARM_ACTION_COUNT`` offsets of its arm joint targets (around
the arm reference pose, scaled by ``PLMEnvConfig.arm_action_scale``), then ``BASE_COMMAND_COUNT`` entries of the base
velocity command for the low-level policy, in the order (v_x, v_y, w_z). Plain Python (no Warp), so the trainer can
read it without importing the simulator; the kernels take it through ``wp.constant``.
"""

from __future__ import annotations

ARM_ACTION_COUNT = 6
"""Arm joint offsets per action, one per arm joint (joints 12..17 of a robot)."""
BASE_COMMAND_COUNT = 3
"""Base command entries per action: (v_x [m/s], v_y [m/s], w_z [rad/s]) before the command limits."""
ACTION_SIZE = ARM_ACTION_COUNT + BASE_COMMAND_COUNT
"""Numbers in one robot's high-level action (9)."""
ARM_ACTIONS = slice(0, ARM_ACTION_COUNT)
"""A robot's action entries that offset its arm joint targets (from the arm reference)."""
BASE_ACTIONS = slice(ARM_ACTION_COUNT, ACTION_SIZE)
"""A robot's action entries that are its base command (v_x, v_y, w_z) for the low level."""


def per_action(arm: float, base: float) -> tuple[float, ...]:
    """One value per action entry: ``arm`` for each arm offset, ``base`` for each base command entry (e.g. an
    exploration noise per action)."""
    return (float(arm),) * ARM_ACTION_COUNT + (float(base),) * BASE_COMMAND_COUNT
