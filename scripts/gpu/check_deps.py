"""Check, before a GPU job starts, that this machine holds every package decplm depends on.

The GPU machine comes with torch, numpy and a few more (scipy, tqdm and TensorBoard were there on 2026-12-21); the
physics stack and the rest are staged (``../shared/gpu/stage.sh`` and the extras in ``docs/gpu_runbook.md``). A package left out of the staging fails only where it is first used, deep
into a run: trimesh imports rtree for its first ray cast, minutes after the job started. This reads the
dependencies from ``pyproject.toml`` and names each one missing or outside its range, so the job stops at once.

    python scripts/gpu/check_deps.py [--optional NAME ...]

Exit status 1 when a required package is missing. A version outside pyproject's range is reported and passes
(``--strict`` fails on it too), and so does a missing ``--optional`` one (default: those only ``decplm plot`` and
``decplm export`` use).
"""

from __future__ import annotations

import argparse
import importlib.metadata
import sys
import tomllib
from pathlib import Path

try:
    from packaging.requirements import Requirement
except ImportError:  # a bare machine: pip carries its own copy
    from pip._vendor.packaging.requirements import Requirement

PYPROJECT = Path(__file__).resolve().parents[2] / "pyproject.toml"
OPTIONAL = ("matplotlib", "onnx", "onnxruntime")


def problems(pyproject: Path = PYPROJECT) -> dict[str, str]:
    """{distribution: what is wrong} for each dependency in ``pyproject`` not met on this machine: ``missing ...`` or
    ``VERSION installed, ...``."""
    with pyproject.open("rb") as file:
        requirements = [Requirement(line) for line in tomllib.load(file)["project"]["dependencies"]]
    found = {}
    for requirement in requirements:
        try:
            version = importlib.metadata.version(requirement.name)
        except importlib.metadata.PackageNotFoundError:
            found[requirement.name] = f"missing (pyproject.toml needs {requirement})"
            continue
        if requirement.specifier and not requirement.specifier.contains(version, prereleases=True):
            found[requirement.name] = f"{version} installed, pyproject.toml needs {requirement}"
    return found


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--optional", nargs="*", default=list(OPTIONAL), help="packages whose absence only warns")
    parser.add_argument("--pyproject", type=Path, default=PYPROJECT)
    parser.add_argument("--strict", action="store_true", help="fail on a version outside pyproject's range too")
    args = parser.parse_args(argv)
    optional = {name.lower() for name in args.optional}
    failed = False
    for name, problem in problems(args.pyproject).items():
        fatal = name.lower() not in optional and (args.strict or problem.startswith("missing"))
        failed |= fatal
        print(f"check_deps: {name}: {problem}{'' if fatal else ' (passes here)'}", file=sys.stderr)
    if failed:
        print("check_deps: stage the missing packages (DECPLM_GPU_EXTRA, docs/gpu_runbook.md) before this job",
              file=sys.stderr)
    return int(failed)


if __name__ == "__main__":
    sys.exit(main())
