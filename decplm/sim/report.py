"""Sweep results beside the paper's: its team-size and mass figures with our curves, its out-of-distribution table with
our rows, and a page that says, number by number, where we match, beat or trail it.

The input is one or more CSVs of ``decplm sweep`` (:mod:`decplm.sim.sweep`); each row's ``policy`` (the NAME of
``--policy NAME=POLICY``) is a variant, drawn as its own curve. The paper's numbers come from
``decplm/data/paper_results.json`` (:func:`paper_results`), each with where in the paper it is stated; a policy whose
label names one of the paper's methods (``const+,cf_init``, ``decPLM_3r(const+,cf+)``, ...) is compared with that
method, any other with the paper's default (``decPLM(const+, cf+)``).

How a comparison reads: every metric is lower-is-better. Ours matches a number of the paper's when it rounds to it
(within half a unit of the last digit the paper prints), beats it when lower, trails it when higher, by the
difference shown. The paper's "less than 1 %" is met by anything below 1 and trailed by the excess otherwise.
"""

from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path

from decplm.errors import DecplmError
from decplm.sim.sweep import METRICS, PAPER_SWEEP_PARTS, SWEEP_PARTS

METRIC_LABELS = dict(METRICS)
METRIC_NAMES = tuple(name for name, _ in METRICS)
REQUIRED_COLUMNS = ("part", "policy", "payload", "robots", "mass", "episodes", *METRIC_NAMES)
"""The columns of a sweep CSV the report reads (:data:`decplm.sim.sweep.COLUMNS` has more)."""
RELATIONS = ("stated", "about", "below")
"""How the paper states a number: as is, as approximate ("~5 %") or as an upper bound ("less than 1 %")."""
TABLE_DECIMALS = {"lin_vel_error": 3, "ang_vel_error": 3, "height_error": 3, "drop_rate": 1, "fall_rate": 1}
"""Decimals of the paper's out-of-distribution table, which our rows in it use too."""
OOD_HEADER = (
    "| Scene | Robots | Method | Linear vel. error [m/s] | Ang. vel. error [rad/s] | Height error [m] "
    "| Payload dropped [%] | Robot falling [%] |\n"
    "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: |\n"
)


# ----------------------------------------------------------------------------------------------------
# the paper's numbers
# ----------------------------------------------------------------------------------------------------


@lru_cache(maxsize=1)
def paper_results() -> dict:
    """The paper's stated numbers (``decplm/data/paper_results.json``), checked by :func:`check_paper_results`."""
    data = json.loads(resources.files("decplm").joinpath("data/paper_results.json").read_text())
    check_paper_results(data)
    return data


def decimals(text: str) -> int:
    """Decimals of a number as the paper prints it: ``"0.103"`` -> 3, ``"18"`` -> 0."""
    return len(text.partition(".")[2])


def check_paper_results(data: dict) -> None:
    """Check the paper data's shape: every value a decimal number as printed, every metric and method known, every
    entry quoting its source, and every value inside its quote.

    Raises:
        DecplmError: the first thing that is not so, named.
    """
    def fail(what: str) -> None:
        raise DecplmError(f"paper results: {what}")

    metrics = set(data["metrics"])
    if metrics != set(METRIC_NAMES) or set(data["lower_is_better"]) != metrics:
        fail(f"metrics {sorted(metrics)} are not the sweep's {sorted(METRIC_NAMES)}")
    methods = {m["name"] for m in data["methods"]}
    if data["default_method"]["name"] not in methods:
        fail(f"default method {data['default_method']['name']!r} is not one of the methods")
    aliases = [a for m in data["methods"] for a in {normalized_label(a) for a in (m["name"], *m["aliases"])}]
    if len(aliases) != len(set(aliases)):
        fail("two methods share a name or alias")

    def number(text: str, where: str) -> float:
        try:
            value = float(text)
        except (TypeError, ValueError):
            fail(f"{where}: {text!r} is not a number as printed")
        if not isinstance(text, str) or not math.isfinite(value):
            fail(f"{where}: {text!r} is not a number as printed")
        return value

    if not _in_quote(str(data["episodes"]["value"]), data["episodes"]["tex"]):
        fail(f"episodes {data['episodes']['value']} is not in its quote")
    table = data["ood_table"]
    scenes = {s["payload"]: s for s in table["scenes"]}
    for scene in table["scenes"]:
        number(scene["mass"], f"scene {scene['payload']}")
        if f"{scene['mass']} kg, {scene['robots']} robots" not in scene["tex"]:
            fail(f"scene {scene['payload']}: its mass and team size are not in its quote")
    for row in table["rows"]:
        where = f"table row {row['payload']} / {row['method']}"
        if row["payload"] not in scenes or row["method"] not in methods:
            fail(f"{where}: unknown scene or method")
        if list(row["values"]) != list(METRIC_NAMES):
            fail(f"{where}: values are not the metrics {', '.join(METRIC_NAMES)} in order")
        for metric, text in row["values"].items():
            number(text, where)
            if decimals(text) != TABLE_DECIMALS[metric]:
                fail(f"{where}: {metric} {text!r} is not printed to the table's {TABLE_DECIMALS[metric]} decimals")
        if " & ".join(row["values"].values()) not in row["tex"]:
            fail(f"{where}: its values are not its quote's")
    for part, x_key in (("team_size", "robots"), ("mass", "mass")):
        for point in data[part]["points"]:
            where = f"{part} point {point}"
            if point["metric"] not in metrics or point["relation"] not in RELATIONS:
                fail(f"{where}: unknown metric or relation")
            if point.get("method") is not None and point["method"] not in methods:
                fail(f"{where}: unknown method")
            number(point["value"], where)
            tex = data[part]["tex"]
            if not (_in_quote(point["value"], tex) and _in_quote(str(point[x_key]), tex)):
                fail(f"{where}: its value or its {x_key} is not in the quote")
            said = {"stated": "", "about": "~", "below": "less than "}[point["relation"]]
            if point["relation"] != "stated" and not _in_quote(point["value"], tex, said):
                fail(f"{where}: the quote does not say {said!r} before {point['value']}")


def _in_quote(number: str, tex: str, before: str = "") -> bool:
    """Whether ``tex`` holds ``number`` as a whole number (not inside another: ``5`` is not in ``15`` or ``0.5``),
    right after ``before``."""
    return re.search(rf"(?<![\d.]){re.escape(before + number)}(?![\d]|\.\d)", tex) is not None


def normalized_label(label: str) -> str:
    """A policy label or method name as compared: lower case, no spaces, the minus sign as ``-``."""
    return "".join(label.lower().replace("\u2212", "-").split())


def paper_method(policy: str) -> str | None:
    """The paper's method a policy label names (its name or an alias, :func:`normalized_label`), or None."""
    wanted = normalized_label(policy)
    for method in paper_results()["methods"]:
        if wanted in {normalized_label(a) for a in (method["name"], *method["aliases"])}:
            return method["name"]
    return None


def compared_method(policy: str) -> str:
    """The paper's method a policy is compared with: the one its label names, else the default."""
    return paper_method(policy) or paper_results()["default_method"]["name"]


# ----------------------------------------------------------------------------------------------------
# our rows
# ----------------------------------------------------------------------------------------------------


def read_report_rows(csv_paths: list[str | Path]) -> list[dict]:
    """The rows of one or more sweep CSVs, numbers parsed, each with its ``source`` file.

    Raises:
        DecplmError: a file missing or not a CSV of ``decplm sweep`` (a needed column missing, a number that is not
            one, an unknown part), no rows at all, or two rows of the same policy and configuration.
    """
    if not csv_paths:
        raise DecplmError("report: no sweep CSV given")
    rows: list[dict] = []
    seen: dict[tuple, dict] = {}
    for csv_path in map(Path, csv_paths):
        if not csv_path.is_file():
            raise DecplmError(f"report: no sweep CSV at {csv_path}")
        try:
            with open(csv_path, newline="") as file:
                reader = csv.DictReader(file)
                header, table = reader.fieldnames or [], list(reader)
        except (UnicodeDecodeError, csv.Error) as error:
            raise DecplmError(f"report: {csv_path} is not a CSV ({error})") from None
        missing = [c for c in REQUIRED_COLUMNS if c not in header]
        if missing:
            plural = "s" * (len(missing) > 1)
            raise DecplmError(f"report: {csv_path} is not a sweep CSV: it lacks the column{plural} {', '.join(missing)}")
        for line, raw in enumerate(table, start=2):
            row = _parse_row(raw, f"{csv_path}:{line}")
            row["source"] = str(csv_path)
            key = (row["part"], row["policy"], row["payload"], row["robots"], row["mass"])
            if key in seen:
                first = seen[key]
                raise DecplmError(
                    f"report: two {row['part']} rows of policy {row['policy']!r} on the {row['payload']} with "
                    f"{row['robots']} robots at {row['mass']:g} kg ({first['source']}, {first['episodes']} "
                    f"episodes; {csv_path}:{line}, {row['episodes']} episodes): keep one, or give them different "
                    "policy names"
                )
            seen[key] = row
            rows.append(row)
    if not rows:
        raise DecplmError(f"report: no rows in {', '.join(map(str, csv_paths))}")
    return rows


def _parse_row(raw: dict, where: str) -> dict:
    if raw["part"] not in SWEEP_PARTS:
        raise DecplmError(f"report: {where}: unknown part {raw['part']!r} (a sweep's are {', '.join(SWEEP_PARTS)})")
    row = {"part": raw["part"], "policy": raw["policy"], "payload": raw["payload"]}
    for key, kind in (("robots", int), ("episodes", int), ("mass", float), *((m, float) for m in METRIC_NAMES)):
        text = (raw[key] or "").strip()
        try:
            row[key] = math.nan if kind is float and text in ("", "nan") else kind(text)
        except ValueError:
            raise DecplmError(f"report: {where}: {key} is {text!r}, not a number") from None
    if not row["policy"]:
        raise DecplmError(f"report: {where}: the row names no policy")
    return row


# ----------------------------------------------------------------------------------------------------
# comparisons
# ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Comparison:
    """One of our numbers against one the paper states."""

    policy: str
    """Our policy (variant) label."""
    payload: str
    robots: int
    mass: float
    """Payload mass [kg] of our row."""
    episodes: int
    """Episodes behind our number."""
    method: str
    """The paper's method it is compared with ("not stated" where the paper does not say)."""
    metric: str
    """A key of :data:`decplm.sim.sweep.METRICS`."""
    ours: float
    paper: str
    """The paper's number as printed."""
    relation: str = "stated"
    """One of :data:`RELATIONS`."""

    @property
    def paper_text(self) -> str:
        return {"stated": self.paper, "about": f"~{self.paper}", "below": f"< {self.paper}"}[self.relation]

    @property
    def digits(self) -> int:
        """Decimals ours and the difference are shown with: the paper's, or the table's where those are more."""
        return max(decimals(self.paper), TABLE_DECIMALS[self.metric])

    @property
    def ours_text(self) -> str:
        return "—" if math.isnan(self.ours) else f"{self.ours:.{self.digits}f}"

    @property
    def delta(self) -> float | None:
        """Ours minus the paper's; None where ours is not measured or meets the paper's bound."""
        if math.isnan(self.ours) or (self.relation == "below" and self.ours < float(self.paper)):
            return None
        return self.ours - float(self.paper)

    @property
    def delta_text(self) -> str:
        if self.delta is None:
            return "—"
        text = f"{self.delta:+.{self.digits}f}"
        return text[1:] if float(text) == 0 else text

    @property
    def result(self) -> str:
        """``beats``, ``matches`` or ``trails`` (lower is better; a match rounds to the paper's number, within half a
        unit of its last printed digit), ``matches (below X)`` for a bound met, or ``not measured``."""
        if math.isnan(self.ours):
            return "not measured"
        if self.relation == "below":
            return f"matches (below {self.paper})" if self.ours < float(self.paper) else "trails"
        if abs(self.delta) < 0.5 * 10.0 ** -decimals(self.paper):
            return "matches"
        return "beats" if self.delta < 0 else "trails"


def _same_mass(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-9)


def team_comparisons(rows: list[dict]) -> list[Comparison]:
    """Each policy's team rows on the paper's box (2 kg) at the team sizes the paper's text gives a number for."""
    stated = paper_results()["team_size"]
    mass = float(stated["mass"])
    out = []
    for row in sorted(_part(rows, "team"), key=lambda r: (r["policy"], r["robots"])):
        if row["payload"] != stated["payload"] or not _same_mass(row["mass"], mass):
            continue
        for point in stated["points"]:
            if point["robots"] == row["robots"]:
                out.append(Comparison(row["policy"], row["payload"], row["robots"], row["mass"], row["episodes"],
                                      "not stated", point["metric"], row[point["metric"]], point["value"],
                                      point["relation"]))
    return out


def mass_comparisons(rows: list[dict]) -> list[Comparison]:
    """Each policy's mass rows on the box at the masses the paper's text gives numbers for, against the paper's method
    for that policy (:func:`compared_method`; none where the paper states no mass figure for that method)."""
    stated = paper_results()["mass"]
    out = []
    for row in sorted(_part(rows, "mass"), key=lambda r: (r["policy"], r["robots"], r["mass"])):
        if row["payload"] != stated["payload"]:
            continue
        method = compared_method(row["policy"])
        for point in stated["points"]:
            if point["method"] == method and _same_mass(row["mass"], float(point["mass"])):
                out.append(Comparison(row["policy"], row["payload"], row["robots"], row["mass"], row["episodes"],
                                      method, point["metric"], row[point["metric"]], point["value"], point["relation"]))
    return out


def ood_comparisons(rows: list[dict]) -> list[Comparison]:
    """Each policy's out-of-distribution rows on the paper's scenes (payload, team size and mass as the paper's),
    metric by metric, against the paper's row of the policy's method (:func:`compared_method`)."""
    table = paper_results()["ood_table"]
    scenes = {s["payload"]: s for s in table["scenes"]}
    paper_rows = {(r["payload"], r["method"]): r for r in table["rows"]}
    out = []
    for row in _ood_rows_in_order(rows):
        scene = scenes.get(row["payload"])
        if scene is None or scene["robots"] != row["robots"] or not _same_mass(row["mass"], float(scene["mass"])):
            continue
        paper_row = paper_rows.get((row["payload"], compared_method(row["policy"])))
        if paper_row is None:
            continue
        for metric, value in paper_row["values"].items():
            out.append(Comparison(row["policy"], row["payload"], row["robots"], row["mass"], row["episodes"],
                                  paper_row["method"], metric, row[metric], value))
    return out


def uncompared(rows: list[dict]) -> list[str]:
    """Why each of our rows that no comparison uses is left out: an out-of-distribution row off the paper's scenes
    (its payload, team size or mass), or a policy whose method the paper gives no row or mass figure for."""
    paper = paper_results()
    scenes = {s["payload"]: s for s in paper["ood_table"]["scenes"]}
    table_methods = {(r["payload"], r["method"]) for r in paper["ood_table"]["rows"]}
    mass_methods = {p["method"] for p in paper["mass"]["points"]}
    notes = []
    for row in _ood_rows_in_order(rows):
        scene, method = scenes.get(row["payload"]), compared_method(row["policy"])
        what = f"{row['policy']} on the {row['payload']} with {row['robots']} robots at {row['mass']:g} kg"
        if scene is None:
            notes.append(f"{what}: the paper has no such payload")
        elif scene["robots"] != row["robots"] or not _same_mass(row["mass"], float(scene["mass"])):
            notes.append(f"{what}: the paper's {row['payload']} is {scene['mass']} kg with {scene['robots']} robots")
        elif (row["payload"], method) not in table_methods:
            notes.append(f"{what}: the paper's table has no {method} row on the {row['payload']}")
    for policy in sorted({r["policy"] for r in _part(rows, "mass")}):
        if compared_method(policy) not in mass_methods:
            notes.append(f"{policy}'s masses: the paper's text states no mass figure for {compared_method(policy)}")
    return notes


def _part(rows: list[dict], part: str) -> list[dict]:
    return [r for r in rows if r["part"] == part]


def _ood_rows_in_order(rows: list[dict]) -> list[dict]:
    order = {s["payload"]: i for i, s in enumerate(paper_results()["ood_table"]["scenes"])}
    return sorted(_part(rows, "ood"), key=lambda r: (order.get(r["payload"], len(order)), r["payload"], r["robots"],
                                                      r["mass"], r["policy"]))


def comparison_markdown(comparisons: list[Comparison], with_method: bool = True) -> str:
    """The comparisons as a Markdown table, one line a number, and a line that counts them by result."""
    if not comparisons:
        return ""
    head = "| policy | payload | robots | mass [kg] | episodes |" + (" paper's method |" if with_method else "")
    rule = "| --- | --- | ---: | ---: | ---: |" + (" --- |" if with_method else "")
    lines = [head + " metric | ours | paper | Δ (ours − paper) | result |", rule + " --- | ---: | ---: | ---: | --- |"]
    for c in comparisons:
        lines.append(f"| {_md(c.policy)} | {_md(c.payload)} | {c.robots} | {c.mass:g} | {c.episodes} |"
                     + (f" {c.method} |" if with_method else "")
                     + f" {METRIC_LABELS[c.metric]} | {c.ours_text} | {c.paper_text} | {c.delta_text} | {c.result} |")
    counts = {word: sum(c.result.startswith(word) for c in comparisons) for word in ("beats", "matches", "trails")}
    unmeasured = sum(c.result == "not measured" for c in comparisons)
    summary = (f"Of {len(comparisons)} numbers, ours beats the paper's in {counts['beats']}, matches it in "
               f"{counts['matches']} and trails it in {counts['trails']}"
               + (f"; {unmeasured} not measured" if unmeasured else "") + ".")
    return "\n".join(lines) + "\n\n" + summary + "\n"


# ----------------------------------------------------------------------------------------------------
# the out-of-distribution table
# ----------------------------------------------------------------------------------------------------


def _md(text: str) -> str:
    """A label as a Markdown table cell (a ``|`` in it would end the cell)."""
    return text.replace("|", "\\|")


def _cell(value: float, digits: int) -> str:
    return "—" if math.isnan(value) else f"{value:.{digits}f}"


def ood_table_markdown(rows: list[dict]) -> str:
    """The paper's out-of-distribution table (scene, robots, method, its five metrics at its decimals) with our
    out-of-distribution rows under the paper's rows of their scene; our rows on another team size or mass than the
    paper's scene, or on a payload it does not have, get a group of their own. Our methods read
    ``ours: POLICY (EPISODES episodes[, MASS kg])``."""
    paper = paper_results()
    table = paper["ood_table"]
    groups: dict[tuple[str, int], list[str]] = {}
    scene_mass = {}
    for scene in table["scenes"]:
        groups[(scene["payload"], scene["robots"])] = []
        scene_mass[(scene["payload"], scene["robots"])] = float(scene["mass"])
    for row in table["rows"]:
        robots = next(s["robots"] for s in table["scenes"] if s["payload"] == row["payload"])
        groups[(row["payload"], robots)].append(f"{row['method']} (paper) | " + " | ".join(row["values"].values()))
    for row in _ood_rows_in_order(rows):
        key = (row["payload"], row["robots"])
        mass = "" if key in scene_mass and _same_mass(row["mass"], scene_mass[key]) else f", {row['mass']:g} kg"
        cells = " | ".join(_cell(row[m], TABLE_DECIMALS[m]) for m in METRIC_NAMES)
        groups.setdefault(key, []).append(f"ours: {_md(row['policy'])} ({row['episodes']} episodes{mass}) | {cells}")
    lines = []
    for (payload, robots), methods in groups.items():
        for index, method in enumerate(methods):
            lines.append(f"| {_md(payload) if index == 0 else ''} | {robots if index == 0 else ''} | {method} |")
    return OOD_HEADER + "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------------------
# figures
# ----------------------------------------------------------------------------------------------------


def _curves(part_rows: list[dict], x_key: str, split_key: str) -> dict[str, list[dict]]:
    """Our rows of a part as curves: one a policy, or a policy and ``split_key`` value where the part has several."""
    several = len({r[split_key] for r in part_rows}) > 1
    curves: dict[str, list[dict]] = {}
    for row in sorted(part_rows, key=lambda r: (r["policy"], r[split_key], r[x_key])):
        suffix = (f", N = {row[split_key]}" if split_key == "robots" else f", {row[split_key]:g} kg") if several else ""
        curves.setdefault(row["policy"] + suffix, []).append(row)
    return curves


def _metric_figure(title: str, x_label: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, len(METRICS), figsize=(4.0 * len(METRICS), 3.6))
    for ax, (_, label) in zip(axes, METRICS):
        ax.set_xlabel(x_label)
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3)
    figure.suptitle(title, fontsize=11)
    return figure, dict(zip(METRIC_NAMES, axes))


def save_figure(figure, path: str | Path) -> Path:
    """One legend for the figure on its first panel (the paper's marks are on some panels only), then a PNG."""
    import matplotlib.pyplot as plt

    path = Path(path)
    entries: dict = {}
    for ax in figure.axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            entries.setdefault(label, handle)
    figure.axes[0].legend(list(entries.values()), list(entries), fontsize=7)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path


_MARKERS = {"stated": "x", "about": "x", "below": "v"}


def team_size_figure(rows: list[dict]):
    """The paper's team-size figure: each metric against team size, a curve per policy (:func:`_curves`), with the
    points the paper's text states (black; a downward triangle for "less than"). Returns the matplotlib figure, one
    panel a metric in :data:`METRIC_NAMES` order."""
    stated = paper_results()["team_size"]
    title = f"team sizes on the {stated['payload']}: ours (curves) and the paper's text (black; variant not stated)"
    figure, axes = _metric_figure(title, "team size N")
    for label, curve in _curves(_part(rows, "team"), "robots", "mass").items():
        for metric, ax in axes.items():
            ax.plot([r["robots"] for r in curve], [r[metric] for r in curve], marker="o", label=label)
    for point in stated["points"]:
        ax = axes[point["metric"]]
        relation = {"stated": "", "about": "~", "below": "< "}[point["relation"]]
        ax.plot([point["robots"]], [float(point["value"])], "k" + _MARKERS[point["relation"]], markersize=9,
                label=f"paper text ({'below' if point['relation'] == 'below' else 'stated'})")
        ax.annotate(f"{relation}{point['value']}", (point["robots"], float(point["value"])), textcoords="offset points",
                    xytext=(6, 4), fontsize=8)
    return figure


def mass_figure(rows: list[dict]):
    """The paper's mass figure: each metric against payload mass, a curve per policy (and team size where the rows
    have several), with the points the paper's text states per method (at 15 kg, team size not stated). Returns the
    matplotlib figure, one panel a metric in :data:`METRIC_NAMES` order."""
    stated = paper_results()["mass"]
    masses = ", ".join(dict.fromkeys(p["mass"] for p in stated["points"]))
    title = (f"payload mass on the {stated['payload']}: ours (curves) and the paper's text at {masses} kg (black; "
             "team size not stated)")
    figure, axes = _metric_figure(title, "payload mass [kg]")
    for label, curve in _curves(_part(rows, "mass"), "mass", "robots").items():
        for metric, ax in axes.items():
            ax.plot([r["mass"] for r in curve], [r[metric] for r in curve], marker="o", label=label)
    methods = list(dict.fromkeys(p["method"] for p in stated["points"]))
    for point in stated["points"]:
        marker = "kx" if methods.index(point["method"]) == 0 else "k+"
        axes[point["metric"]].plot([float(point["mass"])], [float(point["value"])], marker, markersize=10,
                                   label=f"paper {point['method']}")
    return figure


# ----------------------------------------------------------------------------------------------------
# the page
# ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Report:
    """What :func:`write_report` wrote and left out."""

    files: tuple[Path, ...]
    """The page (``report.md``) and the figures."""
    skipped: tuple[str, ...]
    """A line per part left out, saying why."""


def write_report(csv_paths: list[str | Path], out_dir: str | Path, parts: tuple[str, ...] | None = None) -> Report:
    """Draw ``team_size.png`` and ``mass.png`` and write ``report.md`` (the out-of-distribution table, the figures
    and every comparison with the paper) from sweep CSVs into ``out_dir``.

    Args:
        csv_paths: CSVs of ``decplm sweep`` (:func:`read_report_rows`).
        out_dir: created if missing.
        parts: the parts to report (default: those the rows have; one without rows is skipped and said so).

    Raises:
        DecplmError: bad CSVs (:func:`read_report_rows`), an unknown part, or a part asked for with no rows.
    """
    rows = read_report_rows(csv_paths)
    for part in parts or ():
        if part not in PAPER_SWEEP_PARTS:
            raise DecplmError(f"report: unknown part {part!r}; choose from the paper's, {', '.join(PAPER_SWEEP_PARTS)}")
        if not _part(rows, part):
            raise DecplmError(f"report: no {part} rows in {', '.join(map(str, csv_paths))}")
    wanted = parts or PAPER_SWEEP_PARTS
    skipped = tuple(f"{part}: no {part} rows in the CSVs" for part in wanted if not _part(rows, part))
    # Parts beyond the paper (a robot lost mid-carry) have nothing of the paper's to stand beside.
    skipped += tuple(f"{part}: beyond the paper, nothing to compare with" for part in SWEEP_PARTS
                     if part not in PAPER_SWEEP_PARTS and _part(rows, part))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paper = paper_results()
    files: list[Path] = []
    sections = [
        "# Sweep results beside the paper's\n",
        (f"Ours: {', '.join(f'`{p}`' for p in csv_paths)}; each policy (variant) a curve or a row. The paper's "
         f"numbers: `decplm/data/paper_results.json`, with where each is stated; its rows are over "
         f"{paper['episodes']['value']} episodes. Every metric is lower-is-better; Δ is ours minus the paper's, and "
         "ours matches a number of the paper's when it rounds to it (within half a unit of the last digit the paper "
         "prints). A policy is compared with the paper's method its label names, any other with "
         f"{paper['default_method']['name']}.\n"),
    ]
    if skipped:
        sections.append("Skipped: " + "; ".join(skipped) + ".\n")

    if "team" in wanted and _part(rows, "team"):
        files.append(save_figure(team_size_figure(rows), out_dir / "team_size.png"))
        stated = paper["team_size"]
        sections += [
            "## Team sizes\n",
            ("The paper's figure is an image; its text states a few points, for its policies trained with 2 robots, "
             f"without naming the variant (source: {stated['source']}).\n"),
            "![team sizes](team_size.png)\n",
            comparison_markdown(team_comparisons(rows), with_method=False)
            or f"None of our team rows is at a team size the text gives a number for, on the {stated['payload']} at "
               f"{stated['mass']} kg.\n",
        ]
    if "mass" in wanted and _part(rows, "mass"):
        files.append(save_figure(mass_figure(rows), out_dir / "mass.png"))
        stated = paper["mass"]
        points = sorted({float(p["mass"]) for p in stated["points"]})
        sections += [
            "## Payload masses\n",
            ("The paper's figure is an image; its text states drop and failure rates at "
             f"{', '.join(f'{m:g}' for m in points)} kg per method, without saying at which team size "
             f"(source: {stated['source']}).\n"),
            "![masses](mass.png)\n",
            comparison_markdown(mass_comparisons(rows))
            or f"None of our mass rows is at {', '.join(f'{m:g}' for m in points)} kg on a policy compared with a "
               "method the text gives mass figures for.\n",
        ]
    if "ood" in wanted and _part(rows, "ood"):
        table = paper["ood_table"]
        sections += [
            "## Out-of-distribution payloads\n",
            f"The paper's table, with our rows under its scenes (source: {table['source']}):\n",
            ood_table_markdown(rows),
            comparison_markdown(ood_comparisons(rows))
            or "None of our out-of-distribution rows is on a scene of the paper (its payload, team size and mass).\n",
        ]
    if notes := uncompared([r for r in rows if r["part"] in wanted]):
        sections += ["## Not compared\n", "\n".join(f"- {note}" for note in notes) + "\n"]
    page = out_dir / "report.md"
    page.write_text("\n".join(sections))
    return Report(files=(page, *files), skipped=skipped)
