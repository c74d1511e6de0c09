"""An env's episodes in progress as host values and back: what :meth:`decplm.sim.plm_env.PLMEnv.state_dict` and
:meth:`decplm.sim.locomotion_env.LocomotionEnv.state_dict` share.

Both save, as parts of one dict (part → name → NumPy array), the buffers of their grouped state that carry from one
step to the next, Newton's joint coordinates and velocities (the bodies are their forward kinematics) and the
MuJoCo-Warp arrays that carry across physics steps (:data:`SOLVER_CARRIED`), beside what is their own; and both
check a state whole (its format, the env it was saved from, every array's shape and dtype) before writing any of it,
so that a refused state changes nothing.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import numpy as np
import warp as wp

from decplm.errors import DecplmError

SOLVER_CARRIED = ("qacc_warmstart", "act", "time")
"""MuJoCo-Warp ``Data`` arrays that carry from one physics step to the next: the solve's warm start, actuator
activations, the clock. The rest of ``Data`` each substep writes from Newton's state and control (``qpos``, ``qvel``,
``ctrl``, the applied forces) or recomputes from them (kinematics, contacts, constraint rows, the mass matrix)."""

Layout = tuple[tuple[int, ...], np.dtype]
"""Shape and dtype of a saved array."""


def host_layout(array: wp.array) -> Layout:
    """Shape and dtype of ``array.numpy()``, without the copy."""
    dtype = array.dtype
    scalar = getattr(dtype, "_wp_scalar_type_", dtype)
    return tuple(array.shape) + tuple(getattr(dtype, "_shape_", ())), np.dtype(wp.dtype_to_numpy(scalar))


def host_copy(array: wp.array) -> np.ndarray:
    """A host copy of ``array`` (it synchronizes)."""
    return np.array(array.numpy(), copy=True)  # on the CPU .numpy() is a view of the live buffer


def carried_arrays(env: Any, unsaved: frozenset[str]) -> dict[str, dict[str, wp.array]]:
    """Part → name → device array of what every grouped env carries across steps: each group of ``env.state_groups``
    with its buffers but ``unsaved`` (part ``"<group>"``), ``"newton"`` (``env.state_0``'s ``joint_q``, ``joint_qd``)
    and ``"solver"`` (:data:`SOLVER_CARRIED` of ``env.solver.mjw_data``)."""
    parts = {
        group: {f.name: getattr(getattr(env, group), f.name) for f in fields(cls) if f.name not in unsaved}
        for group, cls in env.state_groups.items()
    }
    parts["newton"] = {"joint_q": env.state_0.joint_q, "joint_qd": env.state_0.joint_qd}
    parts["solver"] = {name: getattr(env.solver.mjw_data, name) for name in SOLVER_CARRIED}
    return parts


def model_sizes(model: Any) -> dict[str, int]:
    """The sizes of a Newton model a saved state's arrays index into (part of an env's signature)."""
    return {name: int(getattr(model, name)) for name in ("body_count", "shape_count", "joint_coord_count", "joint_dof_count")}


def host_copies(parts: dict[str, dict[str, wp.array]]) -> dict[str, dict[str, np.ndarray]]:
    """:func:`host_copy` of every array of ``parts``, in the same parts."""
    return {part: {name: host_copy(array) for name, array in arrays.items()} for part, arrays in parts.items()}


def assign_arrays(parts: dict[str, dict[str, wp.array]], state: dict[str, Any]) -> None:
    """Write ``state[part][name]`` into each device array of ``parts`` (a state :func:`check_state` accepted)."""
    for part, arrays in parts.items():
        for name, array in arrays.items():
            array.assign(np.ascontiguousarray(state[part][name]))


def array_layouts(parts: dict[str, dict[str, wp.array]]) -> dict[str, Layout]:
    """``"part.name"`` → :func:`host_layout` of every array of ``parts``."""
    return {f"{part}.{name}": host_layout(array) for part, arrays in parts.items() for name, array in arrays.items()}


def check_state(state: Any, *, kind: str, state_format: int, keys: tuple[str, ...], signature: dict[str, Any],
                layouts: dict[str, Layout]) -> list[str]:
    """The ways ``state`` does not fit the env whose ``signature`` and array ``layouts`` (``"part.name"`` → shape and
    dtype) are given, but the env's own checks, which the caller adds before :func:`refuse`.

    Raises:
        DecplmError: at once, where ``state`` is none of this env's states (empty: a checkpoint from before ``kind``
            kept one; another format; ``keys`` missing) or saved from another env (the signature's entries that
            differ, by name: its arrays would only repeat it).
    """
    if isinstance(state, dict) and not state:
        raise DecplmError(f"no env state was saved with these episodes (a checkpoint from before a {kind} kept one)")
    if not isinstance(state, dict) or state.get("format") != state_format:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise DecplmError(f"the env state is of format {found}, this decplm reads format {state_format}")
    missing = [key for key in ("signature", *keys) if key not in state]
    if missing:
        raise DecplmError(f"the env state has no {', '.join(missing)}: it is no {kind} state")
    saved = state["signature"] or {}
    problems = [f"{key}: saved {saved.get(key)!r}, this env has {value!r}" for key, value in signature.items() if saved.get(key) != value]
    refuse(problems)
    for key, (shape, dtype) in layouts.items():
        part, name = key.split(".")
        value = state.get(part, {}).get(name) if isinstance(state.get(part), dict) else None
        value = None if value is None else np.asarray(value)
        if value is None or value.shape != shape or value.dtype != dtype:
            found = "nothing" if value is None else f"{value.dtype} {value.shape}"
            problems.append(f"{key}: saved {found}, this env has {dtype} {shape}")
    return problems


def refuse(problems: list[str]) -> None:
    """Raise :class:`DecplmError` listing ``problems``, where there are any."""
    if problems:
        raise DecplmError("the env state does not fit this env: " + "; ".join(problems))
