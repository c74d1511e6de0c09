"""The low-level locomotion policy's layout: joint and foot counts, the actor and critic observation fields and
their offsets, and the helpers the locomotion kernel families share (:mod:`decplm.kernels.locomotion`)."""

from __future__ import annotations

from dataclasses import fields

import warp as wp

LEG_JOINTS = wp.constant(12)
"""Leg joints per robot (first in the per-robot joint order)."""


ARM_JOINTS = wp.constant(6)
"""Arm joints per robot (after the legs)."""


FEET = wp.constant(4)
"""Feet per robot, FL, FR, RL, RR."""


OBSERVATION_FIELDS: tuple[tuple[str, int], ...] = (
    ("base_lin_vel", 3),
    ("base_ang_vel", 3),
    ("projected_gravity", 3),
    ("velocity_command", 3),
    ("leg_joint_pos", 12),
    ("leg_joint_vel", 12),
    ("last_leg_action", 12),
    ("arm_joint_pos", 6),
)
"""Actor observation terms in concatenation order (name, size)."""


OBSERVATION_SIZE = sum(size for _, size in OBSERVATION_FIELDS)


CRITIC_FIELDS: tuple[tuple[str, int], ...] = (*OBSERVATION_FIELDS, ("base_height", 1), ("foot_contact", 4))
"""Critic observation terms in concatenation order."""


CRITIC_SIZE = sum(size for _, size in CRITIC_FIELDS)


ACTION_SIZE = 12
"""Leg joint targets per robot."""


def _offsets(fields_: tuple[tuple[str, int], ...]) -> dict[str, int]:
    offsets, start = {}, 0
    for name, size in fields_:
        offsets[name] = start
        start += size
    return offsets


_OFFSETS = _offsets(CRITIC_FIELDS)


OFFSET_LIN_VEL = wp.constant(_OFFSETS["base_lin_vel"])


OFFSET_ANG_VEL = wp.constant(_OFFSETS["base_ang_vel"])


OFFSET_GRAVITY = wp.constant(_OFFSETS["projected_gravity"])


OFFSET_COMMAND = wp.constant(_OFFSETS["velocity_command"])


OFFSET_LEG_POS = wp.constant(_OFFSETS["leg_joint_pos"])


OFFSET_LEG_VEL = wp.constant(_OFFSETS["leg_joint_vel"])


OFFSET_LAST_ACTION = wp.constant(_OFFSETS["last_leg_action"])


OFFSET_ARM_POS = wp.constant(_OFFSETS["arm_joint_pos"])


OFFSET_BASE_HEIGHT = wp.constant(_OFFSETS["base_height"])


OFFSET_FOOT_CONTACT = wp.constant(_OFFSETS["foot_contact"])


ACTOR_SIZE_CONST = wp.constant(OBSERVATION_SIZE)


def config_dict(config) -> dict:
    """A frozen config as a JSON-friendly dict (one level)."""
    return {f.name: getattr(config, f.name) for f in fields(config)}


@wp.func
def finite_or_zero(x: float) -> float:
    return wp.where(wp.isfinite(x), x, 0.0)

