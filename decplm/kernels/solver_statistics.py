"""Counting the solver's iterations on the device: each world's, and the worst world's of every substep.

MuJoCo-Warp solves a batch of worlds in one loop that runs until the last world has converged, so a substep on a
GPU costs about what its worst world's iterations cost, while a CPU pays each world's own. Both figures are kept,
summed over substeps, in a 3-float array ``totals``: ``[Σ every world's iterations, Σ the worst world's, substeps]``
(``worst`` is the running maximum of the substep being counted). Nothing here runs unless the env is asked to count.
"""

from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def sum_solver_iterations_kernel(solver_niter: wp.array(dtype=int), totals: wp.array(dtype=float), worst: wp.array(dtype=wp.int32)):
    world = wp.tid()
    wp.atomic_add(totals, 0, float(solver_niter[world]))
    wp.atomic_max(worst, 0, solver_niter[world])


@wp.kernel
def fold_worst_solver_iterations_kernel(totals: wp.array(dtype=float), worst: wp.array(dtype=wp.int32)):
    totals[1] = totals[1] + float(worst[0])
    totals[2] = totals[2] + 1.0
    worst[0] = 0


def count_solver_iterations(solver_niter: wp.array, totals: wp.array, worst: wp.array, device) -> None:
    """Add one substep's iterations (``solver_niter``, one per world) to ``totals``."""
    wp.launch(sum_solver_iterations_kernel, dim=solver_niter.shape[0], inputs=[solver_niter], outputs=[totals, worst], device=device)
    wp.launch(fold_worst_solver_iterations_kernel, dim=1, outputs=[totals, worst], device=device)


def solver_iteration_summary(totals: wp.array, world_count: int) -> dict[str, float]:
    """``mean`` iterations per world and substep, ``worst`` (the worst world's per substep on average) and
    ``substeps`` counted (host read)."""
    total, worst, substeps = (float(v) for v in totals.numpy())
    count = max(substeps, 1.0)
    return {"mean": total / (count * world_count), "worst": worst / count, "substeps": int(substeps)}
