"""Contact frames on a payload: force-closure checks, automatic placement around a payload, random box sets.

Conventions (docs/conventions.md): a contact frame's +x is the inward surface normal, +z the surface tangent
closest to world up, y = z × x. Positions are in the payload root frame.

**Force closure** is checked by a linear program (scipy ``linprog``): each pad is modelled as four contact points
at the corners of its face, each with a friction cone linearised as a pyramid of ``cone_edges`` edges. The set is
accepted when, for the payload's weight and for each of a set of small disturbance wrenches added to it, there
are non-negative cone-edge forces that balance the wrench with no pad pressing harder than
``max_normal_force``. An infeasible case is reported with the wrench that could not be resisted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from decplm.errors import DecplmError, ForceClosureError
from decplm.usd.robot import PAD_SIZE

GRAVITY = 9.81


def friction_hold_force(mass, pad_count: int, friction):
    """The normal force [N] each of ``pad_count`` pads must press a payload of ``mass`` [kg] with for friction alone
    to carry its weight, the weight shared evenly: ``m g / (μ · pads)`` (the pads' faces vertical; ``friction`` μ [-]).
    ``mass`` and ``friction`` may be arrays (one value a world)."""
    return mass * GRAVITY / (friction * pad_count)


@dataclass(frozen=True)
class ForceClosureConfig:
    """Parameters of the force-closure LP."""

    friction: float = 0.8
    """Pad-payload friction coefficient assumed [-] (rubber on cardboard, facts §5.2)."""
    cone_edges: int = 8
    """Edges of the linearised friction pyramid per contact point."""
    max_normal_force: float = 300.0
    """Largest normal force one pad may apply [N]."""
    disturbance_force: float = 0.2
    """Disturbance force magnitude, as a fraction of the payload's weight [-], applied along ±x, ±y, ±z."""
    disturbance_torque: float = 0.05
    """Disturbance torque magnitude per unit weight [m] (N·m per N of weight), about ±x, ±y, ±z."""
    pad_half_extent: float = PAD_SIZE[1] / 2
    """Half the pad's face size [m]: the four contact points sit at (±h, ±h) in the contact plane."""


@dataclass(frozen=True)
class ForceClosureResult:
    feasible: bool
    """Whether every wrench of the set can be resisted."""
    normal_forces: np.ndarray
    """Per-pad normal force holding the weight alone with the least total squeeze [N], (N,)."""
    reason: str
    """Why it failed (empty when feasible)."""


def contact_frame_rotation(inward_normal: np.ndarray) -> np.ndarray:
    """3x3 rotation of a contact frame from its inward normal: x = normal, z = tangent nearest up, y = z × x."""
    x = np.asarray(inward_normal, dtype=float)
    x = x / np.linalg.norm(x)
    up = np.array([0.0, 0.0, 1.0])
    z = up - np.dot(up, x) * x
    if np.linalg.norm(z) < 1e-6:  # normal is vertical: pick world x as the "up" tangent
        z = np.array([1.0, 0.0, 0.0]) - x[0] * x
    z /= np.linalg.norm(z)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def _grasp_matrix(positions: np.ndarray, normals: np.ndarray, com: np.ndarray, config: ForceClosureConfig):
    """Columns: unit cone-edge wrenches (force, torque about the CoM) of every pad's corner points."""
    columns, pad_of_column, normal_part = [], [], []
    h = config.pad_half_extent
    edges = config.cone_edges
    for pad, (p, n) in enumerate(zip(positions, normals)):
        rot = contact_frame_rotation(n)
        y, z = rot[:, 1], rot[:, 2]
        for dy, dz in ((h, h), (h, -h), (-h, h), (-h, -h)):
            point = p + dy * y + dz * z
            for k in range(edges):
                a = 2 * math.pi * k / edges
                # A pyramid edge: unit normal push plus friction at its limit, normalised per unit normal force.
                force = rot[:, 0] + config.friction * (math.cos(a) * y + math.sin(a) * z)
                columns.append(np.concatenate([force, np.cross(point - com, force)]))
                pad_of_column.append(pad)
                normal_part.append(1.0)
    return np.array(columns).T, np.array(pad_of_column), np.array(normal_part)


def check_force_closure(
    positions, normals, mass: float, com=(0.0, 0.0, 0.0), config: ForceClosureConfig = ForceClosureConfig()
) -> ForceClosureResult:
    """Check a contact set. ``positions`` (N, 3) on the surface [m], ``normals`` (N, 3) inward, payload frame."""
    positions = np.atleast_2d(np.asarray(positions, dtype=float))
    normals = np.atleast_2d(np.asarray(normals, dtype=float))
    com = np.asarray(com, dtype=float)
    count = len(positions)
    if count == 0:
        return ForceClosureResult(False, np.zeros(0), "no contacts")
    if normals.shape != positions.shape:
        raise DecplmError(f"contact positions {positions.shape} and normals {normals.shape} differ in shape")
    grasp, pad_of_column, normal_part = _grasp_matrix(positions, normals, com, config)
    weight = mass * GRAVITY
    gravity = np.array([0.0, 0.0, -weight, 0.0, 0.0, 0.0])
    wrenches = [("weight", gravity)]
    for axis, label in enumerate("xyz"):
        for sign in (1.0, -1.0):
            f = np.zeros(6)
            f[axis] = sign * config.disturbance_force * weight
            wrenches.append((f"weight + {'+' if sign > 0 else '-'}{config.disturbance_force:g}·mg force along {label}", gravity + f))
            t = np.zeros(6)
            t[3 + axis] = sign * config.disturbance_torque * weight
            wrenches.append((f"weight + {'+' if sign > 0 else '-'}{config.disturbance_torque:g}·mg·m torque about {label}", gravity + t))
    # Per-pad normal force bound: sum of that pad's cone-edge weights (each edge carries unit normal force).
    bound_rows = np.zeros((count, grasp.shape[1]))
    bound_rows[pad_of_column, np.arange(grasp.shape[1])] = normal_part
    bound = np.full(count, config.max_normal_force)
    cost = np.ones(grasp.shape[1])
    normal_forces = np.zeros(count)
    for label, wrench in wrenches:
        result = linprog(cost, A_ub=bound_rows, b_ub=bound, A_eq=grasp, b_eq=-wrench, bounds=(0, None), method="highs")
        if result.status != 0:
            return ForceClosureResult(
                False, normal_forces,
                f"the pads cannot resist {label} with at most {config.max_normal_force:g} N each "
                f"(friction {config.friction:g}, {count} pad{'s' if count != 1 else ''})",
            )
        if label == "weight":
            normal_forces = bound_rows @ result.x
    return ForceClosureResult(True, normal_forces, "")


def require_force_closure(positions, normals, mass: float, com=(0.0, 0.0, 0.0), config: ForceClosureConfig = ForceClosureConfig()) -> np.ndarray:
    """Like :func:`check_force_closure` but raises :class:`ForceClosureError` naming why; returns normal forces."""
    result = check_force_closure(positions, normals, mass, com, config)
    if not result.feasible:
        raise ForceClosureError(f"contact set is not force closure: {result.reason}")
    return result.normal_forces


SQUEEZE_BALANCE_FRICTION = 0.1
"""Friction [-] the squeeze balance (:func:`balanced_squeeze_shares`) may call on to cancel what the squeezes leave
unbalanced: a small share of the pads' 0.8-0.9, so a pair a few degrees off antipodal squeezes in full while a push
that only friction could answer is not made. MuJoCo's soft friction gives way slowly under a steady tangential load:
in the 3-robot box scene (one pad on the +y face, two facing each other on the x faces near the -y edge) the lone
pad's full squeeze pushed the payload through the other two's pinch at 2-3 cm/s until it fell off their edge
(IK reference, zero action; :data:`SQUEEZE_SHARE_FLOOR`)."""


SQUEEZE_SHARE_FLOOR = 0.5
"""Least squeeze share [-] (:func:`balanced_squeeze_shares`): a pad whose push nothing answers still squeezes this
much, because its friction carries its end of the payload. In the 3-robot box scene (the facing pair's pinch sits
0.42 m off the centre of mass), the IK reference's zero action under the evaluation protocol (2 kg) dropped, with
the lone pad's share at 0 / 0.3 / 0.5 / 0.7 / 1 (the full squeeze), 7 / 4 / 3 / 4 / 6 of 8 episodes on seed 0, and
at 0.5 / 1 6 / 8 of 16 on seed 1. At 0 the box rolled 15 deg about the pinch's axis and never reached its height;
at 1 the push slid it through the pair's pinch at 2-3 cm/s until it left their edge."""


def balanced_squeeze_shares(
    normals, friction: float = SQUEEZE_BALANCE_FRICTION, friction_cost: float = 2.0, floor: float = SQUEEZE_SHARE_FLOOR
) -> np.ndarray:
    """Each pad's share [0, 1] of the squeeze such that the squeezes balance in the horizontal plane.

    A squeeze is a push along the pad's inward normal that the other pads must answer. Pads facing each other
    answer each other's; a pad with no opposite (the lone robot of a T) can only be answered by the others'
    friction, which MuJoCo's soft contacts let creep (:data:`SQUEEZE_BALANCE_FRICTION`). The shares ``w`` and the
    tangential forces ``t`` along each frame's horizontal tangent solve the convex QP (scipy SLSQP)
    ``min Σ (1 − w)² + friction_cost · Σ |t|`` with ``Σ w n + t y = 0`` in x and y and ``|t| ≤ friction · w``: as much
    squeeze as balances by itself, split evenly where several pads answer one (two robots on a face opposite one),
    friction only as slack; then no share below ``floor`` (:data:`SQUEEZE_SHARE_FLOOR`). Yaw torque is left to the
    pads' torsional friction (an offset pair squeezes in full). The shares are part of the contact-set plan, like the
    frames: nothing is shared between robots at execution.

    Args:
        normals: ``(N, 3)`` inward normals, payload frame.

    Returns:
        ``(N,)`` shares: 1 for both pads of an antipodal pair, ``floor`` for a pad whose push nothing can answer.
    """
    from scipy.optimize import minimize

    normals = np.atleast_2d(np.asarray(normals, dtype=float))
    count = len(normals)
    if count == 0:
        return np.zeros(0)
    rotations = np.stack([contact_frame_rotation(n) for n in normals])
    n_h, y_h = rotations[:, :2, 0], rotations[:, :2, 1]  # horizontal parts of the normal and of the tangent y
    # x = (w, t, s), N each, with |t| <= s <= friction w.
    zeros, eye = np.zeros((count, count)), np.eye(count)
    balance = np.concatenate([n_h.T, y_h.T, np.zeros((2, count))], axis=1)
    cone = np.block([[zeros, -eye, eye], [zeros, eye, eye], [friction * eye, zeros, -eye]])  # each row >= 0
    weights = np.concatenate([np.zeros(2 * count), friction_cost * np.ones(count)])

    def objective(x):
        return float(np.sum((1.0 - x[:count]) ** 2) + weights @ x)

    def gradient(x):
        return np.concatenate([-2.0 * (1.0 - x[:count]), np.zeros(2 * count)]) + weights

    def solve(start: np.ndarray):
        return minimize(
            objective, start, jac=gradient, method="SLSQP",
            bounds=[(0.0, 1.0)] * count + [(None, None)] * count + [(0.0, None)] * count,
            constraints=[{"type": "eq", "fun": lambda x: balance @ x, "jac": lambda x: balance},
                         {"type": "ineq", "fun": lambda x: cone @ x, "jac": lambda x: cone}],
            options={"ftol": 1e-10, "maxiter": 200},
        )

    result = solve(np.zeros(3 * count))
    if not result.success:
        # From x = 0 every cone constraint is active at once, and where the tangential split is not unique (two pads
        # on a face with only the side pads' friction against them) SLSQP's line search can stall there: start
        # again from half shares inside the cone.
        result = solve(np.concatenate([np.full(count, 0.5), np.zeros(count), np.full(count, 0.5 * friction)]))
    if not result.success:  # x = 0 is always feasible: only a solver failure lands here
        raise DecplmError(f"the squeeze balance QP failed: {result.message}")
    return np.clip(result.x[:count], floor, 1.0)


# -------------------------------------------------------------------------------------------------------------
# Placement around a payload (ray casting over its mesh, so it works for any shape, incl. USD files)
# -------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlacementConfig:
    """How contact frames are placed around a payload."""

    contact_height_max: float = 0.45
    """Highest contact point above the ground [m]: the arm's comfortable reach for a standing Go2."""
    contact_height_min: float = 0.29
    """Lowest contact point above the ground [m]. With the shoulder and wrist pitch limited to ±90° (D1-550),
    a standing Go2 cannot hold its pad's normal horizontal below about 0.28 m."""
    outline_samples: int = 720
    """Rays cast around the payload to sample its outline at the contact height."""
    offset_samples: int = 90
    """Candidate start offsets along the outline tried when spreading the robots evenly."""
    flatness_tolerance: float = 0.006
    """Largest depth difference under the pad's (enlarged) face for a surface to count as flat there [m];
    admits a barrel of 0.3 m radius, whose surface falls 3.4 mm away over 4.5 cm."""
    normal_tolerance: float = 12.0
    """Largest angle between surface normals under the pad's (enlarged) face [deg]."""
    edge_margin: float = 1.5
    """The pad's footprint is checked enlarged by this factor, keeping pads off edges [-]."""


@dataclass(frozen=True)
class ContactFrames:
    """N contact frames in the payload root frame."""

    positions: np.ndarray
    """(N, 3) [m]."""
    rotations: np.ndarray
    """(N, 3, 3); column 0 is the inward normal."""

    @property
    def count(self) -> int:
        return len(self.positions)

    @property
    def normals(self) -> np.ndarray:
        return self.rotations[:, :, 0]

    def quaternions_xyzw(self) -> np.ndarray:
        from scipy.spatial.transform import Rotation

        return Rotation.from_matrix(self.rotations).as_quat()


def _cast(mesh, origins: np.ndarray, directions: np.ndarray):
    """First hit of each ray: (hit mask (R,), points (R, 3), face normals (R, 3))."""
    locations, ray_index, tri_index = mesh.ray.intersects_location(origins, directions, multiple_hits=True)
    count = len(origins)
    points = np.full((count, 3), np.nan)
    normals = np.full((count, 3), np.nan)
    best = np.full(count, np.inf)
    for loc, r, t in zip(locations, ray_index, tri_index):
        d = np.dot(loc - origins[r], directions[r])
        if d < best[r]:
            best[r] = d
            points[r] = loc
            normals[r] = mesh.face_normals[t]
    return np.isfinite(best), points, normals


def _pad_fits(mesh, point: np.ndarray, outward: np.ndarray, config: PlacementConfig) -> bool:
    """Whether a pad (enlarged by the edge margin) lies flat on the surface around ``point``."""
    rot = contact_frame_rotation(-outward)
    h = PAD_SIZE[1] / 2 * config.edge_margin
    offsets = [(dy, dz) for dy in (-h, 0.0, h) for dz in (-h, 0.0, h)]
    origins = np.array([point + outward * 0.2 + dy * rot[:, 1] + dz * rot[:, 2] for dy, dz in offsets])
    hit, points, normals = _cast(mesh, origins, np.repeat(-outward[None], len(origins), axis=0))
    if not hit.all():
        return False
    depth = (points - point) @ outward
    return bool(np.ptp(depth) <= config.flatness_tolerance and np.all(normals @ outward > math.cos(math.radians(config.normal_tolerance))))


def place_contact_frames(
    payload, robot_count: int, config: PlacementConfig = PlacementConfig(), height: float | None = None
) -> ContactFrames:
    """Spread ``robot_count`` contact frames evenly (by outline length) around a payload at one height.

    Robot 0 is the one nearest the top-right corner of the payload's footprint (+x, +y, seen from above) and
    the others follow clockwise. Among even spreadings, the one keeping pads furthest from edges is chosen.

    ``height`` [m above the ground, the payload at rest] puts every pad there, and only there. None (the default)
    tries the payload's mid-height first (clipped to the pads' reach), then the other reachable heights nearest to
    it. Mid-height is a uniform box's centre of mass, where a two-pad pinch has no gravity torque to right a payload
    that swings about the pads' axis; pads above it hang the payload like a pendulum
    (evidence: git show 54c4be5:docs/results/plm_reference_carry.md).

    Raises:
        DecplmError: ``height`` is outside the pads' reach or this payload's sides, or no even spreading puts every
            pad on a flat patch of a touchable surface.
    """
    if robot_count < 1:
        raise DecplmError(f"a team needs at least one robot, got {robot_count}")
    mesh = payload.mesh(touchable_only=True)
    lo, hi = mesh.bounds
    rest = payload.rest_height
    band_lo = max(lo[2] + 0.05, config.contact_height_min - rest)
    band_hi = min(hi[2] - 0.05, config.contact_height_max - rest)
    if hi[2] - lo[2] <= 0.1:
        raise DecplmError(
            f"this payload is {hi[2] - lo[2]:.2f} m tall: a pad needs a side taller than 10 cm (5 cm clear of its "
            "top and bottom edges)"
        )
    if band_hi < band_lo:
        raise DecplmError(
            f"no part of this payload is within the pads' reach: its sides (5 cm clear of its top and bottom) span "
            f"{lo[2] + 0.05 + rest:.2f} to {hi[2] - 0.05 + rest:.2f} m above the ground, the pads reach "
            f"{config.contact_height_min:.2f} to {config.contact_height_max:.2f} m"
        )
    if height is not None:
        if not (math.isfinite(height) and band_lo - 1e-9 <= height - rest <= band_hi + 1e-9):
            raise DecplmError(
                f"contact height {height:.3f} m is out of reach on this payload: pads go from {band_lo + rest:.2f} to "
                f"{band_hi + rest:.2f} m above the ground (its sides 5 cm clear of their edges, within the pads' reach)"
            )
        tried = [height - rest]
    else:
        preferred = float(np.clip(0.5 * (lo[2] + hi[2]), band_lo, band_hi))
        heights = np.linspace(band_lo, band_hi, 9) if band_hi > band_lo else np.array([preferred])
        # Try the preferred height (mid-height, within reach) first, then the others nearest to it.
        tried = [preferred, *sorted(heights, key=lambda h: abs(h - preferred))]
    any_flat = False
    for z in tried:
        frames, flat = _place_at_height(payload, mesh, robot_count, float(z), config)
        if frames is not None:
            return frames
        any_flat |= flat
    where = f"at {height:.2f} m" if height is not None else f"between {band_lo + rest:.2f} and {band_hi + rest:.2f} m"
    if not any_flat:
        pad = PAD_SIZE[1] * config.edge_margin
        raise DecplmError(
            f"no flat patch wide enough for a pad on this payload {where} above the ground: a pad needs a "
            f"{pad * 100:.0f} x {pad * 100:.0f} cm patch of its outer side, flat within {config.flatness_tolerance * 1000:g} mm "
            f"and {config.normal_tolerance:g} deg, facing sideways"
        )
    raise DecplmError(
        f"cannot place {robot_count} pads evenly on flat patches of this payload {where} above the ground: its flat "
        "patches do not fall where an even spread of that many robots puts them; try another team size"
    )


def _place_at_height(
    payload, mesh, robot_count: int, height: float, config: PlacementConfig
) -> tuple[ContactFrames | None, bool]:
    """The even spread at one height, or None; and whether a pad fits anywhere on the outline there."""
    lo, hi = mesh.bounds
    radius = float(np.linalg.norm(hi[:2] - lo[:2])) + 1.0
    angles = np.linspace(0.0, 2 * math.pi, config.outline_samples, endpoint=False)
    radial = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1)
    centre = np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), height])
    hit, points, normals = _cast(mesh, centre + radius * radial, -radial)
    if not hit.all():
        return None, False  # the outline is not closed around the centre at this height
    # Outline by arc length, clockwise (decreasing angle) starting at angle 0.
    order = np.roll(np.arange(len(angles))[::-1], 1)
    pts = points[order]
    nrm = normals[order]
    seg = np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
    perimeter = float(seg.sum())
    flat_ok = np.array([abs(n[2]) < 0.5 and _pad_fits(mesh, p, _horizontal(n), config) if np.all(np.isfinite(n)) else False for p, n in zip(pts, nrm)])
    # Pads go only on the outer boundary: samples on the section's convex hull, away from jumps in the
    # outline (a ray slipping past one part onto another, as between a couch's arm and its back).
    flat_ok &= _on_convex_hull(pts[:, :2], tolerance=0.01)
    jump = seg > 4.0 * np.median(seg)
    flat_ok &= ~(jump | np.roll(jump, 1))
    # Distance along the outline to the nearest sample where the pad does not fit (an edge or a curve).
    bad = np.flatnonzero(~flat_ok)
    if bad.size == 0:
        clearance = np.full(len(pts), perimeter)
    else:
        gaps = np.abs(arc[:, None] - arc[bad][None, :])
        clearance = np.minimum(gaps, perimeter - gaps).min(axis=1)
    best = None
    spacing = perimeter / robot_count
    for offset in np.linspace(0.0, spacing, config.offset_samples, endpoint=False):
        targets = (offset + spacing * np.arange(robot_count)) % perimeter
        idx = np.searchsorted(arc, targets, side="right") - 1
        if not flat_ok[idx].all():
            continue
        score = clearance[idx].min()
        if best is None or score > best[0] + 1e-9:
            best = (score, idx, targets)
    if best is None:
        return None, bool(flat_ok.any())
    idx, targets = best[1], best[2]
    # Interpolate between outline samples so positions do not snap to the ray grid.
    nxt = (idx + 1) % len(pts)
    frac = np.clip((targets - arc[idx]) / np.maximum(seg[idx], 1e-12), 0.0, 1.0)[:, None]
    positions = pts[idx] * (1 - frac) + pts[nxt] * frac
    rotations = np.stack([contact_frame_rotation(-_horizontal(nrm[i])) for i in idx])
    # Robot 0: nearest (by angle) to the footprint's top-right corner; then clockwise.
    corner = math.atan2(hi[1] - centre[1], hi[0] - centre[0])
    point_angles = np.arctan2(positions[:, 1] - centre[1], positions[:, 0] - centre[0])
    gap = np.abs((point_angles - corner + math.pi) % (2 * math.pi) - math.pi)
    first = int(np.argmin(gap + 1e-6 * ((corner - point_angles) % (2 * math.pi))))
    order = np.roll(np.arange(robot_count), -first)
    return ContactFrames(positions[order], rotations[order]), True


def _on_convex_hull(points_2d: np.ndarray, tolerance: float) -> np.ndarray:
    """Whether each 2-D point lies within ``tolerance`` [m] of the convex hull's boundary."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(points_2d)
    # hull.equations: rows (a, b, c) with a·x + b·y + c <= 0 inside; distance to the nearest facet line.
    distance = np.abs(points_2d @ hull.equations[:, :2].T + hull.equations[:, 2]).min(axis=1)
    return distance <= tolerance


def _horizontal(normal: np.ndarray) -> np.ndarray:
    n = np.array([normal[0], normal[1], 0.0])
    length = np.linalg.norm(n)
    return n / length if length > 1e-9 else np.array([1.0, 0.0, 0.0])


# -------------------------------------------------------------------------------------------------------------
# Random force-closure sets on a box (training)
# -------------------------------------------------------------------------------------------------------------


def sample_box_contact_sets(
    size,
    robot_count: int,
    set_count: int,
    rng: np.random.Generator,
    mass: float = 2.0,
    rest_height: float | None = None,
    config: ForceClosureConfig = ForceClosureConfig(),
    placement: PlacementConfig = PlacementConfig(),
    min_robot_spacing: float = 0.45,
    max_tries: int = 200,
    max_holding_force: float | None = None,
    pad_by_pad: bool = True,
) -> list[ContactFrames]:
    """Random contact sets on a box's four side faces, each passing the force-closure LP.

    Pads keep 1.5 pad widths from every face edge, contact heights stay inside the arm's reach, and robots'
    standoff points (their contact points pushed out along the normal) stay ``min_robot_spacing`` apart. A set is
    drawn pad by pad independently, up to ``max_tries`` times; a team too large for that to space its robots by chance
    (8 robots and more on the training box) then gets as many draws that place one pad at a time, each redrawn until
    its robot is spaced from those already placed (``pad_by_pad``; False gives up after the independent draws).
    With ``max_holding_force`` [N], a set is kept only if the LP holds the weight alone (no disturbance) with no
    pad pressing harder than that (:attr:`ForceClosureResult.normal_forces`). Training keeps a bank of these and
    picks one per world at reset.
    """
    size = np.asarray(size, dtype=float)
    half = size / 2
    rest = half[2] if rest_height is None else rest_height
    margin = PAD_SIZE[1] / 2 * placement.edge_margin
    z_lo = max(-half[2] + margin, placement.contact_height_min - rest)
    z_hi = min(half[2] - margin, placement.contact_height_max - rest)
    if z_lo > z_hi:
        raise DecplmError(f"box of height {size[2]:g} m has no reachable band for the pads")
    faces = [(np.array([-1.0, 0, 0]), 0), (np.array([1.0, 0, 0]), 0), (np.array([0, -1.0, 0]), 1), (np.array([0, 1.0, 0]), 1)]

    def draw_pad(face: int) -> tuple[np.ndarray, np.ndarray]:
        inward, axis = faces[face]
        along = 1 - axis  # the horizontal axis lying in this face
        p = np.zeros(3)
        p[axis] = -inward[axis] * half[axis]
        p[along] = rng.uniform(-half[along] + margin, half[along] - margin)
        p[2] = rng.uniform(z_lo, z_hi)
        return p, inward

    def spaced(standoff: np.ndarray) -> bool:
        if len(standoff) < 2:
            return True
        d = np.linalg.norm(standoff[:, None] - standoff[None], axis=-1) + np.eye(len(standoff)) * 1e9
        return d.min() >= min_robot_spacing

    def draw_at_once() -> tuple[np.ndarray, np.ndarray] | None:
        """Every pad drawn independently; None unless the robots' standoffs are spaced."""
        drawn = [draw_pad(f) for f in rng.integers(0, 4, size=robot_count)]
        positions, normals = np.array([p for p, _ in drawn]), np.array([n for _, n in drawn])
        return (positions, normals) if spaced(positions[:, :2] - 0.6 * normals[:, :2]) else None

    def draw_in_turn() -> tuple[np.ndarray, np.ndarray] | None:
        """Pad after pad, each redrawn until its robot's standoff is spaced from those placed: large teams, whose
        independent draws are almost never all spaced."""
        positions, normals = [], []
        for _ in range(robot_count):
            for _redraw in range(50):
                p, n = draw_pad(int(rng.integers(0, 4)))
                standoffs = np.array([q[:2] - 0.6 * m[:2] for q, m in zip(positions + [p], normals + [n])])
                if spaced(standoffs):
                    positions.append(p)
                    normals.append(n)
                    break
            else:
                return None
        return np.array(positions), np.array(normals)

    sets: list[ContactFrames] = []
    for _ in range(set_count):
        # Independent draws first; where max_tries of them find nothing, as many pad-by-pad draws (a team too large
        # to space by chance) before giving up. Sets the first finds come out as they always have.
        tries = 2 * max_tries if pad_by_pad else max_tries
        for attempt in range(tries):
            drawn = draw_at_once() if attempt < max_tries else draw_in_turn()
            if drawn is None:
                continue
            positions, normals = drawn
            result = check_force_closure(positions, normals, mass, config=config)
            if result.feasible and (max_holding_force is None or result.normal_forces.max() <= max_holding_force):
                sets.append(ContactFrames(positions, np.stack([contact_frame_rotation(n) for n in normals])))
                break
        else:
            holding = "" if max_holding_force is None else f" holding {mass:g} kg with at most {max_holding_force:g} N a pad"
            raise DecplmError(
                f"no force-closure set of {robot_count} pads{holding} found on a {size.tolist()} m box in {tries} "
                f"tries (friction {config.friction:g})"
            )
    return sets
