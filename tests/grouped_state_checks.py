"""The check both environments' grouped state passes (:mod:`decplm.sim.grouped_state`)."""

from __future__ import annotations

from dataclasses import fields

import pytest


def assert_grouped_buffers(env, state_groups: dict[str, type], rebind: tuple[str, str]) -> None:
    """Each group of ``state_groups`` is on ``env`` as its dataclass; every buffer's own name on the env is the same
    array as the group's; rebinding buffer ``rebind[0]`` to buffer ``rebind[1]`` is refused; other names still fail."""
    names = [f.name for cls in state_groups.values() for f in fields(cls)]
    assert len(names) == len(set(names))
    assert type(env).state_groups is state_groups
    for group, cls in state_groups.items():
        assert isinstance(getattr(env, group), cls)
        for f in fields(cls):
            assert getattr(env, f.name) is getattr(getattr(env, group), f.name), f.name
    name, other = rebind
    with pytest.raises(AttributeError, match=f"buffer of env.{type(env)._group_of_buffer[name]}"):
        setattr(env, name, getattr(env, other))
    with pytest.raises(AttributeError, match="no attribute 'no_such_buffer'"):
        env.no_such_buffer  # noqa: B018
