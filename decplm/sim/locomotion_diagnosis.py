"""Why a low level falls: ``decplm eval locomotion --diagnose-falls`` adds, per condition, the fall rate split by
what each episode held fixed (its velocity command and, under the pinch load, the load) and the fallen episodes.

The splits are equal bins over the ranges the evaluation draws from (the command set's half-range, the pinch
load's configured ranges), so they read the same for any policy.
"""

from __future__ import annotations

import numpy as np

BINS = 4
"""Equal bins a drawn range is split into."""


def fall_rate_by(values: np.ndarray, fell: np.ndarray, low: float, high: float, bins: int = BINS) -> list[dict]:
    """Falls among the episodes whose ``values`` fall in each of ``bins`` equal bins of ``[low, high]`` (the last
    bin closed; values outside the range are counted in the end bins).

    Returns:
        One row a bin: ``range`` ``[lo, hi]``, ``episodes``, ``falls`` and ``fall_rate`` [%] (None for an empty bin).
    """
    values, fell = np.asarray(values, dtype=np.float64), np.asarray(fell, dtype=bool)
    if values.shape != fell.shape:
        raise ValueError(f"values {values.shape} and fell {fell.shape} differ in shape")
    edges = np.linspace(low, high, bins + 1)
    # Rounded so a value on an edge (0.3 of bins 0.1 wide) lands in the bin it opens, whatever the float error.
    width = (high - low) / bins if high > low else 1.0  # a fixed draw (low == high): every value in the first bin
    index = np.clip(np.floor(np.round((values - low) / width, 9)).astype(int), 0, bins - 1)
    rows = []
    for b in range(bins):
        inside = index == b
        count, falls = int(inside.sum()), int(fell[inside].sum())
        rows.append({"range": [round(float(edges[b]), 4), round(float(edges[b + 1]), 4)], "episodes": count,
                     "falls": falls, "fall_rate": 100.0 * falls / count if count else None})
    return rows


def fall_diagnosis(episodes: dict[str, np.ndarray], command_half_range: float, pinch_ranges: dict[str, tuple[float, float]]) -> dict:
    """The fall rate split by each command component's magnitude and, over the episodes that held a pinch load, by
    its push back and down; and every fallen episode.

    Args:
        episodes: ``fell`` ``(E,)`` bool, ``command`` ``(E, 3)`` (v_x, v_y [m/s], w_z [rad/s]), ``pinch_loaded``
            ``(E,)`` bool, ``pinch_load`` ``(E, 3)`` [N] in the heading frame (x forward, z up), ``seconds`` ``(E,)``
            each episode's length [s].
        command_half_range: the command set's half-range (each component ~ U(±half-range)).
        pinch_ranges: ``back`` and ``down`` [N], the ranges the load's magnitudes are drawn from.
    """
    fell = np.asarray(episodes["fell"], dtype=bool)
    command = np.asarray(episodes["command"], dtype=np.float64)
    out = {"episodes": int(fell.size), "falls": int(fell.sum()),
           "by_command": {name: fall_rate_by(np.abs(command[:, k]), fell, 0.0, command_half_range)
                          for k, name in enumerate(("abs_vx", "abs_vy", "abs_wz"))}}
    loaded = np.asarray(episodes["pinch_loaded"], dtype=bool)
    if loaded.any():
        load = np.asarray(episodes["pinch_load"], dtype=np.float64)[loaded]
        # The load pushes the pad back (−x) and down (−z): split by the magnitudes drawn.
        out["by_pinch_load"] = {"back": fall_rate_by(-load[:, 0], fell[loaded], *pinch_ranges["back"]),
                                "down": fall_rate_by(-load[:, 2], fell[loaded], *pinch_ranges["down"])}
    out["fallen"] = [
        {"command": [round(float(v), 3) for v in command[e]], "seconds": round(float(episodes["seconds"][e]), 2),
         **({"pinch_load": [round(float(v), 1) for v in episodes["pinch_load"][e]]} if loaded[e] else {})}
        for e in np.flatnonzero(fell)
    ]
    return out
