"""Errors a user can fix. The CLI prints them as one line and exits non-zero."""

from __future__ import annotations


class DecplmError(Exception):
    """Bad input or an impossible request, with a message that names the problem."""

    exit_code = 2


class ForceClosureError(DecplmError):
    """A contact set that cannot hold the payload (the force-closure LP is infeasible)."""


class UsdFormatError(DecplmError):
    """A USD file that is unreadable or lacks what decplm needs (a rigid body, collision shapes, a mass)."""


class CheckpointMismatchError(DecplmError):
    """A checkpoint made for another observation layout, action layout or config."""


class MeshFormatError(DecplmError):
    """A mesh file that is unreadable or cannot be a payload (no usable faces, an open surface, no volume)."""
