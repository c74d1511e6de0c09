"""``decplm report``: sweep CSVs beside the paper's numbers. The out-of-distribution table's layout and the comparisons
against hand-written CSVs, the figures' data, the paper data's own checks, and the refusals of bad input."""

from __future__ import annotations

import copy
import math

import pytest

from decplm.cli import main
from decplm.errors import DecplmError
from decplm.sim.report import (
    METRIC_NAMES,
    check_paper_results,
    compared_method,
    comparison_markdown,
    mass_comparisons,
    mass_figure,
    ood_comparisons,
    ood_table_markdown,
    paper_method,
    paper_results,
    read_report_rows,
    team_comparisons,
    team_size_figure,
    uncompared,
    write_report,
)
from decplm.sim.sweep import COLUMNS, FRICTION_HOLD_COLUMNS, OOD_TEAMS

HEADER = "part,policy,payload,robots,mass,episodes,lin_vel_error,ang_vel_error,height_error,drop_rate,fall_rate\n"
OOD_CSV = HEADER + (
    "ood,team,log,2,2.0,8,0.1034,0.25,0.02,12.5,0.0\n"
    'ood,"const+,cf_init",barrel,3,3.0,8,0.2,0.3104,0.0801,0.0,nan\n'
    "ood,team,couch,5,5.0,8,0.3,0.3,0.3,100.0,0.0\n"
    "ood,team,crate,3,4.0,8,0.15,0.2,0.05,25.0,12.5\n"
)
"""Our rows: the log matching the paper's scene (compared with its default method), the barrel by a policy named
after one of its methods (a NaN rate), the couch at another mass than the paper's, and a payload it does not have."""
TEAM_MASS_CSV = HEADER + (
    "team,a,box,2,2.0,8,0.104,0.2,0.01,5.4,0.0\n"
    "team,a,box,10,2.0,8,0.03,0.2,0.01,0.5,0.0\n"
    "team,b,box,4,2.0,8,0.2,0.2,0.02,10.0,0.0\n"
    'mass,"const+,cf_init",box,2,15.0,8,0.2,0.2,0.1,62.5,37.5\n'
    'mass,"const+,cf_init",box,2,5.0,8,0.2,0.2,0.1,12.5,0.0\n'
    'mass,"const+,cf_init",box,4,15.0,8,0.2,0.2,0.1,50.0,25.0\n'
)


def write(tmp_path, text: str, name: str = "sweep.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_ood_table_has_the_papers_layout_with_our_rows_under_its_scenes(tmp_path):
    rows = read_report_rows([write(tmp_path, OOD_CSV)])
    assert ood_table_markdown(rows) == (
        "| Scene | Robots | Method | Linear vel. error [m/s] | Ang. vel. error [rad/s] | Height error [m] "
        "| Payload dropped [%] | Robot falling [%] |\n"
        "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: |\n"
        "| log | 2 | decPLM(const+, cf+) (paper) | 0.103 | 0.290 | 0.017 | 0.3 | 0.0 |\n"
        "|  |  | decPLM(const+, cf_init) (paper) | 0.117 | 0.278 | 0.049 | 2.6 | 0.0 |\n"
        "|  |  | decPLM_3r(const+, cf+) (paper) | 0.134 | 0.279 | 0.071 | 12.2 | 0.0 |\n"
        "|  |  | specialized-wooden-log (paper) | 0.099 | 0.288 | 0.052 | 0.0 | 0.0 |\n"
        "|  |  | centralized-2-robots (paper) | 0.119 | 0.278 | 0.056 | 6.7 | 0.4 |\n"
        "|  |  | ours: team (8 episodes) | 0.103 | 0.250 | 0.020 | 12.5 | 0.0 |\n"
        "| barrel | 3 | decPLM(const+, cf+) (paper) | 0.184 | 0.293 | 0.031 | 0.1 | 0.0 |\n"
        "|  |  | decPLM(const+, cf_init) (paper) | 0.135 | 0.310 | 0.080 | 6.0 | 0.2 |\n"
        "|  |  | decPLM_3r(const+, cf+) (paper) | 0.116 | 0.278 | 0.046 | 1.0 | 0.0 |\n"
        "|  |  | specialized-barrel (paper) | 0.097 | 0.271 | 0.021 | 0.1 | 0.0 |\n"
        "|  |  | ours: const+,cf_init (8 episodes) | 0.200 | 0.310 | 0.080 | 0.0 | — |\n"
        "| couch | 5 | decPLM(const+, cf+) (paper) | 0.145 | 0.229 | 0.098 | 15.0 | 0.4 |\n"
        "|  |  | decPLM(const+, cf_init) (paper) | 0.264 | 0.268 | 0.187 | 51.5 | 8.8 |\n"
        "|  |  | decPLM_3r(const+, cf+) (paper) | 0.187 | 0.225 | 0.171 | 43.6 | 1.8 |\n"
        "|  |  | specialized-couch (paper) | 0.178 | 0.256 | 0.091 | 23.0 | 2.4 |\n"
        "|  |  | ours: team (8 episodes, 5 kg) | 0.300 | 0.300 | 0.300 | 100.0 | 0.0 |\n"
        "| crate | 3 | ours: team (8 episodes, 4 kg) | 0.150 | 0.200 | 0.050 | 25.0 | 12.5 |\n"
    )


def test_ood_comparisons_say_where_we_match_beat_or_trail_and_by_how_much(tmp_path):
    rows = read_report_rows([write(tmp_path, OOD_CSV)])
    # The couch at 5 kg and the crate are on no scene of the paper: not compared.
    assert comparison_markdown(ood_comparisons(rows)) == (
        "| policy | payload | robots | mass [kg] | episodes | paper's method | metric | ours | paper | Δ (ours − paper) "
        "| result |\n"
        "| --- | --- | ---: | ---: | ---: | --- | --- | ---: | ---: | ---: | --- |\n"
        "| team | log | 2 | 2 | 8 | decPLM(const+, cf+) | linear velocity error [m/s] | 0.103 | 0.103 | 0.000 | matches |\n"
        "| team | log | 2 | 2 | 8 | decPLM(const+, cf+) | yaw-rate error [rad/s] | 0.250 | 0.290 | -0.040 | beats |\n"
        "| team | log | 2 | 2 | 8 | decPLM(const+, cf+) | height error [m] | 0.020 | 0.017 | +0.003 | trails |\n"
        "| team | log | 2 | 2 | 8 | decPLM(const+, cf+) | drop rate [%] | 12.5 | 0.3 | +12.2 | trails |\n"
        "| team | log | 2 | 2 | 8 | decPLM(const+, cf+) | robot failure rate [%] | 0.0 | 0.0 | 0.0 | matches |\n"
        "| const+,cf_init | barrel | 3 | 3 | 8 | decPLM(const+, cf_init) | linear velocity error [m/s] | 0.200 | 0.135 "
        "| +0.065 | trails |\n"
        "| const+,cf_init | barrel | 3 | 3 | 8 | decPLM(const+, cf_init) | yaw-rate error [rad/s] | 0.310 | 0.310 "
        "| 0.000 | matches |\n"
        "| const+,cf_init | barrel | 3 | 3 | 8 | decPLM(const+, cf_init) | height error [m] | 0.080 | 0.080 | 0.000 "
        "| matches |\n"
        "| const+,cf_init | barrel | 3 | 3 | 8 | decPLM(const+, cf_init) | drop rate [%] | 0.0 | 6.0 | -6.0 | beats |\n"
        "| const+,cf_init | barrel | 3 | 3 | 8 | decPLM(const+, cf_init) | robot failure rate [%] | — | 0.2 | — "
        "| not measured |\n"
        "\n"
        "Of 10 numbers, ours beats the paper's in 2, matches it in 4 and trails it in 3; 1 not measured.\n"
    )


def test_rows_no_comparison_uses_are_said_why(tmp_path):
    ood = read_report_rows([write(tmp_path, OOD_CSV, "ood.csv")])
    mass = read_report_rows([write(tmp_path, HEADER + 'mass,"const-,cf_init",box,2,15.0,8,0.2,0.2,0.1,62.5,37.5\n', "mass.csv")])
    assert uncompared(ood + mass) == [
        "team on the couch with 5 robots at 5 kg: the paper's couch is 10 kg with 5 robots",
        "team on the crate with 3 robots at 4 kg: the paper has no such payload",
        "const-,cf_init's masses: the paper's text states no mass figure for decPLM(const-, cf_init)",
    ]
    assert mass_comparisons(mass) == []


def test_team_and_mass_comparisons_use_the_texts_points_and_bounds(tmp_path):
    rows = read_report_rows([write(tmp_path, TEAM_MASS_CSV)])
    team = [(c.policy, c.robots, c.metric, c.ours_text, c.paper_text, c.delta_text, c.result) for c in team_comparisons(rows)]
    assert team == [
        ("a", 2, "lin_vel_error", "0.104", "0.1", "+0.004", "matches"),  # 0.1 is printed to one decimal
        ("a", 2, "drop_rate", "5.4", "~5", "+0.4", "matches"),
        ("a", 10, "lin_vel_error", "0.030", "0.02", "+0.010", "trails"),
        ("a", 10, "drop_rate", "0.5", "< 1", "—", "matches (below 1)"),
    ]  # b has no row at a team size the text gives a number for
    mass = [(c.robots, c.method, c.metric, c.ours_text, c.paper_text, c.delta_text, c.result) for c in mass_comparisons(rows)]
    assert mass == [
        (2, "decPLM(const+, cf_init)", "drop_rate", "62.5", "60", "+2.5", "trails"),
        (2, "decPLM(const+, cf_init)", "fall_rate", "37.5", "40", "-2.5", "beats"),
        (4, "decPLM(const+, cf_init)", "drop_rate", "50.0", "60", "-10.0", "beats"),
        (4, "decPLM(const+, cf_init)", "fall_rate", "25.0", "40", "-15.0", "beats"),
    ]


def test_a_bound_is_trailed_by_its_excess():
    from decplm.sim.report import Comparison

    over = Comparison("a", "box", 10, 2.0, 8, "not stated", "drop_rate", 3.5, "1", "below")
    assert (over.ours_text, over.paper_text, over.delta_text, over.result) == ("3.5", "< 1", "+2.5", "trails")
    assert math.isclose(over.delta, 2.5)
    at = Comparison("a", "box", 10, 2.0, 8, "not stated", "drop_rate", 1.0, "1", "below")  # "less than 1" excludes 1
    assert (at.delta_text, at.result) == ("0.0", "trails")


def test_figures_draw_our_curves_and_the_papers_points(tmp_path):
    rows = read_report_rows([write(tmp_path, TEAM_MASS_CSV)])
    figure = team_size_figure(rows)
    lin, drop = figure.axes[METRIC_NAMES.index("lin_vel_error")], figure.axes[METRIC_NAMES.index("drop_rate")]
    curves = {line.get_label(): (list(line.get_xdata()), list(line.get_ydata())) for line in lin.get_lines()}
    assert curves["a"] == ([2, 10], [0.104, 0.03]) and curves["b"] == ([4], [0.2])
    marks = [(line.get_label(), list(line.get_xdata()), list(line.get_ydata())) for line in lin.get_lines()]
    assert [m for m in marks if m[0].startswith("paper")] == [("paper text (stated)", [2], [0.1]),
                                                              ("paper text (stated)", [10], [0.02])]
    marks = [(line.get_label(), list(line.get_xdata()), list(line.get_ydata())) for line in drop.get_lines()]
    assert [m for m in marks if m[0].startswith("paper")] == [("paper text (stated)", [2], [5.0]),
                                                              ("paper text (below)", [10], [1.0])]

    figure = mass_figure(rows)  # two team sizes: as the paper draws it, against team size, a curve per mass
    drop = figure.axes[METRIC_NAMES.index("drop_rate")]
    assert drop.get_xlabel() == "team size N"
    lines = {line.get_label(): line for line in drop.get_lines()}
    curves = {label: (list(line.get_xdata()), list(line.get_ydata())) for label, line in lines.items()}
    assert curves["const+,cf_init, 5 kg"] == ([2], [12.5]) and curves["const+,cf_init, 15 kg"] == ([2, 4], [62.5, 50.0])
    light, heavy = (sum(lines[f"const+,cf_init, {m} kg"].get_color()) for m in (5, 15))
    assert heavy < light  # darker is heavier
    # the paper's 15 kg points name no team size: a line across them
    assert curves["paper decPLM(const+, cf+), 15 kg"][1] == [18.0, 18.0]
    assert curves["paper decPLM(const+, cf_init), 15 kg"][1] == [60.0, 60.0]

    figure = mass_figure([r for r in rows if r["part"] != "mass" or r["robots"] == 2])  # one team size: against mass
    drop = figure.axes[METRIC_NAMES.index("drop_rate")]
    assert drop.get_xlabel() == "payload mass [kg]"
    curves = {line.get_label(): (list(line.get_xdata()), list(line.get_ydata())) for line in drop.get_lines()}
    assert curves["const+,cf_init"] == ([5.0, 15.0], [12.5, 62.5])
    assert curves["paper decPLM(const+, cf+)"] == ([15.0], [18.0]) and curves["paper decPLM(const+, cf_init)"] == ([15.0], [60.0])

    report = write_report([tmp_path / "sweep.csv"], tmp_path / "out")
    assert sorted(p.name for p in report.files) == ["mass.png", "report.md", "team_size.png"]
    assert all(p.stat().st_size > 10_000 for p in report.files if p.suffix == ".png")
    assert report.skipped == ("ood: no ood rows in the CSVs",)
    page = (tmp_path / "out" / "report.md").read_text()
    assert "Skipped: ood: no ood rows in the CSVs." in page and "![team sizes](team_size.png)" in page
    assert "| a | box | 10 | 2 | 8 | drop rate [%] | 0.5 | < 1 | — | matches (below 1) |" in page
    assert "## Out-of-distribution payloads" not in page


def test_pad_forces_stand_beside_the_force_friction_alone_would_need(tmp_path):
    """The page's table and the figure put each configuration's mean pad force beside its friction-hold force (the
    CSV's columns), with their ratio; a row without them shows dashes and gets no mark."""
    from decplm.sim.report import pad_force_figure

    header = HEADER.strip() + ",normal_force_mean,normal_force_per_robot," + ",".join(FRICTION_HOLD_COLUMNS) + "\n"
    rows = read_report_rows([write(tmp_path, header + (
        "team,a,box,2,2.0,8,0.1,0.2,0.01,5.0,0.0,24.5,24;25,12.2625,9.81,16.35\n"
        "mass,a,box,3,15.0,8,0.1,0.2,0.01,5.0,0.0,30.0,30;30;30,61.3125,49.05,81.75\n"
        "ood,a,log,2,2.0,8,0.1,0.2,0.01,5.0,0.0,20.0,20;20,,,\n"
    ))])
    report = write_report([tmp_path / "sweep.csv"], tmp_path / "out")
    assert "pad_force.png" in {p.name for p in report.files}
    page = (tmp_path / "out" / "report.md").read_text()
    assert "| team | box, 2 robots, 2 kg | a | 24.5 | 12.3 (9.8–16.4) | 2.00 |" in page  # 24.5 / 12.2625
    assert "| mass | box, 3 robots, 15 kg | a | 30.0 | 61.3 (49.0–81.8) | 0.49 |" in page
    assert "| ood | log, 2 robots, 2 kg | a | 20.0 | — | — |" in page

    figure = pad_force_figure(rows)
    team = figure.axes[0]
    (nominal,) = [c for c in team.collections if c.get_label().startswith("friction-hold force m g")]
    (span,) = [c for c in team.collections if c.get_label() == "friction-hold force over the evaluation's μ range"]
    assert [list(map(list, seg)) for seg in nominal.get_segments()] == [[[-0.45, 12.2625], [0.45, 12.2625]]]
    assert list(span.get_paths()[0].get_extents().bounds) == pytest.approx([-0.45, 9.81, 0.9, 16.35 - 9.81])
    assert [bar.get_height() for bar in team.patches] == [24.5]
    assert not [c for c in figure.axes[2].collections if "friction-hold" in c.get_label()]  # none in the CSV


def test_several_csvs_join_and_a_csv_of_some_parts_reports_what_it_has(tmp_path, capsys):
    team = write(tmp_path, TEAM_MASS_CSV, "a.csv")
    ood = write(tmp_path, OOD_CSV, "b.csv")
    assert main(["report", str(team), str(ood), "--out", str(tmp_path / "both")]) == 0
    assert {p.name for p in (tmp_path / "both").iterdir()} == {"report.md", "team_size.png", "mass.png"}
    assert "ours: team (8 episodes)" in (tmp_path / "both" / "report.md").read_text()

    assert main(["report", str(ood), "--out", str(tmp_path / "ood")]) == 0
    out = capsys.readouterr().out
    assert "decplm: report: skipped team: no team rows in the CSVs" in out and "skipped mass" in out
    assert [p.name for p in (tmp_path / "ood").iterdir()] == ["report.md"]


def test_rows_of_the_sweeps_own_csv_read(tmp_path):
    """A CSV as ``decplm sweep`` writes it (all its columns) reads, its extra columns ignored."""
    values = {c: "" for c in COLUMNS} | dict(part="ood", policy="team", payload="log", robots="2", mass="2.0", episodes="8",
                                              lin_vel_error="0.1", ang_vel_error="0.2", height_error="0.01",
                                              drop_rate="0.0", fall_rate="0.0", normal_force_per_robot="40;41")
    path = write(tmp_path, ",".join(COLUMNS) + "\n" + ",".join(values[c] for c in COLUMNS) + "\n")
    (row,) = read_report_rows([path])
    assert (row["robots"], row["mass"], row["drop_rate"], row["source"]) == (2, 2.0, 0.0, str(path))


@pytest.mark.parametrize(
    ("text", "parts", "message"),
    [
        (None, None, "report: no sweep CSV at .*missing.csv"),
        ("part,policy,payload,robots,mass\nood,a,log,2,2.0\n", None,
         "is not a sweep CSV: it lacks the columns episodes, lin_vel_error, ang_vel_error, height_error, drop_rate, fall_rate"),
        (HEADER, None, "report: no rows in"),
        (HEADER + "teams,a,box,2,2.0,8,0.1,0.2,0.01,5.0,0.0\n", None, r"sweep.csv:2: unknown part 'teams'"),
        (HEADER + "team,a,box,two,2.0,8,0.1,0.2,0.01,5.0,0.0\n", None, r"sweep.csv:2: robots is 'two', not a number"),
        (HEADER + "team,a,box,2,2.0,8,0.1,0.2,0.01,5.0,0.0\nteam,a,box,2,2.0,500,0.1,0.2,0.01,5.0,0.0\n", None,
         "two team rows of policy 'a' on the box with 2 robots at 2 kg"),
        (HEADER + "team,a,box,2,2.0,8,0.1,0.2,0.01,5.0,0.0\n", ("mass",), "report: no mass rows in"),
        (HEADER + "team,a,box,2,2.0,8,0.1,0.2,0.01,5.0,0.0\n", ("teams",), "report: unknown part 'teams'"),
    ],
)
def test_bad_input_is_a_one_line_error_naming_the_problem(tmp_path, text, parts, message):
    path = tmp_path / "missing.csv" if text is None else write(tmp_path, text)
    with pytest.raises(DecplmError, match=message) as error:
        write_report([path], tmp_path / "out", parts)
    assert "\n" not in str(error.value)


def test_a_binary_file_is_not_a_csv(tmp_path):
    path = tmp_path / "policy.pt"
    path.write_bytes(bytes(range(128, 256)) * 4)
    with pytest.raises(DecplmError, match=r"report: .*policy.pt is not a CSV \(") as error:
        read_report_rows([path])
    assert "\n" not in str(error.value)


def test_the_cli_prints_bad_input_as_one_line(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nothing.csv"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("decplm: error: report: no sweep CSV at") and "\n" not in err


def test_policy_labels_name_the_papers_methods():
    assert paper_method("const+, cf_init") == paper_method("decPLM(const+,cf_init)") == "decPLM(const+, cf_init)"
    assert paper_method("const\u2212,cf+") == "decPLM(const-, cf+)"
    assert paper_method("team") is None and compared_method("team") == paper_results()["default_method"]["name"]


def test_the_paper_data_is_consistent_with_its_quotes_and_the_sweep():
    paper = paper_results()  # checked on load
    scenes = {s["payload"]: s["robots"] for s in paper["ood_table"]["scenes"]}
    assert scenes == OOD_TEAMS  # the sweep runs the paper's team sizes
    assert {r["payload"] for r in paper["ood_table"]["rows"]} == set(scenes)
    for row in paper["ood_table"]["rows"]:  # each scene's rows name a method once
        assert sum(r["method"] == row["method"] for r in paper["ood_table"]["rows"] if r["payload"] == row["payload"]) == 1


def _broken(edit) -> dict:
    data = copy.deepcopy(paper_results())
    edit(data)
    return data


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["ood_table"]["rows"][0]["values"].update(lin_vel_error="0.130"), "its values are not its quote's"),
        (lambda d: d["ood_table"]["rows"][0]["values"].update(drop_rate="0.30"), "not printed to the table's 1 decimals"),
        (lambda d: d["ood_table"]["rows"][0]["values"].update(drop_rate="n/a"), "'n/a' is not a number as printed"),
        (lambda d: d["ood_table"]["rows"][0].update(method="decPLM(x)"), "unknown scene or method"),
        (lambda d: d["team_size"]["points"][0].update(value="0.15"), "its value or its robots is not in the quote"),
        (lambda d: d["mass"]["points"][0].update(mass="16"), "its value or its mass is not in the quote"),
        (lambda d: d["mass"]["points"][0].update(relation="roughly"), "unknown metric or relation"),
        (lambda d: d["mass"]["points"][1].update(value="8"), "its value or its mass is not in the quote"),  # in 18 only
        (lambda d: d["team_size"]["points"][2].update(relation="below"), "the quote does not say 'less than ' before 5"),
        (lambda d: d["team_size"]["points"][3].update(relation="stated", value="1.0"), "its value or its robots"),
        (lambda d: d["ood_table"]["scenes"][0].update(robots=3), "its mass and team size are not in its quote"),
        (lambda d: d["methods"][1]["aliases"].append("const+,cf+"), "two methods share a name or alias"),
        (lambda d: d["default_method"].update(name="best"), "default method 'best' is not one of the methods"),
        (lambda d: d["episodes"].update(value=50), "episodes 50 is not in its quote"),
    ],
)
def test_the_paper_data_check_catches_a_number_off_its_source(edit, message):
    with pytest.raises(DecplmError, match=message):
        check_paper_results(_broken(edit))


def test_a_label_with_a_bar_keeps_the_table_cells(tmp_path):
    rows = read_report_rows([write(tmp_path, HEADER + "ood,a|b,log,2,2.0,8,0.1,0.2,0.01,0.0,0.0\n")])
    assert "|  |  | ours: a\\|b (8 episodes) | 0.100 | 0.200 | 0.010 | 0.0 | 0.0 |\n" in ood_table_markdown(rows)
    assert comparison_markdown(ood_comparisons(rows)).splitlines()[2].startswith("| a\\|b | log | 2 |")


def test_the_verb_has_help(capsys):
    from decplm.cli import build_parser

    with pytest.raises(SystemExit) as exit_info:
        build_parser().parse_args(["report", "--help"])
    assert exit_info.value.code == 0 and "SWEEP.csv" in capsys.readouterr().out
