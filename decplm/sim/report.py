"""Sweep results beside the paper's: its team-size and mass figures with our curves, its out-of-distribution table with
our rows, and a page that says, number by number, where we match, beat or trail it; and, where the CSVs have them,
each configuration's mean pad force beside the force friction alone would need to hold the payload.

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
from decplm.sim.sweep import FRICTION_HOLD_COLUMNS, METRICS, PAPER_SWEEP_PARTS, SWEEP_PARTS

METRIC_LABELS = dict(METRICS)
METRIC_NAMES = tuple(name for name, _ in METRICS)
REQUIRED_COLUMNS = ("part", "policy", "payload", "robots", "mass", "episodes", *METRIC_NAMES)
"""The columns of a sweep CSV the report needs (:data:`decplm.sim.sweep.COLUMNS` has more)."""
FORCE_COLUMNS = ("normal_force_mean", *FRICTION_HOLD_COLUMNS)
"""Columns the report reads where a CSV has them (empty or missing: NaN): the mean pad normal force after the lift [N]
(a row without it is left out of the pad forces) and the force friction alone would need
(:data:`decplm.sim.sweep.FRICTION_HOLD_COLUMNS`)."""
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
    for key in FORCE_COLUMNS:
        text = (raw.get(key) or "").strip()
        try:
            row[key] = math.nan if text in ("", "nan") else float(text)
        except ValueError:
            raise DecplmError(f"report: {where}: {key} is {text!r}, not a number") from None
    text = (raw.get("robot_loss_time") or "").strip()
    try:
        row["robot_loss_time"] = math.nan if text in ("", "nan") else float(text)
    except ValueError:
        raise DecplmError(f"report: {where}: robot_loss_time is {text!r}, not a number") from None
    text = (raw.get("normal_force_per_robot") or "").strip()
    try:
        row["normal_force_per_robot"] = [float(v) for v in text.split(";") if v]
    except ValueError:
        raise DecplmError(f"report: {where}: normal_force_per_robot is {text!r}, not numbers split by ';'") from None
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


def lose_figure(rows: list[dict]):
    """Beyond the paper: each metric against team size with one robot lost mid-carry, a curve per policy, beside
    the same policy's team rows with none lost (dashed), where the CSVs have them. Returns the matplotlib figure."""
    lose_rows = _part(rows, "lose")
    times = sorted({r["robot_loss_time"] for r in lose_rows if not math.isnan(r["robot_loss_time"])})
    figure, axes = _metric_figure(f"one robot lost at {', '.join(f'{t:g}' for t in times)} s (solid), none lost "
                                  "(dashed)", "team size N (the lost robot included)")
    for label, curve in _curves(lose_rows, "robots", "mass").items():
        policy, smallest = curve[0]["policy"], min(r["robots"] for r in curve)
        whole = sorted((r for r in _part(rows, "team") if r["policy"] == policy and r["robots"] >= smallest),
                       key=lambda r: r["robots"])
        for metric, ax in axes.items():
            (line,) = ax.plot([r["robots"] for r in curve], [r[metric] for r in curve], marker="o", label=label)
            if whole:
                ax.plot([r["robots"] for r in whole], [r[metric] for r in whole], linestyle="--", marker=".",
                        color=line.get_color(), label=f"{policy}, none lost")
    return figure


def lose_markdown(rows: list[dict]) -> str:
    """The lose rows as a Markdown table: team size, loss time and the five metrics (the lost robot counted out)."""
    lines = ["| policy | robots | lost at [s] | episodes | " + " | ".join(METRIC_LABELS[m] for m in METRIC_NAMES) + " |",
             "| --- | ---: | ---: | ---: |" + " ---: |" * len(METRIC_NAMES)]
    for r in sorted(_part(rows, "lose"), key=lambda r: (r["policy"], r["robots"])):
        lines.append(f"| {_md(r['policy'])} | {r['robots']} | {_cell(r['robot_loss_time'], 1)} | {r['episodes']} | "
                     + " | ".join(_cell(r[m], 1 if m.endswith("_rate") else 3) for m in METRIC_NAMES) + " |")
    return "\n".join(lines) + "\n"


def _shade(colour: str, fraction: float) -> tuple[float, float, float]:
    """``colour`` blended toward white: ``fraction`` 1 is the colour itself, 0 a pale tint of it."""
    from matplotlib.colors import to_rgb

    return tuple(1.0 - (1.0 - c) * (0.25 + 0.75 * fraction) for c in to_rgb(colour))


def mass_figure(rows: list[dict]):
    """The paper's mass figure, as its caption describes it ("on different team sizes under varying payload masses from
    2 to 20 kg, with curve shading indicating mass progression"): each metric against team size, a curve per policy and
    mass, in the policy's colour shaded from pale (the lightest payload) to full (the heaviest). Where the rows have
    one team size only, each metric against mass instead, a curve per policy. The points the paper's text states per
    method (at 15 kg) name no team size: against team size they are horizontal lines, against mass points. Returns
    the matplotlib figure, one panel a metric in :data:`METRIC_NAMES` order."""
    stated = paper_results()["mass"]
    part_rows = _part(rows, "mass")
    masses = ", ".join(dict.fromkeys(p["mass"] for p in stated["points"]))
    over_team_sizes = len({r["robots"] for r in part_rows}) > 1
    if over_team_sizes:
        title = (f"payload masses on the {stated['payload']}: ours (a curve per mass, darker is heavier) and the paper's "
                 f"text at {masses} kg (black lines; team size not stated)")
    else:
        title = (f"payload mass on the {stated['payload']}: ours (curves) and the paper's text at {masses} kg (black; "
                 "team size not stated)")
    figure, axes = _metric_figure(title, "team size N" if over_team_sizes else "payload mass [kg]")
    policies = sorted({r["policy"] for r in part_rows})
    if over_team_sizes:
        order = sorted({r["mass"] for r in part_rows})
        for k, policy in enumerate(policies):
            for mass in order:
                curve = sorted((r for r in part_rows if r["policy"] == policy and r["mass"] == mass), key=lambda r: r["robots"])
                colour = _shade(f"C{k % 10}", order.index(mass) / max(len(order) - 1, 1))
                for metric, ax in axes.items():
                    ax.plot([r["robots"] for r in curve], [r[metric] for r in curve], marker="o", markersize=4,
                            color=colour, label=f"{policy}, {mass:g} kg")
    else:
        for label, curve in _curves(part_rows, "mass", "robots").items():
            for metric, ax in axes.items():
                ax.plot([r["mass"] for r in curve], [r[metric] for r in curve], marker="o", label=label)
    methods = list(dict.fromkeys(p["method"] for p in stated["points"]))
    for point in stated["points"]:
        first = methods.index(point["method"]) == 0
        ax = axes[point["metric"]]
        if over_team_sizes:
            ax.axhline(float(point["value"]), color="k", linestyle="--" if first else ":", linewidth=1.2,
                       label=f"paper {point['method']}, {point['mass']} kg")
        else:
            ax.plot([float(point["mass"])], [float(point["value"])], "kx" if first else "k+", markersize=10,
                    label=f"paper {point['method']}")
    return figure


def _force_rows(rows: list[dict], part: str) -> list[dict]:
    """A part's rows with a measured pad force (a CSV without the force columns has none)."""
    return [r for r in _part(rows, part) if math.isfinite(r.get("normal_force_mean", math.nan))]


def _configuration(row: dict) -> tuple:
    """A row's configuration, as the pad forces sort and group them: (team size, mass, payload)."""
    return row["robots"], row["mass"], row["payload"]


def _configuration_labels(part_rows: list[dict]) -> dict[tuple, str]:
    """Each configuration's tick label: what varies among the part's configurations (payload, team size, mass), and
    the payload always for the out-of-distribution part."""
    configurations = sorted({_configuration(r) for r in part_rows})
    ood = any(r["part"] == "ood" for r in part_rows)
    shown = [(index, text) for index, text in ((2, "{}"), (0, "N = {}"), (1, "{:g} kg"))
             if len({c[index] for c in configurations}) > 1 or (ood and index == 2)] or [(0, "N = {}")]
    return {c: "\n".join(text.format(c[index]) for index, text in shown) for c in configurations}


_FORCE_PART_TITLES = {"team": "team sizes", "mass": "payload masses", "ood": "out-of-distribution payloads"}


def pad_force_figure(rows: list[dict]):
    """The pad normal force after the lift: a panel per part with measured forces, a bar per policy and configuration
    (the mean over the team's robots; whisker: half the spread across them), beside the force each pad would need for
    friction alone to hold the payload (:data:`decplm.sim.sweep.FRICTION_HOLD_COLUMNS`; a black line across the
    configuration's bars at the nominal μ, a grey band behind them from the highest μ's to the lowest's; none where
    the CSV lacks them). Returns the matplotlib figure, or None where no row has a force."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parts = [p for p in SWEEP_PARTS if _force_rows(rows, p)]
    if not parts:
        return None
    all_policies = sorted({r["policy"] for p in parts for r in _force_rows(rows, p)})  # a colour each, in every panel
    widths = [min(max(4.0, 0.7 * len({_configuration(r) for r in _force_rows(rows, p)}) + 1.5), 16.0) for p in parts]
    figure, axes = plt.subplots(1, len(parts), figsize=(sum(widths), 4.0), squeeze=False,
                                gridspec_kw={"width_ratios": widths})
    for ax, part in zip(axes[0], parts):
        part_rows = _force_rows(rows, part)
        labels = _configuration_labels(part_rows)
        positions = {c: i for i, c in enumerate(labels)}
        policies = sorted({r["policy"] for r in part_rows})
        width = min(0.8 / len(policies), 0.4)
        for k, policy in enumerate(policies):
            mine = sorted((r for r in part_rows if r["policy"] == policy), key=_configuration)
            ax.bar([positions[_configuration(r)] + (k - (len(policies) - 1) / 2) * width for r in mine],
                   [r["normal_force_mean"] for r in mine], width=width, capsize=2, label=policy,
                   color=f"C{all_policies.index(policy) % 10}",
                   yerr=[(max(f) - min(f)) / 2 if f else 0.0 for f in (r["normal_force_per_robot"] for r in mine)])
        # The force friction alone would need depends on the configuration only: one mark across its bars.
        holds = {}
        for row in part_rows:
            if math.isfinite(row.get("friction_hold_force", math.nan)):
                holds.setdefault(_configuration(row), row)
        for index, (configuration, row) in enumerate(sorted(holds.items())):
            x = positions[configuration]
            ax.hlines(row["friction_hold_force"], x - 0.45, x + 0.45, colors="k", linewidth=1.5,
                      label="friction-hold force m g / (μ · pads), nominal μ" if index == 0 else None)
            low, high = row["friction_hold_force_min"], row["friction_hold_force_max"]
            if math.isfinite(low) and math.isfinite(high) and high > low:
                ax.fill_between([x - 0.45, x + 0.45], low, high, color="0.6", alpha=0.35, linewidth=0, zorder=0,
                                label="friction-hold force over the evaluation's μ range" if index == 0 else None)
        ax.set_xticks(range(len(labels)))
        ax.set_xlim(-0.6, len(labels) - 0.4)
        crowded = len(labels) > 12  # then one line a label, turned upright
        ax.set_xticklabels([text.replace("\n", ", ") if crowded else text for text in labels.values()],
                           fontsize=6 if crowded else 8, rotation=90 if crowded else 0)
        ax.set_title(_FORCE_PART_TITLES.get(part, part), fontsize=10)
        ax.set_ylabel("pad normal force after lift [N]")
        ax.grid(alpha=0.3, axis="y")
    figure.suptitle("mean pad force per robot (whisker: half the spread across the robots)", fontsize=11)
    return figure


def pad_force_markdown(rows: list[dict]) -> str:
    """The rows with a measured pad force as a Markdown table: configuration, policy, mean pad force, the friction-hold
    force (nominal, and the range over μ) and their ratio; empty where no row has a force."""
    lines = ["| part | configuration | policy | mean pad force [N] | friction-hold force [N] (range) | ratio |",
             "| --- | --- | --- | ---: | ---: | ---: |"]
    for part in SWEEP_PARTS:
        for row in sorted(_force_rows(rows, part), key=lambda r: (_configuration(r), r["policy"])):
            hold, low, high = (row.get(key, math.nan) for key in FRICTION_HOLD_COLUMNS)
            span = "" if math.isnan(low) or math.isnan(high) else f" ({low:.1f}–{high:.1f})"
            held = "—" if math.isnan(hold) else f"{hold:.1f}{span}"
            ratio = "—" if math.isnan(hold) else f"{row['normal_force_mean'] / hold:.2f}"
            configuration = f"{_md(row['payload'])}, {row['robots']} robots, {row['mass']:g} kg"
            lines.append(f"| {part} | {configuration} | {_md(row['policy'])} | {row['normal_force_mean']:.1f} | {held} "
                         f"| {ratio} |")
    return "\n".join(lines) + "\n" if len(lines) > 2 else ""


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
    """Draw ``team_size.png``, ``mass.png`` and ``pad_force.png`` (where the CSVs have pad forces) and write
    ``report.md`` (the out-of-distribution table, the figures and every comparison with the paper) from sweep CSVs into
    ``out_dir``.

    Args:
        csv_paths: CSVs of ``decplm sweep`` (:func:`read_report_rows`).
        out_dir: created if missing.
        parts: the parts to report (default: those the rows have; one without rows is skipped and said so).

    Raises:
        DecplmError: bad CSVs (:func:`read_report_rows`), an unknown part, or a part asked for with no rows.
    """
    rows = read_report_rows(csv_paths)
    for part in parts or ():
        if part not in SWEEP_PARTS:
            raise DecplmError(f"report: unknown part {part!r}; choose from {', '.join(SWEEP_PARTS)}")
        if not _part(rows, part):
            raise DecplmError(f"report: no {part} rows in {', '.join(map(str, csv_paths))}")
    # By default the paper's parts (each said to be skipped where the CSVs have no rows) and those beyond it they have.
    wanted = parts or (*PAPER_SWEEP_PARTS, *(p for p in SWEEP_PARTS if p not in PAPER_SWEEP_PARTS and _part(rows, p)))
    skipped = tuple(f"{part}: no {part} rows in the CSVs" for part in wanted if not _part(rows, part))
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
    if "lose" in wanted and _part(rows, "lose"):
        files.append(save_figure(lose_figure(rows), out_dir / "lose.png"))
        sections += [
            "## Beyond the paper: a robot lost mid-carry\n",
            ("One robot of each episode, drawn at random, lets go and stands still at the loss time; the others are "
             "told nothing. Its fall and contacts are not counted as failures; the payload's drops are. The paper "
             "has no such experiment, so nothing here is compared.\n"),
            "![a robot lost](lose.png)\n",
            lose_markdown(rows),
        ]
    # The lose rows' mean pad force counts the lost robot's released pad: not a measure of the squeeze.
    force_rows = [r for r in rows if r["part"] in wanted and r["part"] in PAPER_SWEEP_PARTS]
    if (figure := pad_force_figure(force_rows)) is not None:
        files.append(save_figure(figure, out_dir / "pad_force.png"))
        sections += [
            "## Pad forces\n",
            ("Each configuration's pad normal force after the lift, the mean over the team's robots (whisker: half the "
             "spread across them), beside the force each pad would need for friction alone to hold the payload, "
             "m g / (μ · pads) with one pad a robot, at the pad-payload friction μ the evaluation draws per world "
             "(the middle of its range, and in brackets at the range's highest and lowest μ). The ratio is the mean pad "
             "force over the friction-hold force at the middle μ: above 1 the pads press harder than friction alone "
             "needs.\n"),
            "![pad forces](pad_force.png)\n",
            pad_force_markdown(force_rows),
        ]
    if notes := uncompared([r for r in rows if r["part"] in wanted]):
        sections += ["## Not compared\n", "\n".join(f"- {note}" for note in notes) + "\n"]
    page = out_dir / "report.md"
    page.write_text("\n".join(sections))
    return Report(files=(page, *files), skipped=skipped)
