"""What ``decplm bench`` writes: a JSON file of rows, rewritten after every row so that a run cut short keeps what
it measured, and a Markdown table beside it (same name, ``.md``)."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path


def markdown_table(rows: Sequence[dict], keys: Sequence[str]) -> str:
    """``rows`` as a Markdown table of ``keys``: step rates with thousands separators, other floats to 3 decimals,
    mappings (a row's changed solver settings) as compact JSON, lists of numbers (one a part) comma-separated."""
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for row in rows:
        cells = []
        for key in keys:
            value = row.get(key, "")
            if isinstance(value, dict):
                cells.append(json.dumps(value, separators=(",", ":")))
            elif isinstance(value, list) and all(isinstance(item, (int, float)) for item in value):
                cells.append(", ".join(f"{item:.3f}" if isinstance(item, float) else str(item) for item in value))
            elif isinstance(value, float) and "steps_per_s" in key:
                cells.append(f"{value:,.0f}")
            else:
                cells.append(f"{value:.3f}" if isinstance(value, float) else str(value))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def results_writer(json_path: str | Path, markdown: Callable[[list[dict]], str], **meta) -> Callable[[list[dict]], None]:
    """A function that writes ``{"rows": rows, **meta}`` to ``json_path`` and ``markdown(rows)`` beside it; ``meta``
    gains the commit and the installed software (:func:`decplm.provenance.software_versions`)."""
    from decplm.provenance import git_commit, software_versions

    out = Path(json_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"commit": git_commit(), "software": software_versions(), **meta}

    def write(rows: list[dict]) -> None:
        out.write_text(json.dumps({"rows": rows, **meta}, indent=2) + "\n")
        out.with_suffix(".md").write_text(markdown(rows))

    return write
