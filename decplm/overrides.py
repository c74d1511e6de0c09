"""Nested overrides of frozen config dataclasses from JSON-style dicts (``{"rewards": {"termination": {"weight": 50}}}``)."""

from __future__ import annotations

from dataclasses import fields, is_dataclass, replace
from typing import Any

from decplm.errors import DecplmError


def apply_overrides(config: Any, overrides: dict[str, Any], where: str = "config") -> Any:
    """``config`` with the fields named in ``overrides`` replaced, recursing into nested dataclasses.

    Lists become tuples unless the field holds a list. ``where`` names the dict in error messages.

    Raises:
        DecplmError: a key names no field (the message lists the valid ones), or a dataclass field is given a
            non-dict.
    """
    if not overrides:
        return config
    names = {f.name for f in fields(config)}
    changes = {}
    for key, value in overrides.items():
        if key not in names:
            raise DecplmError(f"{where}.{key}: {type(config).__name__} has no such field (fields: {', '.join(sorted(names))})")
        current = getattr(config, key)
        if is_dataclass(current):
            if not isinstance(value, dict):
                raise DecplmError(f"{where}.{key}: expected a dict of {type(current).__name__} fields, got {value!r}")
            value = apply_overrides(current, value, f"{where}.{key}")
        elif isinstance(value, list) and not isinstance(current, list):
            value = tuple(value)  # JSON has no tuples; frozen configs hold tuples (also where a float may be one)
        changes[key] = value
    return replace(config, **changes)
