"""Counter-based random streams: one independent stream per (seed, step, item), reproducible from the seed.

Warp's ``wp.rand_init(seed, offset)`` hashes a seed and an offset into a PCG state. The streams here hash
twice, first the step into the seed, then the item (world or world·robot) into that, so that a run's
numbers depend only on its seed, the step counter and the item index, never on launch order or device.
"""

from __future__ import annotations

import warp as wp


@wp.func
def stream_for(seed: int, step: int, item: int) -> wp.uint32:
    """Random state for ``item`` (e.g. ``world * robot_count + robot``) at ``step`` of a run seeded ``seed``."""
    step_state = wp.rand_init(seed, step)
    step_seed = wp.randi(step_state)
    return wp.rand_init(step_seed, item)
