"""The paper's sweeps: team sizes, payload masses and out-of-distribution payloads, into a CSV and figures.

A sweep is a list of jobs (one :func:`decplm.sim.evaluation.evaluate_plm` each), in three parts:

* ``team``: the box (2 kg; 0.5 x 0.4 x 0.7 m for N = 2, 1.0 x 1.5 x 0.7 m otherwise), N = 2..10;
* ``mass``: the box with ``mass_robot_count`` robots, masses 2..20 kg;
* ``ood``: the log (2 robots), the barrel (3) and the couch (5) at their own masses, and any payload files given
  (``ood_files``: a payload USD or a mesh, :mod:`decplm.usd.mesh_payload`, each with its team size and mass);
* ``lose``: beyond the paper, the box with N = 3..10 robots of which one, drawn per episode, lets go and stands still
  at ``lose_time`` (8 s: mid-carry) while the others, told nothing, carry on
  (:attr:`decplm.sim.evaluation.EvaluationConfig.robot_loss_time`).

Every job is run for every policy (variant). Rows are appended to ``sweep.csv`` as jobs finish and a job whose
row is already there is skipped, so a sweep cut off by a time limit continues where it stopped. The figures
(:func:`plot_sweep`) and the Markdown table of the out-of-distribution payloads beside the paper's numbers
(:func:`ood_table_markdown`) are made from the CSV alone.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from decplm.sim.evaluation import EvaluationConfig, Policy, evaluate_plm

PAPER_SWEEP_PARTS = ("team", "mass", "ood")
"""The paper's sweeps (SPEC 6), what a sweep runs unless told."""
SWEEP_PARTS = (*PAPER_SWEEP_PARTS, "lose")
OOD_TEAMS = {"log": 2, "barrel": 3, "couch": 5}
"""Team size of each out-of-distribution payload (SPEC 6)."""
METRICS = (
    ("lin_vel_error", "linear velocity error [m/s]"),
    ("ang_vel_error", "yaw-rate error [rad/s]"),
    ("height_error", "height error [m]"),
    ("drop_rate", "drop rate [%]"),
    ("fall_rate", "robot failure rate [%]"),
)
COUNTS = ("never_lifted_episodes", "fallen_episodes", "robot_contact_episodes")
"""Episode counts behind the drop and robot-failure rates (:func:`decplm.evaluation_metrics.summarize`): a drop
that never lifted, a robot that fell, two robots that touched (the failure rate counts an episode with either)."""
COLUMNS = (
    "part", "policy", "payload", "robots", "mass", "contact_height", "episodes", "seed", "lin_vel_error", "ang_vel_error",
    "height_error", "drop_rate", "fall_rate", "normal_force_mean", "normal_force_per_robot", "unstable_episodes",
    "device", "wall_s", "commit", "low_level", *COUNTS, "arm_reference", "robot_loss_time", "lost_per_robot",
)
"""The CSV's columns; ``low_level`` names the frozen low-level policy a row ran on (:func:`low_level_label`),
``robot_loss_time`` the time [s] a ``lose`` row's robot was lost at (empty: none lost) and ``lost_per_robot`` how many
of its episodes lost each robot index (``;``-separated; the episodes that ended before the loss lost none),
``arm_reference`` the arm reference and its gains (:func:`arm_reference_label`),
``contact_height`` the pads' height above the ground that the sweep asked for (empty: each payload's default)."""

PAPER_OOD = {
    ("log", "const+,cf+"): {"lin_vel_error": 0.103, "ang_vel_error": 0.290, "height_error": 0.017, "drop_rate": 0.3, "fall_rate": 0.0},
}
"""The paper's numbers for the out-of-distribution payloads (SPEC 6): the log, 2 robots, ``const+, cf+``."""
PAPER_TEAM = {"lin_vel_error": {2: 0.1, 10: 0.02}, "drop_rate": {2: 5.0, 10: 1.0}}
"""Approximate paper values on the box for N = 2 and N = 10 (SPEC 6: "about 0.1 to 0.02 m/s", "about 5 % to
under 1 %"), drawn as reference marks."""
PAPER_MASS = {"drop_rate": {("cf+", 15.0): 18.0, ("cf_init", 15.0): 60.0}, "fall_rate": {("cf+", 15.0): 5.0, ("cf_init", 15.0): 40.0}}
"""The paper's 15 kg results per contact-frame mode (SPEC 6)."""


@dataclass(frozen=True)
class SweepConfig:
    """What a sweep runs."""

    policies: tuple[tuple[str, str], ...] = (("scripted", "scripted"),)
    """(variant name, policy) pairs; the policy is whatever the caller's ``make_policy`` understands."""
    parts: tuple[str, ...] = PAPER_SWEEP_PARTS
    """Which parts to run (``team``, ``mass``, ``ood``, ``lose``)."""
    team_sizes: tuple[int, ...] = (2, 3, 4, 5, 6, 7, 8, 9, 10)
    """Team sizes of the ``team`` part."""
    masses: tuple[float, ...] = (2.0, 5.0, 10.0, 15.0, 20.0)
    """Payload masses [kg] of the ``mass`` part."""
    mass_robot_count: int = 2
    """Team size of the ``mass`` part."""
    ood_payloads: tuple[str, ...] = ("log", "barrel", "couch")
    """Payloads of the ``ood`` part (team sizes from :data:`OOD_TEAMS`)."""
    lose_team_sizes: tuple[int, ...] = (3, 4, 5, 6, 7, 8, 9, 10)
    """Team sizes of the ``lose`` part (by default from 3: two robots or more are left to carry)."""
    lose_time: float = 8.0
    """Episode time [s] at which the ``lose`` part's robot is lost (8 s: 3 s into the move)."""
    ood_files: tuple[tuple[str, int, float | None], ...] = ()
    """Payload files the ``ood`` part runs after ``ood_payloads``, as (path, team size, mass [kg]): a payload USD
    (mass None keeps its own) or a mesh file (OBJ, STL, PLY, OFF, glTF / GLB in metres, z up; it needs a mass)."""
    episodes: int = 500
    """Episodes per job."""
    world_count: int | None = None
    """Worlds per job (default: :class:`EvaluationConfig`'s)."""
    seed: int = 0
    """Seed of every job."""
    device: str | None = None
    """Warp device."""
    episode_length: float = 14.0
    """Episode length [s] (the protocol's 14 s; shorter only for quick checks)."""
    contact_height: float | None = None
    """Every pad's height above the ground [m] in every job (:attr:`EvaluationConfig.contact_height`); None: each
    payload's default (mid-height within the pads' reach). A CSV holds rows of one contact height only."""

    def __post_init__(self) -> None:
        from decplm.errors import DecplmError

        unknown = [p for p in self.parts if p not in SWEEP_PARTS]
        if unknown:
            raise DecplmError(f"unknown sweep part {unknown[0]!r}; choose from {', '.join(SWEEP_PARTS)}")
        unknown = [p for p in self.ood_payloads if p not in OOD_TEAMS]
        if unknown:
            raise DecplmError(f"unknown out-of-distribution payload {unknown[0]!r}; choose from {', '.join(OOD_TEAMS)}")
        from decplm.usd.mesh_payload import is_mesh_file
        from decplm.usd.scene import MAX_ROBOTS, PAYLOAD_FILE_SUFFIXES

        for path, robots, mass in self.ood_files:
            if not str(path).lower().endswith(PAYLOAD_FILE_SUFFIXES):
                raise DecplmError(f"out-of-distribution payload file {path!r} is neither USD nor a mesh ({', '.join(PAYLOAD_FILE_SUFFIXES)})")
            if not 2 <= robots <= MAX_ROBOTS:
                raise DecplmError(f"team size for {path} must be between 2 and {MAX_ROBOTS} robots, got {robots}")
            if mass is None and is_mesh_file(path):
                raise DecplmError(f"the mesh payload {path} has no mass of its own: give one (FILE:ROBOTS:KG)")
            if mass is not None and not (mass > 0 and math.isfinite(mass)):
                raise DecplmError(f"payload mass for {path} must be a positive number of kilograms, got {mass}")
        if not self.policies:
            raise DecplmError("a sweep needs at least one policy")
        if "lose" in self.parts:
            from decplm.sim.evaluation import check_robot_loss_time

            check_robot_loss_time(self.lose_time, self.episode_length, None)
            small = [n for n in self.lose_team_sizes if not 2 <= n <= MAX_ROBOTS]
            if small or not self.lose_team_sizes:
                raise DecplmError(f"team sizes of the lose sweep must be between 2 and {MAX_ROBOTS} robots, got {list(self.lose_team_sizes)}")
        if self.contact_height is not None and not math.isfinite(self.contact_height):
            raise DecplmError(f"contact height must be a finite height above the ground [m], got {self.contact_height}")


def check_contact_height(config: SweepConfig) -> None:
    """Build every job's scene in memory at the sweep's contact height (no simulation), so that a height out of
    reach on one payload fails before hours of sweeping, naming the payload; nothing to check without one.

    Raises:
        DecplmError: a job's payload cannot take pads at that height (out of reach, or no force closure there).
    """
    from decplm.errors import DecplmError
    from decplm.usd.scene import SceneConfig, build_scene_stage

    if config.contact_height is None:
        return
    for payload, robots, mass in dict.fromkeys((j["payload"], j["robots"], j["mass"]) for j in sweep_jobs(config)):
        try:
            build_scene_stage(SceneConfig(payload=payload, robot_count=robots, mass=mass, contact_height=config.contact_height))
        except DecplmError as error:
            raise DecplmError(
                f"sweep at contact height {config.contact_height:g} m: the {payload} with {robots} robots"
                f"{'' if mass is None else f' at {mass:g} kg'} cannot be set up: {error}"
            ) from error


def check_ood_files(config: SweepConfig) -> None:
    """Build every ``ood_files`` job's scene in memory (no simulation), so that a payload file that cannot be read,
    or on which its team finds no force-closure set, fails before hours of sweeping, naming the file.

    Raises:
        DecplmError: a file's scene cannot be set up (the message says why).
    """
    from decplm.errors import DecplmError
    from decplm.usd.scene import SceneConfig, build_scene_stage

    if "ood" not in config.parts:
        return
    for path, robots, mass in config.ood_files:
        try:
            build_scene_stage(SceneConfig(payload=str(path), robot_count=robots, mass=mass, contact_height=config.contact_height))
        except DecplmError as error:
            raise DecplmError(f"sweep: {path} with {robots} robots cannot be set up: {error}") from error


def check_sweep(config: SweepConfig, low_level: str | None = None, reference_gains: dict | None = None) -> Callable[[str], dict]:
    """Check what a sweep needs before hours of sweeping, and return each policy's training context: the
    :class:`~decplm.sim.evaluation.EvaluationConfig` fields a policy spec runs with
    (:func:`decplm.sim.policy_sources.evaluation_context`, ``low_level`` over every policy's own, and for the
    ``reference`` the ``reference_gains`` of :func:`decplm.sim.evaluation.reference_gains`).

    Raises:
        DecplmError: reference gains without a swept reference, a contact height or an ``ood_files`` payload a job
            cannot be set up with, or a policy (or the ``low_level`` file) that cannot be read.
    """
    from decplm.errors import DecplmError
    from decplm.sim.policy_sources import evaluation_context, make_plm_policy

    gains = reference_gains or {}
    if gains and all(spec != "reference" for _, spec in config.policies):
        raise DecplmError("--reference-hold-gain, --reference-feedforward and --reference-tangential-hold-gain set the IK "
                          "reference's gains, and no swept policy is the reference: add --policy NAME=reference")
    check_contact_height(config)
    check_ood_files(config)
    for _, spec in config.policies:
        make_plm_policy(spec)  # fail on a bad policy (or --low-level file) before hours of sweeping
        evaluation_context(spec, low_level)
    return lambda spec: {**evaluation_context(spec, low_level), **(gains if spec == "reference" else {})}


def sweep_jobs(config: SweepConfig) -> list[dict]:
    """Every (part, policy, payload, robots, mass) the sweep runs, in order; mass None = the payload's own."""
    jobs = []
    for name, spec in config.policies:
        if "team" in config.parts:
            jobs += [dict(part="team", policy=name, spec=spec, payload="box", robots=n, mass=None) for n in config.team_sizes]
        if "mass" in config.parts:
            jobs += [dict(part="mass", policy=name, spec=spec, payload="box", robots=config.mass_robot_count, mass=float(m)) for m in config.masses]
        if "ood" in config.parts:
            jobs += [dict(part="ood", policy=name, spec=spec, payload=p, robots=OOD_TEAMS[p], mass=None) for p in config.ood_payloads]
            jobs += [dict(part="ood", policy=name, spec=spec, payload=str(path), robots=int(robots), mass=None if mass is None else float(mass))
                     for path, robots, mass in config.ood_files]
        if "lose" in config.parts:
            jobs += [dict(part="lose", policy=name, spec=spec, payload="box", robots=n, mass=None) for n in config.lose_team_sizes]
    return jobs


def low_level_label(provenance: dict | None) -> str:
    """How a row names its low-level policy: the source file's name and the first 12 hex digits of its SHA-256
    (``locomotion.pt@1a2b3c4d5e6f``), or ``held stance`` for the stand-in whose legs hold (no low level)."""
    if not provenance:
        return "held stance"
    return f"{Path(str(provenance.get('source'))).name}@{str(provenance.get('sha256') or 'unknown')[:12]}"


def arm_reference_label(fields: dict | None) -> str:
    """How a row names the arm reference its policy ran on, from the
    :data:`decplm.sim.plm_env.ARM_REFERENCE_FIELDS` values: ``ik: squeeze 0.06 m, hold 3/s, feed-forward 1`` for
    the IK reference (``PLMEnvConfig.arm_reference_ik``; ``, along the face 2/s`` appended where its tangential hold
    is on), ``static: squeeze S m, lift L m`` for the static poses, ``none`` for neither; empty for unknown (None)."""
    if not fields:
        return ""
    if fields.get("arm_reference_ik"):
        along = fields.get("arm_reference_tangential_hold_gain") or 0.0
        return (f"ik: squeeze {fields['arm_squeeze_reference']:g} m, hold {fields['arm_reference_base_hold_gain']:g}/s, "
                f"feed-forward {fields['arm_reference_feedforward']:g}" + (f", along the face {along:g}/s" if along else ""))
    if fields.get("arm_squeeze_reference") or fields.get("arm_lift_reference"):
        return f"static: squeeze {fields['arm_squeeze_reference']:g} m, lift {fields['arm_lift_reference']:g} m"
    return "none"


def expected_arm_references(config: SweepConfig, training_context: Callable[[str], dict] | None) -> dict[str, str]:
    """Each policy's :func:`arm_reference_label` as this sweep will run it (its training context over
    :class:`EvaluationConfig`'s defaults; nothing run)."""
    from decplm.sim.plm_env import ARM_REFERENCE_FIELDS

    labels = {}
    for name, spec in config.policies:
        context = training_context(spec) if training_context is not None else {}
        labels[name] = arm_reference_label({field: context.get(field, getattr(EvaluationConfig, field)) for field in ARM_REFERENCE_FIELDS})
    return labels


def expected_low_levels(config: SweepConfig, training_context: Callable[[str], dict] | None) -> dict[str, str]:
    """Each policy's :func:`low_level_label` as this sweep will run it (read from the checkpoints, nothing run)."""
    from decplm.sim.low_level import low_level_bundle

    labels = {}
    for name, spec in config.policies:
        path = (training_context(spec) if training_context is not None else {}).get("low_level_policy")
        labels[name] = low_level_label(low_level_bundle(path) if path else None)
    return labels


def read_rows(csv_path: str | Path) -> list[dict]:
    """Rows of a sweep CSV with numbers parsed (``normal_force_per_robot`` as a list); a CSV written before the
    ``low_level`` column existed reads it as empty (unknown), one written before the :data:`COUNTS` columns reads
    them as None."""
    csv_path = Path(csv_path)
    if not csv_path.exists():
        return []
    rows = []
    with open(csv_path, newline="") as file:
        for row in csv.DictReader(file):
            for key in ("robots", "episodes", "seed", "unstable_episodes"):
                row[key] = int(row[key])
            for key in ("mass", "lin_vel_error", "ang_vel_error", "height_error", "drop_rate", "fall_rate", "normal_force_mean", "wall_s"):
                row[key] = float(row[key]) if row[key] not in ("", "nan") else math.nan
            row["normal_force_per_robot"] = [float(v) for v in row["normal_force_per_robot"].split(";") if v]
            row["low_level"] = row.get("low_level") or ""
            row["arm_reference"] = row.get("arm_reference") or ""
            row["contact_height"] = float(row["contact_height"]) if row.get("contact_height") else None
            row["robot_loss_time"] = float(row["robot_loss_time"]) if row.get("robot_loss_time") else None
            row["lost_per_robot"] = [int(v) for v in (row.get("lost_per_robot") or "").split(";") if v]
            for key in COUNTS:
                row[key] = int(row[key]) if row.get(key) else None
            rows.append(row)
    return rows


def run_sweep(
    config: SweepConfig,
    out_dir: str | Path,
    make_policy: Callable[[str, str], Policy],
    commit: str = "unknown",
    on_job: Callable[[dict, int, int], None] | None = None,
    progress: Callable[[int], None] | None = None,
    training_context: Callable[[str], dict] | None = None,
) -> Path:
    """Run every job not yet in ``out_dir/sweep.csv`` (:func:`pending_jobs`) and append its row as it finishes.

    A CSV written before the ``low_level``, :data:`COUNTS` or ``arm_reference`` columns existed gets them (empty in its old rows) before
    the first new row.

    Args:
        config: what to run.
        out_dir: where ``sweep.csv`` and the authored scenes go.
        make_policy: ``(variant name, policy spec) -> Policy``.
        commit: recorded in each row.
        on_job: called ``(job, index, total)`` before each job (for a progress line).
        progress: passed to :func:`evaluate_plm` (control steps done).
        training_context: ``policy spec -> {EvaluationConfig field: value}``, what the policy was trained with
            (its low-level policy, contact-frame mode, lift reference); None: the defaults.

    Returns:
        The CSV path.

    Raises:
        DecplmError: the CSV holds rows of one of these policies evaluated on another low level or with another
            arm reference (:func:`arm_reference_label`), or rows at another contact height.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path = out_dir / "sweep.csv"
    jobs = pending_jobs(config, csv_path, expected_low_levels(config, training_context), expected_arm_references(config, training_context))
    _upgrade_header(csv_path)
    scenes = out_dir / "scenes"
    scenes.mkdir(exist_ok=True)
    policies: dict[str, Policy] = {}
    for index, job in enumerate(jobs):
        evaluation = EvaluationConfig(
            payload=job["payload"], robot_count=job["robots"], mass=job["mass"], episodes=config.episodes,
            world_count=config.world_count, seed=config.seed, device=config.device, episode_length=config.episode_length,
            contact_height=config.contact_height, robot_loss_time=config.lose_time if job["part"] == "lose" else None,
            **(training_context(job["spec"]) if training_context is not None else {}),
        )
        if on_job is not None:
            on_job(job, index, len(jobs))
        if job["policy"] not in policies:
            policies[job["policy"]] = make_policy(job["policy"], job["spec"])
        start = time.perf_counter()
        result = evaluate_plm(evaluation, policies[job["policy"]], progress=progress, work_dir=scenes)
        summary = result.summary
        forces = summary["normal_force_per_robot"]
        row = {
            "part": job["part"], "policy": job["policy"], "payload": job["payload"], "robots": job["robots"],
            "mass": summary["mass"], "contact_height": "" if config.contact_height is None else config.contact_height,
            "episodes": summary["episodes"], "seed": config.seed,
            **{name: summary[name] for name, _ in METRICS},
            "normal_force_mean": float(np.mean(finite)) if (finite := [f for f in forces if math.isfinite(f)]) else math.nan,
            "normal_force_per_robot": ";".join(f"{f:.4g}" for f in forces),
            "unstable_episodes": summary["unstable_episodes"], "device": summary["device"],
            "wall_s": round(time.perf_counter() - start, 2), "commit": commit, "low_level": low_level_label(summary.get("low_level")),
            **{key: summary[key] for key in COUNTS}, "arm_reference": arm_reference_label(summary.get("arm_reference")),
            "robot_loss_time": summary["robot_loss"]["time"] if "robot_loss" in summary else "",
            "lost_per_robot": ";".join(str(n) for n in summary["robot_loss"]["lost_per_robot"]) if "robot_loss" in summary else "",
        }
        new_file = not csv_path.exists()
        with open(csv_path, "a", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=COLUMNS)
            if new_file:
                writer.writeheader()
            writer.writerow(row)
    return csv_path


def _upgrade_header(csv_path: Path) -> None:
    """Rewrite a CSV whose header is not :data:`COLUMNS` (an older sweep's) with it; missing fields stay empty."""
    if not csv_path.exists():
        return
    with open(csv_path, newline="") as file:
        reader = csv.DictReader(file)
        if reader.fieldnames == list(COLUMNS):
            return
        rows = list(reader)
    with open(csv_path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=COLUMNS, restval="", extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


def pending_jobs(
    config: SweepConfig, csv_path: str | Path, low_levels: dict[str, str] | None = None, arm_references: dict[str, str] | None = None,
) -> list[dict]:
    """Jobs of ``config`` whose row is not in the CSV yet (mass None matches the payload's own mass row).

    ``low_levels`` (policy name -> :func:`low_level_label`, as :func:`expected_low_levels` gives) and
    ``arm_references`` (policy name -> :func:`arm_reference_label`, :func:`expected_arm_references`), if given, are
    checked against the rows already there: a sweep never mixes one policy's rows from two low levels or two arm
    references (rows that do not record theirs pass).

    Raises:
        DecplmError: a row of one of the policies names another low level or arm reference, or the CSV's rows are
            at another contact height.
    """
    from decplm.errors import DecplmError

    rows = read_rows(csv_path)
    heights = {row["contact_height"] for row in rows}
    if rows and heights != {config.contact_height}:
        def name(h):
            return "the default contact heights" if h is None else f"contact height {h:g} m"
        raise DecplmError(
            f"{csv_path} holds rows at {' and '.join(sorted(map(name, heights)))}, and this sweep runs at "
            f"{name(config.contact_height)}: give the sweep another --out, or the --contact-height those rows used"
        )
    times = {row["robot_loss_time"] for row in rows if row["part"] == "lose"}
    if "lose" in config.parts and times - {config.lose_time}:
        raise DecplmError(
            f"{csv_path} holds lose rows with a robot lost at {', '.join(f'{t:g} s' for t in sorted(times - {config.lose_time}))}, and this "
            f"sweep loses it at {config.lose_time:g} s: give the sweep another --out, or the --lose-robot those rows used"
        )
    # (column, expected label per policy, the message's middle, the remedy): a CSV never mixes one policy's rows of two
    kept = (("low_level", low_levels, "on the low level {got}, and this sweep runs it on {want}", "the --low-level those rows used"),
            ("arm_reference", arm_references, "with the arm reference {got!r}, and this sweep runs it with {want!r}",
             "the reference gains those rows used"))
    for row in rows:
        for column, labels, middle, remedy in kept:
            expected = (labels or {}).get(row["policy"])
            if expected is not None and row[column] and row[column] != expected:
                raise DecplmError(f"{csv_path} holds {row['policy']!r} rows evaluated {middle.format(got=row[column], want=expected)}: "
                                  f"give the sweep another --out, or {remedy}")
    have = {(r["part"], r["policy"], r["payload"], r["robots"], r["episodes"], r["seed"], r["mass"]) for r in rows}
    have_any_mass = {k[:-1] for k in have}
    out = []
    for job in sweep_jobs(config):
        base = (job["part"], job["policy"], job["payload"], job["robots"], config.episodes, config.seed)
        if job["mass"] is None and base in have_any_mass:
            continue
        if job["mass"] is not None and base + (job["mass"],) in have:
            continue
        out.append(job)
    return out


# ----------------------------------------------------------------------------------------------------
# figures and tables
# ----------------------------------------------------------------------------------------------------


def _contact_frame_mode(policy: str) -> str | None:
    return "cf_init" if "cf_init" in policy else ("cf+" if "cf+" in policy else None)


def plot_sweep(rows: list[dict], out_dir: str | Path) -> list[Path]:
    """Figures of a sweep's rows: metrics vs team size, metrics vs mass, normal force per robot after lift.

    Returns:
        The PNG files written (parts with no rows are skipped).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    policies = sorted({r["policy"] for r in rows})
    lost_at = sorted({r["robot_loss_time"] for r in rows if r["part"] == "lose" and r["robot_loss_time"] is not None})
    lose_label = f"team size N, one robot lost at {', '.join(f'{t:g}' for t in lost_at)} s"
    for part, x_key, x_label, paper in (("team", "robots", "team size N", PAPER_TEAM), ("mass", "mass", "payload mass [kg]", None),
                                        ("lose", "robots", lose_label, None)):
        part_rows = [r for r in rows if r["part"] == part]
        if not part_rows:
            continue
        figure, axes = plt.subplots(1, len(METRICS), figsize=(4.0 * len(METRICS), 3.4))
        for ax, (metric, label) in zip(axes, METRICS):
            for policy in policies:
                mine = sorted((r for r in part_rows if r["policy"] == policy), key=lambda r: r[x_key])
                if mine:
                    (line,) = ax.plot([r[x_key] for r in mine], [r[metric] for r in mine], marker="o", label=policy)
                    # The lose part beside the same policy's team rows (none lost), where the sweep has them.
                    whole = sorted((r for r in rows if part == "lose" and r["part"] == "team" and r["policy"] == policy
                                    and r["robots"] >= min(m["robots"] for m in mine)), key=lambda r: r["robots"])
                    if whole:
                        ax.plot([r["robots"] for r in whole], [r[metric] for r in whole], linestyle="--", marker=".",
                                color=line.get_color(), label=f"{policy}, none lost")
            if part == "team" and metric in PAPER_TEAM:
                points = PAPER_TEAM[metric]
                ax.plot(list(points), list(points.values()), "kx", markersize=9, label="paper (approx.)")
            if part == "mass" and metric in PAPER_MASS:
                for (mode, mass), value in PAPER_MASS[metric].items():
                    ax.plot([mass], [value], "kx" if mode == "cf+" else "k+", markersize=9, label=f"paper {mode}")
            ax.set_xlabel(x_label)
            ax.set_title(label, fontsize=10)
            ax.grid(alpha=0.3)
        # One legend for the figure, on the first panel: the paper's markers are on some panels only (the mass figure's
        # on the drop and failure panels).
        entries: dict = {}
        for ax in axes:
            for handle, label in zip(*ax.get_legend_handles_labels()):
                entries.setdefault(label, handle)
        axes[0].legend(list(entries.values()), list(entries), fontsize=8)
        figure.suptitle(f"box, {'2 kg, ' if part in ('team', 'lose') else ''}{rows[0]['episodes']} episodes per point")
        figure.tight_layout()
        path = out_dir / f"sweep_{part}.png"
        figure.savefig(path, dpi=110)
        plt.close(figure)
        written.append(path)

    force_parts = [(p, k, lab) for p, k, lab in (("team", "robots", "team size N"), ("mass", "mass", "payload mass [kg]"))
                   if any(r["part"] == p for r in rows)]
    if force_parts:
        figure, axes = plt.subplots(1, len(force_parts), figsize=(6.5 * len(force_parts), 3.6), squeeze=False)
        for ax, (part, x_key, x_label) in zip(axes[0], force_parts):
            xs = sorted({r[x_key] for r in rows if r["part"] == part})
            width = 0.8 / max(len(policies), 1)
            for k, policy in enumerate(policies):
                by_x = {r[x_key]: r for r in rows if r["part"] == part and r["policy"] == policy}
                positions = [i + (k - (len(policies) - 1) / 2) * width for i, x in enumerate(xs) if x in by_x]
                values = [by_x[x]["normal_force_mean"] for x in xs if x in by_x]
                spread = [np.ptp(by_x[x]["normal_force_per_robot"]) / 2 if by_x[x]["normal_force_per_robot"] else 0.0 for x in xs if x in by_x]
                ax.bar(positions, values, width=width, yerr=spread, capsize=2, label=policy)
            ax.set_xticks(range(len(xs)))
            ax.set_xticklabels([f"{x:g}" for x in xs])
            ax.set_xlabel(x_label)
            ax.set_ylabel("pad normal force after lift [N]")
            ax.set_title("mean per robot (bar: half the spread across robots)", fontsize=9)
            ax.grid(alpha=0.3, axis="y")
        axes[0][0].legend(fontsize=8)
        figure.tight_layout()
        path = out_dir / "sweep_normal_force.png"
        figure.savefig(path, dpi=110)
        plt.close(figure)
        written.append(path)
    return written


def _fmt(value: float, digits: int) -> str:
    return "—" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def ood_table_markdown(rows: list[dict]) -> str:
    """The out-of-distribution payloads as a Markdown table, ours beside the paper's (SPEC 6) where it has one."""
    lines = [
        "| payload | robots | mass [kg] | policy | lin. vel. err. [m/s] | yaw-rate err. [rad/s] | height err. [m] | drop [%] | falls [%] | episodes |",
        "| --- | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in sorted((r for r in rows if r["part"] == "ood"), key=lambda r: (r["robots"], r["payload"], r["policy"])):
        lines.append(
            f"| {r['payload']} | {r['robots']} | {r['mass']:g} | {r['policy']} | {_fmt(r['lin_vel_error'], 3)} | "
            f"{_fmt(r['ang_vel_error'], 3)} | {_fmt(r['height_error'], 3)} | {_fmt(r['drop_rate'], 1)} | {_fmt(r['fall_rate'], 1)} | {r['episodes']} |"
        )
    for (payload, policy), paper in PAPER_OOD.items():
        robots = OOD_TEAMS[payload]
        lines.append(
            f"| {payload} | {robots} | — | paper ({policy}) | {paper['lin_vel_error']:.3f} | {paper['ang_vel_error']:.3f} | "
            f"{paper['height_error']:.3f} | {paper['drop_rate']:.1f} | {paper['fall_rate']:.1f} | 500 |"
        )
    return "\n".join(lines) + "\n"


def write_sweep_outputs(csv_path: str | Path, out_dir: str | Path) -> list[Path]:
    """Figures and ``ood_table.md`` from a sweep CSV; returns the files written."""
    rows = read_rows(csv_path)
    out_dir = Path(out_dir)
    written = plot_sweep(rows, out_dir)
    if any(r["part"] == "ood" for r in rows):
        table = out_dir / "ood_table.md"
        table.write_text(ood_table_markdown(rows))
        written.append(table)
    summary = out_dir / "sweep_summary.json"
    summary.write_text(json.dumps(rows, indent=1, default=float) + "\n")
    written.append(summary)
    return written
