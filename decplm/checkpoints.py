"""Reading checkpoint files: below both :mod:`decplm.sim` (the frozen low level) and :mod:`decplm.train` (resume,
warm starts, export), so neither reaches into the other to open one.

A checkpoint is one ``torch.save`` dict; what it holds is described in :mod:`decplm.train.checkpoint`, which writes
it. This module imports neither the simulator nor the trainer, and imports torch only inside :func:`load_checkpoint`,
so importing it (as :mod:`decplm.sim.low_level` does) pulls in no torch.
"""

from __future__ import annotations

import hashlib
import pickle
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

from decplm.errors import CheckpointMismatchError

if TYPE_CHECKING:
    import torch

FORMAT_VERSION = 1
"""Bumped when the checkpoint dict changes incompatibly."""


def load_checkpoint(path: Path | str, map_location: torch.device | str = "cpu") -> dict[str, Any]:
    """Read a checkpoint written by :func:`decplm.train.checkpoint.save_checkpoint` (tensors moved to
    ``map_location``).

    Raises:
        CheckpointMismatchError: the file is missing, is not a torch file (truncated, or something else), or is
            a torch file of another kind or format version.
    """
    import torch

    path = Path(path)
    if not path.is_file():
        raise CheckpointMismatchError(f"checkpoint {path} does not exist")
    if not zipfile.is_zipfile(path):  # torch.save writes a zip archive; its directory is at the end of the file
        raise CheckpointMismatchError(
            f"{path} is not a readable decplm checkpoint: not the zip archive torch.save writes "
            f"({path.stat().st_size} bytes: another kind of file, or a copy cut short)"
        )
    try:
        checkpoint = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as error:  # weights_only refuses anything but tensors and plain containers
        raise CheckpointMismatchError(
            f"{path} is not a readable decplm checkpoint: it holds Python objects other than tensors, numbers, "
            f"strings, lists and dicts, and decplm loads only those (torch.load with weights_only=True)"
        ) from error
    except Exception as error:  # a damaged archive: RuntimeError, EOFError, ... depending on the damage
        reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise CheckpointMismatchError(f"{path} is not a readable decplm checkpoint ({reason[:200]})") from error
    if not isinstance(checkpoint, dict):
        raise CheckpointMismatchError(f"{path} holds a {type(checkpoint).__name__}, not a decplm checkpoint")
    if checkpoint.get("format_version") != FORMAT_VERSION:
        raise CheckpointMismatchError(
            f"{path}: checkpoint format {checkpoint.get('format_version')}, this decplm reads {FORMAT_VERSION}"
        )
    return checkpoint


def file_sha256(path: str | Path) -> str | None:
    """The SHA-256 of a file, or None where it does not exist."""
    path = Path(path)
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None
