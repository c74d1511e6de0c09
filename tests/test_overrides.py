"""The override files' helpers (:mod:`decplm.overrides`): merging nested dicts and reading a file an environment
variable names (the commands' use of them: ``test_cli_locomotion.py``, ``test_plm_training_cli.py``)."""

from __future__ import annotations

import re

import pytest

from decplm.errors import DecplmError
from decplm.overrides import merge_dicts, read_overrides_file


def test_merge_dicts_merges_where_both_hold_a_dict_and_changes_neither():
    base = {"rewards": {"lift": 1.0, "drop": -5.0}, "seed": 0, "noise": 0.1}
    overrides = {"rewards": {"drop": -9.0}, "seed": 3, "noise": {"std": 0.2}}
    merged = merge_dicts(base, overrides)
    assert merged == {"rewards": {"lift": 1.0, "drop": -9.0}, "seed": 3, "noise": {"std": 0.2}}
    assert base == {"rewards": {"lift": 1.0, "drop": -5.0}, "seed": 0, "noise": 0.1}
    assert overrides == {"rewards": {"drop": -9.0}, "seed": 3, "noise": {"std": 0.2}}


def test_read_overrides_file_reads_the_named_file_and_names_it_when_it_cannot(tmp_path, monkeypatch):
    monkeypatch.delenv("DECPLM_TEST_OVERRIDES", raising=False)
    assert read_overrides_file("DECPLM_TEST_OVERRIDES") == {}
    good = tmp_path / "good.json"
    good.write_text('{"runner": {"steps_per_env": 4}}')
    monkeypatch.setenv("DECPLM_TEST_OVERRIDES", str(good))
    assert read_overrides_file("DECPLM_TEST_OVERRIDES") == {"runner": {"steps_per_env": 4}}
    for path, text in ((tmp_path / "bad.json", "{"), (tmp_path / "missing.json", None)):
        if text is not None:
            path.write_text(text)
        monkeypatch.setenv("DECPLM_TEST_OVERRIDES", str(path))
        with pytest.raises(DecplmError, match=re.escape(f"cannot read DECPLM_TEST_OVERRIDES={path}: ")):
            read_overrides_file("DECPLM_TEST_OVERRIDES")
