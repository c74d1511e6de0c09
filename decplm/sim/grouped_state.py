"""Environments whose device buffers live in groups (frozen dataclasses of arrays, one per kind of state), each
buffer also readable by its own name on the env: ``env.actions`` is ``env.actuation.actions``.

Controllers, evaluation and scripts read buffers by name; the step's stages read and write them through their groups,
so each stage shows which state it touches. A buffer cannot be rebound by name (the step would keep writing the
array the group holds); assign into it instead (``.assign``, ``wp.copy``).
"""

from __future__ import annotations

from dataclasses import fields
from typing import ClassVar


def group_of_buffer(state_groups: dict[str, type]) -> dict[str, str]:
    """Buffer name → the attribute of the group that holds it; names must be unique across the groups."""
    owner: dict[str, str] = {}
    for group, cls in state_groups.items():
        for field in fields(cls):
            if field.name in owner:
                raise TypeError(f"buffer {field.name!r} is in both {owner[field.name]!r} and {group!r}")
            owner[field.name] = group
    return owner


class GroupedState:
    """Mixin: buffers of the groups in ``state_groups`` (env attribute → dataclass), readable by their own names."""

    state_groups: ClassVar[dict[str, type]] = {}
    _group_of_buffer: ClassVar[dict[str, str]] = {}

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        cls._group_of_buffer = group_of_buffer(cls.state_groups)

    def __getattr__(self, name: str):
        # Called only where ordinary lookup fails: a grouped buffer by its own name.
        group = type(self)._group_of_buffer.get(name)
        if group is None or group not in self.__dict__:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        return getattr(self.__dict__[group], name)

    def __setattr__(self, name: str, value) -> None:
        group = type(self)._group_of_buffer.get(name)
        if group is not None:  # a second array of that name would shadow the one the step writes
            raise AttributeError(f"{name} is a buffer of env.{group}: assign into it (.assign, wp.copy)")
        super().__setattr__(name, value)
