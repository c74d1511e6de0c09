"""Which code a process runs: the commit recorded in checkpoints, evaluation reports and sweeps."""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path

DIRTY_SUFFIX = "+dirty"
"""What :func:`git_commit` appends to the commit when the package's tracked files differ from it."""


@functools.cache
def git_commit(directory: Path | str | None = None) -> str:
    """``git rev-parse HEAD`` of the repository holding ``directory`` (this package by default), or ``"unknown"``;
    with :data:`DIRTY_SUFFIX` appended (``"<40 hex digits>+dirty"``) when a tracked file under ``directory`` differs
    from that commit, i.e. when the code that runs is not the commit's (an edited working tree copied to another
    machine records it so). Untracked files are not looked at.

    Read once per process and kept: what a process records is the code it loaded, not a commit made while it ran
    (``decplm``'s entry point reads it first thing)."""
    directory = Path(directory) if directory is not None else Path(__file__).resolve().parent

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=directory, capture_output=True, text=True, timeout=10, check=True).stdout

    try:
        commit = git("rev-parse", "HEAD").strip()
        if not commit:
            return "unknown"
        changed = git("status", "--porcelain", "--untracked-files=no", "--", ".").strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return commit + DIRTY_SUFFIX if changed else commit


STACK = ("warp-lang", "newton", "mujoco-warp", "mujoco", "torch", "usd-core", "onnx", "onnxruntime")
"""The installed distributions a result depends on, besides decplm itself."""


def software_versions() -> dict[str, str]:
    """decplm's version and those of :data:`STACK` as installed (from the packages' metadata, nothing imported;
    "not installed" where one is missing): what a result file records beside its commit."""
    from importlib.metadata import PackageNotFoundError, version

    from decplm import __version__

    def installed(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "not installed"

    return {"decplm": __version__, **{name: installed(name) for name in STACK}}
