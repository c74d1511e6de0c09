"""The paper's sweeps: team sizes, payload masses and out-of-distribution payloads, into a CSV and figures.

A sweep is a list of jobs (one configuration each, :func:`decplm.sim.evaluation.evaluate_plm`), in these parts:

* ``team``: the box (2 kg; 0.5 x 0.4 x 0.7 m for N = 2, 1.0 x 1.5 x 0.7 m otherwise), N = 2..10;
* ``mass``: the box at masses 2..20 kg with each of ``mass_team_sizes`` (default 2 robots; the paper's figure: 2..10);
* ``ood``: the log (2 robots), the barrel (3) and the couch (5) at their own masses, and any payload files given
  (``ood_files``: a payload USD or a mesh, :mod:`decplm.usd.mesh_payload`, each with its team size and mass);
* ``lose``: beyond the paper, the box with N = 3..10 robots of which one, drawn per episode, lets go and stands still
  at ``lose_time`` (8 s: mid-carry) while the others, told nothing, carry on
  (:attr:`decplm.sim.evaluation.EvaluationConfig.robot_loss_time`).

Every job is run for every policy (variant); a policy's ``team``, ``mass`` and ``lose`` jobs of one team size run
together in one environment, a block of worlds each (:attr:`SweepConfig.batch_jobs`). Rows are appended to ``sweep.csv`` as
jobs finish and a job whose row is already there is skipped, so a sweep cut off by a time limit continues where it
stopped. The figures, the out-of-distribution table and the comparison with the paper's numbers are
:mod:`decplm.sim.report`'s, made from the CSV alone (:func:`write_sweep_outputs`).
"""

from __future__ import annotations

import csv
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from decplm.sim.evaluation import MIN_ROBOTS, EvaluationConfig, Policy, WorldBlock, evaluate_plm, evaluate_plm_together
from decplm.sim.policy_sources import fixed_team_size
from decplm.sim.scene import SolverConfig
from decplm.time_limit import TimeLimit
from decplm.usd.contacts import friction_hold_force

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
FRICTION_HOLD_COLUMNS = ("friction_hold_force", "friction_hold_force_min", "friction_hold_force_max")
"""The normal force [N] each pad must press with for friction alone to hold the row's payload
(:func:`friction_hold_force`: m g / (μ · pads), one pad per robot), at the pad-payload friction μ the evaluation
simulates (:func:`pad_payload_friction`): the evaluation draws the pads' μ per world from
:attr:`decplm.kernels.randomization.RandomizationConfig.friction_range`, U(0.6, 1.0), so the first is at the range's
middle (0.8), ``_min`` at its highest μ (1.0) and ``_max`` at its lowest (0.6)."""
COLUMNS = (
    "part", "policy", "payload", "robots", "mass", "contact_height", "episodes", "seed", "lin_vel_error", "ang_vel_error",
    "height_error", "drop_rate", "fall_rate", "normal_force_mean", "normal_force_per_robot", "unstable_episodes",
    "device", "wall_s", "commit", "low_level", *COUNTS, "arm_reference", "robot_loss_time", "lost_per_robot",
    *FRICTION_HOLD_COLUMNS, "solver", "least_robot_gap",
)
"""The CSV's columns; ``low_level`` names the frozen low-level policy a row ran on (:func:`low_level_label`),
``robot_loss_time`` the time [s] a ``lose`` row's robot was lost at (empty: none lost) and ``lost_per_robot`` how many
of its episodes lost each robot index (``;``-separated; the episodes that ended before the loss lost none),
``arm_reference`` the arm reference and its gains (:func:`arm_reference_label`),
``contact_height`` the pads' height above the ground that the sweep asked for (empty: each payload's default),
:data:`FRICTION_HOLD_COLUMNS` the pad force friction alone would need, beside ``normal_force_mean``, ``solver`` the
physics' solver settings (:func:`solver_label`), ``least_robot_gap`` the median episode's least distance [m]
between two robots' leg segments (:func:`decplm.evaluation_metrics.summarize`; empty for one robot)."""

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
    mass_team_sizes: tuple[int, ...] = (2,)
    """Team sizes of the ``mass`` part: every mass is run with each (the paper's figure: 2..10 robots)."""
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
    solver: dict | None = None
    """:class:`~decplm.sim.scene.SolverConfig` fields to change in every job (:attr:`EvaluationConfig.solver`); None:
    the defaults. A CSV holds one policy's rows of one solver setting only (the ``solver`` column)."""
    batch_jobs: bool = True
    """Evaluate a policy's ``team``, ``mass`` and ``lose`` jobs of one team size together, a block of worlds each in
    one environment (:func:`job_batches`): one scene build and one captured step for up to seven, and the device's
    worlds busy side by side. Each row is still its own ``episodes`` episodes; only its random draws differ from a job run
    alone (those of its block's worlds), and its ``wall_s`` is the batch's wall time shared out. False: one job at
    a time."""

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

        for part, sizes in (("team", self.team_sizes), ("mass", self.mass_team_sizes)):
            if not sizes and part in self.parts:
                raise DecplmError(f"the {part} part needs at least one team size")
            if bad := [n for n in sizes if not MIN_ROBOTS <= n <= MAX_ROBOTS]:
                raise DecplmError(f"team sizes of the {part} part must be between {MIN_ROBOTS} and {MAX_ROBOTS} robots, got {bad[0]}")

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


def pad_payload_friction(env) -> tuple[float, float, float]:
    """The pad-payload friction coefficient [-] an evaluation env simulates, as (nominal, lowest, highest).

    MuJoCo takes the larger of a contact pair's two coefficients. The pads' is drawn per world from
    ``env.randomization_config.friction_range`` when the env randomizes (nominal: the range's middle, the draw's
    mean), else it is the pads' authored one; the payload's is its shapes' lowest (built-in payloads: 0.5, below the
    pads' range, so the pads' decides)."""
    mu = env.model.shape_material_mu.numpy()
    payload = float(mu[env.scene.payload_shapes[0]].min())
    if env.config.randomize:
        low, high = (float(v) for v in env.randomization_config.friction_range)
    else:
        low = high = float(mu[env.scene.pad_shape[0, 0]])
    return max(payload, (low + high) / 2), max(payload, low), max(payload, high)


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


def check_sweep(
    config: SweepConfig, low_level: str | None = None, reference_gains: dict | None = None, arm_reference: dict | None = None
) -> Callable[[str], dict]:
    """Check what a sweep needs before hours of sweeping, and return each policy's training context: the
    :class:`~decplm.sim.evaluation.EvaluationConfig` fields a policy spec runs with
    (:func:`decplm.sim.policy_sources.evaluation_context`, ``low_level`` over every policy's own, for the
    ``reference`` the ``reference_gains`` of :func:`decplm.sim.evaluation.reference_gains`, and over every policy's
    own arm reference the ``arm_reference`` fields of :func:`decplm.sim.evaluation.arm_reference_overrides`).

    Raises:
        DecplmError: reference gains without a swept reference, a contact height or an ``ood_files`` payload a job
            cannot be set up with, a policy (or the ``low_level`` file) that cannot be read, or an arm reference a
            policy cannot run with.
    """
    from decplm.errors import DecplmError
    from decplm.sim.plm_env import ARM_REFERENCE_FIELDS, PLMEnvConfig
    from decplm.sim.policy_sources import evaluation_context, make_plm_policy

    gains = reference_gains or {}
    if gains and all(spec != "reference" for _, spec in config.policies):
        raise DecplmError("--reference-hold-gain, --reference-feedforward and --reference-tangential-hold-gain set the IK "
                          "reference's gains, and no swept policy is the reference: add --policy NAME=reference")
    check_contact_height(config)
    check_ood_files(config)

    def context(spec: str) -> dict:
        return {**evaluation_context(spec, low_level), **(gains if spec == "reference" else {}), **(arm_reference or {})}

    for name, spec in config.policies:
        make_plm_policy(spec)  # fail on a bad policy (or --low-level file) before hours of sweeping
        reference = {field: value for field, value in context(spec).items() if field in ARM_REFERENCE_FIELDS}
        try:
            PLMEnvConfig(**reference)  # its checks, before any job
        except DecplmError as exc:
            raise DecplmError(f"{name} cannot run on that arm reference: {exc}") from exc
    return context


def sweep_jobs(config: SweepConfig) -> list[dict]:
    """Every (part, policy, payload, robots, mass) the sweep runs, in order; mass None = the payload's own. A
    policy that acts for one team size only (the centralized baseline's) runs the jobs of that size
    (:func:`skipped_jobs` names the rest)."""
    return [job for job in _all_jobs(config) if _fits(job)]


def skipped_jobs(config: SweepConfig) -> list[str]:
    """What :func:`sweep_jobs` leaves out and why, one line a policy."""
    lines = []
    for name, spec in config.policies:
        team = fixed_team_size(spec)
        left = sorted({j["robots"] for j in _all_jobs(config) if j["policy"] == name and not _fits(j)})
        if left:
            lines.append(f"{name} acts for a team of {team} only (centralized): its jobs with "
                         f"{', '.join(map(str, left))} robots are skipped")
    return lines


def _fits(job: dict) -> bool:
    team = fixed_team_size(job["spec"])
    return team is None or job["robots"] == team


def _all_jobs(config: SweepConfig) -> list[dict]:
    jobs = []
    for name, spec in config.policies:
        if "team" in config.parts:
            jobs += [dict(part="team", policy=name, spec=spec, payload="box", robots=n, mass=None) for n in config.team_sizes]
        if "mass" in config.parts:
            jobs += [dict(part="mass", policy=name, spec=spec, payload="box", robots=n, mass=float(m))
                     for n in config.mass_team_sizes for m in config.masses]
        if "ood" in config.parts:
            jobs += [dict(part="ood", policy=name, spec=spec, payload=p, robots=OOD_TEAMS[p], mass=None) for p in config.ood_payloads]
            jobs += [dict(part="ood", policy=name, spec=spec, payload=str(path), robots=int(robots), mass=None if mass is None else float(mass))
                     for path, robots, mass in config.ood_files]
        if "lose" in config.parts:
            jobs += [dict(part="lose", policy=name, spec=spec, payload="box", robots=n, mass=None) for n in config.lose_team_sizes]
    return jobs


SOLVER_LABEL_FIELDS = ("cone", "impratio", "iterations", "ls_iterations", "tolerance", "ls_tolerance", "physics_dt", "integrator")
"""The :class:`~decplm.sim.scene.SolverConfig` fields that change the physics, which :func:`solver_label` names."""
SOLVER_LABEL_FIELDS_WHEN_SET = ("algorithm",)
"""Physics fields added after rows were first written: :func:`solver_label` names them only where they are not None,
so the labels of earlier rows, and of rows on the defaults, stay as they were."""


def solver_label(overrides: dict | None) -> str:
    """The physics settings of the defaults with ``overrides`` (:attr:`SweepConfig.solver`) as compact JSON, in
    absolute values so that a row keeps its meaning when a default changes: ``{"cone":"elliptic","impratio":10.0,...}``."""
    solver = replace(SolverConfig(), **(overrides or {}))
    label = {name: getattr(solver, name) for name in SOLVER_LABEL_FIELDS}
    chosen = {name: getattr(solver, name) for name in SOLVER_LABEL_FIELDS_WHEN_SET}
    label.update({name: value for name, value in chosen.items() if value is not None})
    return json.dumps(label, separators=(",", ":"))


def low_level_label(provenance: dict | None) -> str:
    """How a row names its low-level policy: the source file's name and the first 12 hex digits of its SHA-256
    (``locomotion.pt@1a2b3c4d5e6f``), or ``held stance`` for the stand-in whose legs hold (no low level)."""
    if not provenance:
        return "held stance"
    return f"{Path(str(provenance.get('source'))).name}@{str(provenance.get('sha256') or 'unknown')[:12]}"


def low_level_file_label(path: str | Path) -> str:
    """:func:`low_level_label` of a low-level checkpoint file: its name and the first 12 hex digits of its SHA-256."""
    from decplm.checkpoints import file_sha256

    return low_level_label({"source": str(path), "sha256": file_sha256(path)})


def arm_reference_label(fields: dict | None) -> str:
    """How a row names the arm reference its policy ran on, from the
    :data:`decplm.sim.plm_env.ARM_REFERENCE_FIELDS` values: ``ik: squeeze 0.06 m, hold 3/s, feed-forward 1`` for
    the IK reference (``PLMEnvConfig.arm_reference_ik``; ``, along the face 2/s`` appended where its tangential hold
    is on, ``, grip G m/(N s) xM from F N`` where its grip loop is), ``static: squeeze S m, lift L m`` for the static poses, ``none`` for neither; empty for unknown (None)."""
    if not fields:
        return ""
    if fields.get("arm_reference_ik"):
        along = fields.get("arm_reference_tangential_hold_gain") or 0.0
        grip = fields.get("arm_reference_grip_gain") or 0.0
        grip_text = (f", grip {grip:g} m/(N s) x{fields.get('arm_reference_grip_margin', 0.0):g} "
                     f"from {fields.get('arm_reference_grip_floor', 0.0):g} N") if grip else ""
        return (f"ik: squeeze {fields['arm_squeeze_reference']:g} m, hold {fields['arm_reference_base_hold_gain']:g}/s, "
                f"feed-forward {fields['arm_reference_feedforward']:g}" + (f", along the face {along:g}/s" if along else "") + grip_text)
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
    them as None, one before the :data:`FRICTION_HOLD_COLUMNS` those as NaN."""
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
            for key in (*FRICTION_HOLD_COLUMNS, "least_robot_gap"):
                row[key] = float(row[key]) if row.get(key) not in (None, "", "nan") else math.nan
            row["normal_force_per_robot"] = [float(v) for v in row["normal_force_per_robot"].split(";") if v]
            row["low_level"] = row.get("low_level") or ""
            row["arm_reference"] = row.get("arm_reference") or ""
            row["solver"] = row.get("solver") or ""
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
    on_job: Callable[[list[dict], int, int], None] | None = None,
    progress: Callable[[int], None] | None = None,
    training_context: Callable[[str], dict] | None = None,
    time_limit: TimeLimit | None = None,
) -> Path:
    """Run every job not yet in ``out_dir/sweep.csv`` (:func:`pending_jobs`) and append its row as it finishes.

    With ``time_limit`` it starts a batch of jobs (:func:`job_batches`) only where it is expected to end before the
    limit (:func:`batch_fits`) and otherwise stops, every finished row written: the same call again goes on. The
    call's first batch, which nothing estimates yet, runs its first configuration alone first.

    A CSV written before the ``low_level``, :data:`COUNTS`, ``arm_reference`` or :data:`FRICTION_HOLD_COLUMNS`
    columns existed gets them (empty in its old rows) before the first new row.

    Args:
        config: what to run.
        out_dir: where ``sweep.csv`` and the authored scenes go.
        make_policy: ``(variant name, policy spec) -> Policy``.
        commit: recorded in each row.
        on_job: called ``(batch, done, total)`` before each batch of jobs (:func:`job_batches`; one job each with
            ``batch_jobs`` off), with the number of jobs done before it and of all (for a progress line).
        progress: passed to :func:`evaluate_plm` (control steps done).
        training_context: ``policy spec -> {EvaluationConfig field: value}``, what the policy was trained with
            (its low-level policy, contact-frame mode, lift reference); None: the defaults.
        time_limit: the wall-clock budget (:class:`decplm.time_limit.TimeLimit`); None: none.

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
    index = 0
    cost: float | None = None  # wall seconds per (configuration x robot) of the last batch
    queue = job_batches(jobs) if config.batch_jobs else [[job] for job in jobs]
    while queue:
        batch = queue.pop(0)
        if time_limit is not None and cost is None and len(batch) > 1:
            # Nothing to estimate a batch from yet: its first configuration runs alone and times the rest.
            queue.insert(0, batch[1:])
            batch = batch[:1]
        job = batch[0]
        if time_limit is not None and not batch_fits(time_limit, cost, len(batch) * job["robots"]):
            # stderr: the CLI silences file descriptor 1 while the jobs run (MuJoCo-Warp's native printf)
            print(f"decplm: sweep: stopped before the time limit with {len(jobs) - index} of {len(jobs)} jobs to run; "
                  "the same command goes on where it stopped", file=sys.stderr)
            break
        evaluation = EvaluationConfig(
            payload=job["payload"], robot_count=job["robots"], mass=job["mass"] if len(batch) == 1 else None,
            episodes=config.episodes, world_count=config.world_count, seed=config.seed, device=config.device,
            episode_length=config.episode_length, contact_height=config.contact_height,
            robot_loss_time=config.lose_time if job["part"] == "lose" and len(batch) == 1 else None, solver=config.solver,
            **(training_context(job["spec"]) if training_context is not None else {}),
        )
        if on_job is not None:
            on_job(batch, index, len(jobs))
        index += len(batch)
        if job["policy"] not in policies:
            policies[job["policy"]] = make_policy(job["policy"], job["spec"])
        start = time.perf_counter()
        if len(batch) == 1:
            results = [evaluate_plm(evaluation, policies[job["policy"]], progress=progress, work_dir=scenes)]
        else:
            blocks = [WorldBlock(member["mass"], config.lose_time if member["part"] == "lose" else None) for member in batch]
            results = evaluate_plm_together(evaluation, blocks, policies[job["policy"]], progress=progress, work_dir=scenes)
        wall = (time.perf_counter() - start) / len(batch)
        cost = wall / job["robots"]
        for member, result in zip(batch, results):
            _append_row(csv_path, config, member, result, evaluation.solver, wall, commit)
    return csv_path


def batch_fits(time_limit: TimeLimit, cost: float | None, size: int) -> bool:
    """Whether a batch of ``size`` configuration-robots (configurations times team size) is expected to end before
    the limit: :data:`decplm.time_limit.SAFETY_FACTOR` times ``cost`` (the last batch's seconds per
    configuration-robot) times ``size``, plus :data:`decplm.time_limit.SLACK`. Before the first batch (``cost``
    None) there is nothing to estimate from: it runs where more than the slack is left."""
    from decplm.time_limit import SAFETY_FACTOR, SLACK

    need = SLACK + (SAFETY_FACTOR * cost * size if cost is not None else 0.0)
    return time_limit.remaining() > need


def job_batches(jobs: list[dict]) -> list[list[dict]]:
    """``jobs`` in groups that one environment evaluates together (:func:`decplm.sim.evaluation.evaluate_plm_together`):
    a policy's ``team``, ``mass`` and ``lose`` jobs of one payload and team size differ only in what one world can
    have alone (the payload's mass, a robot lost), so they run side by side as blocks of worlds; every ``ood`` job is
    a group of its own. Groups in the order of their first job."""
    groups: dict[tuple, list[dict]] = {}
    for number, job in enumerate(jobs):
        together = job["part"] in ("team", "mass", "lose")
        key = (job["policy"], job["payload"], job["robots"]) if together else (number,)
        groups.setdefault(key, []).append(job)
    return list(groups.values())


def _append_row(csv_path: Path, config: SweepConfig, job: dict, result, solver: dict | None, wall: float, commit: str) -> None:
    """Append ``job``'s row, from its evaluation ``result``, to the CSV (its header first into a new file)."""
    row = _summary_row({**result.summary, "robots": job["robots"], "seed": config.seed}, job["part"], job["policy"], job["payload"],
                       config.contact_height, solver_label(solver), wall, commit, pad_payload_friction(result.env))
    _write_rows(csv_path, [row])


def _write_rows(csv_path: Path, rows: list[dict]) -> None:
    """Append ``rows`` to the CSV, its header first into a new file."""
    new_file = not csv_path.exists()
    with open(csv_path, "a", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=COLUMNS)
        if new_file:
            writer.writeheader()
        writer.writerows(rows)


def _summary_row(summary: dict, part: str, policy: str, payload: str, contact_height: float | None, solver: str, wall: float,
                 commit: str, friction: tuple[float, ...]) -> dict:
    """A CSV row (:data:`COLUMNS`) of an evaluation's summary. ``friction``: the pads' μ (nominal, lowest, highest), as
    :func:`pad_payload_friction` gives it; one pad a robot."""
    forces = summary["normal_force_per_robot"]
    hold = [friction_hold_force(summary["mass"], summary["robots"], mu) for mu in friction]
    return {
        "part": part, "policy": policy, "payload": payload, "robots": summary["robots"],
        "mass": summary["mass"], "contact_height": "" if contact_height is None else contact_height,
        "episodes": summary["episodes"], "seed": summary["seed"],
        **{name: summary[name] for name, _ in METRICS},
        "normal_force_mean": float(np.mean(finite)) if (finite := [f for f in forces if math.isfinite(f)]) else math.nan,
        "normal_force_per_robot": ";".join(f"{f:.4g}" for f in forces),
        "unstable_episodes": summary["unstable_episodes"], "device": summary["device"],
        "wall_s": round(wall, 2), "commit": commit, "low_level": low_level_label(summary.get("low_level")),
        **{key: summary[key] for key in COUNTS}, "arm_reference": arm_reference_label(summary.get("arm_reference")),
        "robot_loss_time": summary["robot_loss"]["time"] if "robot_loss" in summary else "",
        "lost_per_robot": ";".join(str(n) for n in summary["robot_loss"]["lost_per_robot"]) if "robot_loss" in summary else "",
        # nominal at the middle μ, the least force at the highest μ, the most at the lowest
        **dict(zip(FRICTION_HOLD_COLUMNS, (round(hold[0], 4), round(hold[2], 4), round(hold[1], 4)))),
        "solver": solver,
        "least_robot_gap": round(gap, 4) if math.isfinite(gap := summary.get("least_robot_gap", math.nan)) else "",
    }


def add_evaluations(
    config: SweepConfig,
    csv_path: str | Path,
    evaluations: list[tuple[str, str | Path]],
    training_context: Callable[[str], dict] | None = None,
) -> list[dict]:
    """Append ``decplm eval plm`` JSONs to the sweep's CSV as rows of ``part``, so that a configuration evaluated on
    its own (one process a configuration, side by side on a GPU) joins the sweep and the sweep skips it as done.

    Each ``(part, path)`` must be a row the sweep could have run: its policy (the JSON's ``policy``) one of
    ``config.policies``' specs, its episodes and seed the sweep's, its low level, arm reference and solver settings
    those the sweep expects of that policy (as :func:`pending_jobs` checks), no such row in the CSV yet, and
    ``lose`` with a robot lost at ``config.lose_time``. The wall time is left empty (``nan``: the JSON has none).
    The friction-hold columns are computed at the evaluation's default pad friction range
    (:attr:`decplm.kernels.randomization.RandomizationConfig.friction_range`), as a sweep of a built-in payload
    computes them.

    Returns:
        The rows written.

    Raises:
        DecplmError: a file is missing or is not an evaluation JSON, or its row does not fit the sweep (the message
            names what differs).
    """
    from decplm.errors import DecplmError
    from decplm.kernels.randomization import RandomizationConfig

    csv_path = Path(csv_path)
    low_levels = expected_low_levels(config, training_context)
    arm_references = expected_arm_references(config, training_context)
    solver = solver_label(config.solver)
    low, high = RandomizationConfig().friction_range
    friction = ((low + high) / 2, low, high)

    def key(r):
        return r["part"], r["policy"], str(r["payload"]), int(r["robots"]), int(r["episodes"]), int(r["seed"]), float(r["mass"])

    have = {key(r) for r in read_rows(csv_path)}
    rows = []
    for part, path in evaluations:
        path = Path(path)
        if part not in SWEEP_PARTS:
            raise DecplmError(f"--add-eval {part}={path}: unknown sweep part {part!r}; choose from {', '.join(SWEEP_PARTS)}")
        try:
            summary = json.loads(path.read_text())
        except (OSError, ValueError) as error:
            raise DecplmError(f"--add-eval {part}={path}: cannot read it as a decplm eval plm JSON ({error})") from error
        missing = [key for key in ("policy", "payload", "robots", "mass", "episodes", "seed", "device", "commit",
                                   "normal_force_per_robot", *COUNTS, *(name for name, _ in METRICS)) if key not in summary]
        if missing:
            raise DecplmError(f"--add-eval {part}={path}: not a decplm eval plm JSON (no {', '.join(missing)})")
        names = [name for name, spec in config.policies if _same_policy(spec, summary["policy"])]
        if not names:
            raise DecplmError(f"--add-eval {part}={path}: it evaluated {summary['policy']!r}, which is none of this sweep's "
                              f"policies ({', '.join(spec for _, spec in config.policies)})")
        name = names[0]
        loss = summary.get("robot_loss")
        problems = []
        if (summary["episodes"], summary["seed"]) != (config.episodes, config.seed):
            problems.append(f"{summary['episodes']} episodes at seed {summary['seed']}, and this sweep runs {config.episodes} at seed {config.seed}")
        if (part == "ood") == (summary["payload"] == "box"):
            problems.append(f"a {part} row on the {summary['payload']}" + (" (the box is the team, mass and lose parts' payload)" if part == "ood" else ""))
        if (part == "lose") != (loss is not None) or (loss is not None and loss["time"] != config.lose_time):
            problems.append("a lose row needs a robot lost at the sweep's --lose-robot time" if part == "lose"
                            else f"a robot lost at {loss['time']:g} s in a {part} row")
        if config.contact_height is not None:
            problems.append("pads at a chosen contact height (an evaluation's JSON does not record the height it was asked for)")
        row = _summary_row(summary, part, name, summary["payload"], config.contact_height, solver_label(summary.get("solver")), math.nan,
                           summary["commit"], friction)
        for column, want in (("solver", solver), ("low_level", low_levels.get(name)), ("arm_reference", arm_references.get(name))):
            if want is not None and row[column] != want:
                problems.append(f"{column} {row[column]!r}, and this sweep expects {want!r}")
        if key(row) in have:
            problems.append(f"{csv_path} has this row already (delete it there to replace it)")
        if problems:
            raise DecplmError(f"--add-eval {part}={path} does not fit this sweep: " + "; ".join(problems))
        rows.append(row)
        have.add(key(row))
    _upgrade_header(csv_path)
    _write_rows(csv_path, rows)
    return rows


def _same_policy(spec: str, evaluated: str) -> bool:
    """Whether a sweep's policy spec names what an evaluation JSON's ``policy`` ran: the same string, or the same file."""
    if spec == evaluated:
        return True
    a, b = Path(spec), Path(evaluated)
    return a.exists() and b.exists() and a.resolve() == b.resolve()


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
    solver = solver_label(config.solver)
    kept = (("solver", {name: solver for name, _ in config.policies},
             "with the solver settings {got}, and this sweep runs it with {want}", "the --solver those rows used"),
            ("low_level", low_levels, "on the low level {got}, and this sweep runs it on {want}", "the --low-level those rows used"),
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


def write_sweep_outputs(csv_path: str | Path, out_dir: str | Path) -> list[Path]:
    """What ``decplm sweep`` (and ``--plot-only``) writes from a sweep CSV: the page beside the paper's numbers with its
    figures (:func:`decplm.sim.report.write_report`: ``report.md``, ``team_size.png``, ``mass.png``, ``pad_force.png``,
    for the parts the CSV has) and ``sweep_summary.json`` (every row, numbers parsed: :func:`read_rows`).

    Returns:
        The files written.
    """
    from decplm.sim.report import write_report  # the report reads this module's columns

    out_dir = Path(out_dir)
    report = write_report([csv_path], out_dir)
    summary = out_dir / "sweep_summary.json"
    summary.write_text(json.dumps(read_rows(csv_path), indent=1, default=float) + "\n")
    return [*report.files, summary]
