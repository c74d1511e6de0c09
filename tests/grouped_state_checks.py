"""The checks both environments' grouped state and saved state pass (:mod:`decplm.sim.grouped_state`,
:mod:`decplm.sim.saved_state`)."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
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


def fill_with_junk(array) -> None:
    """NaN into a float array, 1 into an integer one, True into a bool one: values no step leaves behind."""
    kind = array.numpy().dtype.kind
    array.fill_(True if kind == "b" else 1 if kind in "iu" else float("nan"))


def state_bytes(state) -> int:
    """Bytes of the NumPy arrays in a nested dict (an env's saved state)."""
    if isinstance(state, dict):
        return sum(state_bytes(value) for value in state.values())
    return state.nbytes if isinstance(state, np.ndarray) else 0


def assert_same_tensors(got, want, where: str = "") -> None:
    """Every tensor in two nested dicts (and lists) alike, bit for bit; other values equal but a ``token``'s."""
    import torch

    if isinstance(want, dict):
        assert set(got) == set(want), where
        for key, value in want.items():
            assert_same_tensors(got[key], value, f"{where}.{key}")
    elif isinstance(want, (list, tuple)):
        assert len(got) == len(want), where
        for index, value in enumerate(want):
            assert_same_tensors(got[index], value, f"{where}[{index}]")
    elif isinstance(want, torch.Tensor):
        assert torch.equal(got, want), f"{where} differs"
    elif where != ".token":
        assert got == want, where
