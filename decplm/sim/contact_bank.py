"""Banks of random force-closure contact sets on a box, for training episodes.

Each world starts its episode on a contact set drawn from a :class:`~decplm.sim.plm_env.ContactSetBank`
(``resets.select_contact_sets_kernel``). :func:`sample_box_bank` fills one: contact sets from
:func:`decplm.usd.contacts.sample_box_contact_sets` (random points on the box's side faces that pass the
force-closure LP), then each robot's standoff pose and arm contact/ready poses from the same planner the scene
author uses (:func:`decplm.usd.scene.lay_out_team`), so a robot starts near its frame and reaches it without
walking.

Planning a bank takes a while (the default training bank, 128 sets of 2 robots, about a minute on one CPU core, and
longer for larger teams:
most sets drawn fail the force-closure check under the training's pad-force cap), so banks are cached as ``.npz``
files named by a hash of everything that shapes them (box, team size, count, seed, force-closure check, robot
geometry). The package ships the default training banks of every team size (:data:`SHIPPED_BANKS`), so the first
training run on a fresh machine does not wait for the planner either.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path

import numpy as np

from decplm.errors import DecplmError
from decplm.kernels.randomization import RandomizationConfig
from decplm.sim.plm_env import ContactSetBank
from decplm.usd.contacts import ForceClosureConfig, sample_box_contact_sets
from decplm.usd.payload import Payload
from decplm.usd.robot import RobotConfig, build_link_specs
from decplm.usd.scene import PRESS_DEPTH, lay_out_team

DEFAULT_SET_COUNT = 128
"""Contact sets in a training bank: enough variety per world, ~5 s of inverse kinematics for 2 robots."""
BANK_FORMAT_VERSION = 2
"""Part of the cache key: bumped when the bank's contents change meaning (2: the force-closure check is the
training one, :data:`TRAINING_MAX_PAD_FORCE`)."""
TRAINING_MAX_PAD_FORCE = 20.0
"""Largest normal force per pad [N] a training contact set may need to hold the box's weight (the force-closure LP
at the box's mass and the lowest friction of the randomization, no disturbance). The LP's own bound (300 N, with
its disturbances) passes almost any set on the box, but the arm presses 40-50 N with the IK reference's 6 cm
squeeze (10-15 N on the real D1), and the LP's pad (four corner points 6 cm apart) resists more twist than the
simulated pad does: where the pinch axis passes far from the box's centre of mass, the box swings about it, one
bottom edge stays on the ground, and the pads slide off. With the zero action on the IK reference, randomization
on, in 64 phase-2 worlds on the CPU (those still in their first episode at 6 s with targets under 0.2 m): of the
worlds whose set needs at most 10 N at that world's own mass and friction, 60 % lift to within 3 cm at 6 s; at
most 15 N, 50 %; of those needing more, none of 9. At 2 kg and friction 0.6, 21 % of the sampler's sets need at
most 20 N; at the mean phase-2 payload (1 kg on friction 0.8) those need about 8 N. A bank of only those sets
raises the zero action's lift success, counted without the episodes that end before the check, from 0.32 to 0.50
(evidence: git show 54c4be5:docs/results/plm_phase2_cpu_probe.md). The evaluation scenes pass: their 2-robot box
and log sets need 16.4 N a pad (the least a two-pad set can need at 2 kg on friction 0.6), the 4-robot box 11.9 N."""


SHIPPED_BANKS = Path(__file__).resolve().parent.parent / "data" / "contact_banks"
"""Banks planned ahead and shipped as package data, named as the cache names them (so a file serves exactly the inputs
it was planned from): the default training banks (the box of each team size from 2 to 10 robots, 128 sets, seed 0). A
cache miss reads one of these before planning."""
CACHE_DIR_ENV = "DECPLM_CONTACT_BANK_CACHE"
"""Environment variable overriding the folder of cached banks."""


def default_cache_dir() -> Path:
    """``$DECPLM_CONTACT_BANK_CACHE``, else ``$XDG_CACHE_HOME/decplm/contact_banks`` (``~/.cache/...`` by default)."""
    if os.environ.get(CACHE_DIR_ENV):
        return Path(os.environ[CACHE_DIR_ENV])
    root = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return root / "decplm" / "contact_banks"


def _box_size(payload: Payload) -> np.ndarray:
    if payload.kind != "box" or len(payload.shapes) != 1:
        raise DecplmError(f"training contact banks need a box payload, got {payload.describe()}")
    lo, hi = payload.bounds
    return hi - lo


def _cache_key(
    payload: Payload, robot_count: int, set_count: int, seed: int, arm_preset: str, links, force_closure: ForceClosureConfig,
    max_pad_force: float | None,
) -> str:
    description = {
        "force_closure": dataclasses.asdict(force_closure),
        "max_holding_force": max_pad_force,
        "version": BANK_FORMAT_VERSION,
        "size": [round(float(v), 6) for v in _box_size(payload)],
        "mass": round(float(payload.mass), 6),
        "robot_count": robot_count,
        "set_count": set_count,
        "seed": seed,
        "arm_preset": arm_preset,
        "press_depth": PRESS_DEPTH,
        # The robot's geometry decides the standoff and arm poses: a changed robot must not reuse old plans.
        "links": hashlib.sha256(repr(links).encode()).hexdigest(),
    }
    return hashlib.sha256(json.dumps(description, sort_keys=True).encode()).hexdigest()[:20]


def training_force_closure(friction_range: tuple[float, float] | None = None) -> ForceClosureConfig:
    """The force-closure check of training banks: the LP at the lowest friction of ``friction_range`` (the
    pad-payload friction the randomization draws; None for its default). By default sets must also hold the weight with at most
    :data:`TRAINING_MAX_PAD_FORCE` a pad."""
    if friction_range is None:
        friction_range = RandomizationConfig().friction_range
    return ForceClosureConfig(friction=float(min(friction_range)))


def bank_file_name(
    payload: Payload, robot_count: int, set_count: int, seed: int, arm_preset: str, force_closure: ForceClosureConfig,
    max_pad_force: float | None,
) -> str:
    """The file a bank of these inputs is cached (and shipped) as: ``box_<N>r_<hash of every input>.npz``."""
    links = build_link_specs(RobotConfig(arm_preset=arm_preset))
    return f"box_{robot_count}r_{_cache_key(payload, robot_count, set_count, seed, arm_preset, links, force_closure, max_pad_force)}.npz"


def sample_box_bank(
    payload: Payload,
    robot_count: int,
    set_count: int = DEFAULT_SET_COUNT,
    seed: int = 0,
    arm_preset: str = "sim",
    cache_dir: Path | str | None = None,
    force_closure: ForceClosureConfig | None = None,
    max_pad_force: float | None = TRAINING_MAX_PAD_FORCE,
) -> ContactSetBank:
    """Random force-closure contact sets on a box, with every robot's standoff and arm poses planned.

    Args:
        payload: a box payload (its size and mass set the sampling and the force-closure check).
        robot_count: robots per set.
        set_count: sets in the bank.
        seed: seed of the sampling (the same seed gives the same bank).
        arm_preset: arm actuator preset of the robots (part of the robot description the planner reads).
        cache_dir: folder of cached banks (a miss there reads :data:`SHIPPED_BANKS` before planning); None plans
            from scratch and writes nothing.
        force_closure: the check every set passes at ``payload``'s mass, with the weight held by at most
            ``max_pad_force`` a pad; None for :func:`training_force_closure` at the randomization's default
            friction range.
        max_pad_force: the largest normal force [N] a pad may need to hold the box's weight
            (:data:`TRAINING_MAX_PAD_FORCE` by default); None keeps every set the force-closure LP passes (the
            paper's rule).

    Returns:
        A bank of ``set_count`` sets: ``pl_T_cf`` and ``cf_T_base`` ``(set, robot, 4, 4)``, arm poses
        ``(set, robot, 6)`` [rad].

    Raises:
        DecplmError: the payload is not a box, or too few feasible sets could be found.
    """
    if set_count < 1:
        raise DecplmError(f"a contact-set bank needs at least one set, got {set_count}")
    if max_pad_force is not None and not max_pad_force > 0:
        raise DecplmError(f"a contact-set bank's max_pad_force must be a positive force in N or None, got {max_pad_force}")
    size = _box_size(payload)
    force_closure = training_force_closure() if force_closure is None else force_closure
    links = build_link_specs(RobotConfig(arm_preset=arm_preset))
    cache_path = None
    if cache_dir is not None:
        cache_path = Path(cache_dir) / bank_file_name(payload, robot_count, set_count, seed, arm_preset, force_closure, max_pad_force)
        for path in (cache_path, SHIPPED_BANKS / cache_path.name):
            if path.exists():
                with np.load(path) as data:
                    return ContactSetBank(data["pl_T_cf"], data["cf_T_base"], data["arm_contact_pose"], data["arm_ready_pose"])

    rng = np.random.default_rng(seed)
    pl_T_cf, cf_T_base, contact_pose, ready_pose = [], [], [], []
    rejected = 0
    while len(pl_T_cf) < set_count:
        frames = sample_box_contact_sets(
            size, robot_count, 1, rng, mass=payload.mass, rest_height=payload.rest_height, config=force_closure,
            max_tries=2000, max_holding_force=max_pad_force,
        )[0]
        try:
            placements = lay_out_team(payload, frames, links)
        except DecplmError:
            # Out of the arm's reach, or two robots' actual standoff poses too close: draw another set.
            rejected += 1
            if rejected > 4 * set_count:
                raise DecplmError(f"could not plan {set_count} contact sets for {robot_count} robots on a {size.tolist()} m box")
            continue
        frame_matrices = np.tile(np.eye(4), (robot_count, 1, 1))
        frame_matrices[:, :3, :3] = frames.rotations
        frame_matrices[:, :3, 3] = frames.positions
        pl_T_cf.append(frame_matrices)
        cf_T_base.append(np.stack([p.cf_T_base for p in placements]))
        contact_pose.append(np.stack([p.plan.contact_pose for p in placements]))
        ready_pose.append(np.stack([p.plan.ready_pose for p in placements]))
    bank = ContactSetBank(np.array(pl_T_cf), np.array(cf_T_base), np.array(contact_pose), np.array(ready_pose))
    if cache_path is not None:
        cache_path.parent.mkdir(parents=True, exist_ok=True)
        temporary = cache_path.with_name(f".{cache_path.stem}.tmp{os.getpid()}.npz")
        np.savez(temporary, pl_T_cf=bank.pl_T_cf, cf_T_base=bank.cf_T_base, arm_contact_pose=bank.arm_contact_pose, arm_ready_pose=bank.arm_ready_pose)
        os.replace(temporary, cache_path)  # atomic: a parallel run never reads a half-written bank
    return bank
