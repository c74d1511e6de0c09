"""Which code a process runs: the commit recorded in checkpoints, evaluation reports and sweeps."""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path


@functools.cache
def git_commit(directory: Path | str | None = None) -> str:
    """``git rev-parse HEAD`` of the repository holding ``directory`` (this package by default), or ``"unknown"``.

    Read once per process and kept: what a process records is the code it loaded, not a commit made while it ran
    (``decplm``'s entry point reads it first thing)."""
    directory = Path(directory) if directory is not None else Path(__file__).resolve().parent
    try:
        result = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=directory, capture_output=True, text=True, timeout=10, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return result.stdout.strip() or "unknown"
