"""The code base keeps its own rules: ruff finds nothing (rules and exceptions in ``pyproject.toml``), and the
layers import one way (STYLE 1: ``train → sim → kernels``; kernels pure Warp and NumPy; torch in ``train`` and
the one bridge)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "decplm"

FORBIDDEN = {
    "kernels": ("torch", "newton", "scipy", "pxr", "decplm.sim", "decplm.train", "decplm.usd"),
    "usd": ("torch", "warp", "newton", "decplm.sim", "decplm.train"),
    "sim": ("torch", "decplm.train"),
    "train": ("warp", "newton", "pxr"),
}
"""Per layer, the modules (and their submodules) its files may not import, at the top or inside a function."""

BASE_FORBIDDEN = ("torch", "warp", "newton", "pxr", "decplm.kernels", "decplm.usd", "decplm.sim", "decplm.train")
"""What the package-level modules (``decplm/*.py`` but the command line, ``cli.py`` and ``__main__.py``) may not
import: they sit below every layer (errors, provenance, config overrides, checkpoint reading), so any layer may use
them."""

ALLOWED = {
    ("sim/torch_bridge.py", "torch"): "the zero-copy bridge: the one file that knows both Newton's arrays and torch",
    ("sim/torch_bridge.py", "decplm.train"): "it implements the trainer's VecEnv contract (decplm.train.env)",
    ("checkpoints.py", "torch"): "reads torch checkpoint files for both sim and train (torch.load inside the function)",
}
"""The exceptions, each with its reason."""


def imported_modules(path: Path) -> set[str]:
    modules = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            modules.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            modules.add(node.module)
        elif isinstance(node, ast.ImportFrom) and node.level > 0:
            package = path.relative_to(ROOT).parent.parts[: len(path.relative_to(ROOT).parent.parts) - node.level + 1]
            modules.add(".".join((*package, node.module or "")).rstrip("."))
    return modules


def layer_violations() -> list[str]:
    found = []
    for layer, forbidden in FORBIDDEN.items():
        for path in sorted((PACKAGE / layer).rglob("*.py")):
            name = path.relative_to(PACKAGE).as_posix()
            for module in sorted(imported_modules(path)):
                for banned in forbidden:
                    if (module == banned or module.startswith(banned + ".")) and (name, banned) not in ALLOWED:
                        found.append(f"decplm/{name} imports {module} (the {layer} layer may not import {banned})")
    for path in sorted(PACKAGE.glob("*.py")):
        if path.name in ("cli.py", "__main__.py"):
            continue
        for module in sorted(imported_modules(path)):
            for banned in BASE_FORBIDDEN:
                if (module == banned or module.startswith(banned + ".")) and (path.name, banned) not in ALLOWED:
                    found.append(f"decplm/{path.name} imports {module} (a package-level module may not import {banned})")
    return found


def test_layers_import_one_way():
    violations = layer_violations()
    assert not violations, "\n".join(violations)


def test_the_layer_check_sees_a_forbidden_import(tmp_path, monkeypatch):
    layer = tmp_path / "decplm" / "kernels"
    layer.mkdir(parents=True)
    (layer / "bad.py").write_text("def f():\n    import torch\n    from ..sim import scene\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", tmp_path / "decplm")
    assert layer_violations() == [
        "decplm/kernels/bad.py imports decplm.sim (the kernels layer may not import decplm.sim)",
        "decplm/kernels/bad.py imports torch (the kernels layer may not import torch)",
    ]


def test_the_layer_check_keeps_checkpoint_reading_below_sim_and_train(tmp_path, monkeypatch):
    """Reading a checkpoint is below both layers: a sim file may not reach into the trainer for it, and the
    package-level reader may import neither layer."""
    (tmp_path / "decplm" / "sim").mkdir(parents=True)
    (tmp_path / "decplm" / "sim" / "low_level.py").write_text("from decplm.train.checkpoint import load_checkpoint\n")
    (tmp_path / "decplm" / "checkpoints.py").write_text("import torch\nfrom decplm.sim import low_level\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", tmp_path / "decplm")
    assert layer_violations() == [
        "decplm/sim/low_level.py imports decplm.train.checkpoint (the sim layer may not import decplm.train)",
        "decplm/checkpoints.py imports decplm.sim (a package-level module may not import decplm.sim)",
    ]


def test_ruff_finds_nothing():
    result = subprocess.run(
        [sys.executable, "-m", "ruff", "check", "--no-cache", "--output-format", "concise", "."],
        cwd=ROOT, capture_output=True, text=True,
    )
    if "No module named ruff" in result.stderr:
        pytest.fail("ruff is not installed: it is one of the test extras (pip install -e '.[test]')")
    assert result.returncode == 0, f"ruff check . found problems:\n{result.stdout}{result.stderr}"
