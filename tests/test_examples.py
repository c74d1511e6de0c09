"""The Python API example runs as the README shows it, and what it prints adds up."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load_example(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_python_api_example_steps_the_environment_and_its_weighted_terms_sum_to_the_reward(tmp_path, capsys):
    result = load_example("python_api").run("cpu", worlds=2, steps=5, work_dir=tmp_path)
    out = capsys.readouterr().out
    assert "policy observation (2, 2, 66), critic (2, 2, 145)" in out
    terms = {name: value for name, value in result.items() if name not in ("mean_reward", "last_reward", "ended")}
    assert "contact" in terms and result["ended"] == 0  # zero action from the contact pose: pads on, nothing ends
    assert sum(terms.values()) == pytest.approx(result["last_reward"], abs=1e-4)
