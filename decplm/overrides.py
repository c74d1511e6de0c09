"""Nested overrides of frozen config dataclasses from JSON-style dicts (``{"rewards": {"termination": {"weight": 50}}}``),
and the override files ``decplm train`` and ``decplm eval locomotion`` read from environment variables."""

from __future__ import annotations

import json
import os
from dataclasses import fields, is_dataclass, replace
from pathlib import Path
from typing import Any

from decplm.errors import DecplmError

LOCOMOTION_CONFIG_ENV = "DECPLM_LOCOMOTION_CONFIG"
"""Environment variable naming a JSON file of overrides ``{"env": {...}, "runner": {...}}`` for
``decplm train locomotion`` (e.g. a short rollout for smoke tests: ``{"runner": {"steps_per_env": 4}}``) and
``{"env": {...}}`` for ``decplm eval locomotion``."""
LOCOMOTION_OVERRIDE_KEYS = ("env", "runner", "eval_episode_length")
"""What a ``DECPLM_LOCOMOTION_CONFIG`` file may hold: ``LocomotionEnvConfig`` and ``RunnerConfig`` fields (nested
dicts), and the episode length [s] of ``decplm eval locomotion``."""
EVAL_EPISODE_LENGTH_ENV = "DECPLM_EVAL_EPISODE_LENGTH"
"""Environment variable overriding the 14 s episode length of ``eval plm``, ``sweep`` and ``demo`` [s]: for smoke
tests only (the protocol's metrics windows are clipped to it)."""
PLM_CONFIG_ENV = "DECPLM_PLM_CONFIG"
"""Environment variable naming a JSON file of overrides of :class:`decplm.train.plm.PLMTrainingConfig` for
``decplm train plm`` (e.g. a short rollout for smoke tests: ``{"runner": {"steps_per_env": 4}}``)."""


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


def json_option(text: str | None, flag: str, what: str, known: tuple[str, ...] | list[str]) -> dict[str, Any]:
    """A command-line option's JSON object of ``what`` (``--solver``'s SolverConfig fields, ``--arm-reference``'s
    arm-reference fields), its keys among ``known``; ``{}`` for None or an empty string. The values are the caller's to
    check.

    Raises:
        DecplmError: ``text`` is not JSON, or not an object whose keys are all in ``known`` (the message lists them).
    """
    if not text:
        return {}
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DecplmError(f"{flag} is not JSON: {exc}") from exc
    if not isinstance(data, dict) or set(data) - set(known):
        raise DecplmError(f"{flag} takes an object of {what} ({', '.join(known)}); got {text}")
    return data


def merge_dicts(base: dict, overrides: dict) -> dict:
    """``base`` with ``overrides`` over it, merged key by key where both hold a dict (neither is changed)."""
    merged = dict(base)
    for key, value in overrides.items():
        merged[key] = merge_dicts(merged[key], value) if isinstance(value, dict) and isinstance(merged.get(key), dict) else value
    return merged


def read_overrides_file(variable: str) -> Any:
    """The JSON in the file the environment variable ``variable`` names, as read (``{}`` where it is unset or empty).

    Raises:
        DecplmError: the file cannot be read or is not JSON (the message names the variable and the file).
    """
    path = os.environ.get(variable)
    if not path:
        return {}
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise DecplmError(f"cannot read {variable}={path}: {exc}") from exc


def locomotion_overrides() -> dict[str, Any]:
    """The ``DECPLM_LOCOMOTION_CONFIG`` file's overrides (``{}`` without one), its keys checked against
    :data:`LOCOMOTION_OVERRIDE_KEYS`.

    Raises:
        DecplmError: the file cannot be read, or is not a dict of those keys.
    """
    overrides = read_overrides_file(LOCOMOTION_CONFIG_ENV)
    unknown = sorted(set(overrides) - set(LOCOMOTION_OVERRIDE_KEYS)) if isinstance(overrides, dict) else None
    if unknown is None or unknown:
        raise DecplmError(
            f"{LOCOMOTION_CONFIG_ENV}={os.environ[LOCOMOTION_CONFIG_ENV]}: expected a dict of "
            f"{', '.join(LOCOMOTION_OVERRIDE_KEYS)}, got {unknown or overrides!r}"
        )
    return overrides


def eval_episode_length(default: float | None = None) -> float | None:
    """The episode length [s] ``DECPLM_EVAL_EPISODE_LENGTH`` sets, else ``default``."""
    text = os.environ.get(EVAL_EPISODE_LENGTH_ENV)
    return float(text) if text else default
