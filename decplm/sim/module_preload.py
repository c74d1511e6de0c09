"""Compile every Warp module a step launches on several threads, before the step first runs (a shorter cold start).

Warp compiles a module the first time one of its kernels is launched, one module after another. Most of the step's
modules do not exist before the step runs: MuJoCo-Warp builds its kernels as closures specialized to the model on
their first call, so ``wp.force_load`` after the solver is built finds only some of them. This runs the step's Python
once as a *dry pass*: every kernel launch stops where it would load its module (the overload of a generic kernel and
the launch's block size already resolved, as ``wp.launch`` does), records the (module, block size) variant it needs,
and launches nothing; ``wp.capture_while`` runs its body once and ``wp.capture_if`` both branches. The recorded
variants are then compiled and loaded together on ``max_workers`` threads (as ``wp.force_load`` does).

The step must be one a CUDA graph could capture (no host read of device data, as the env step is), since its device
work does not happen in the dry pass; what it leaves behind is whatever Warp's own memsets and copies wrote, so the
caller resets its state afterwards.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import warp as wp

DEFAULT_MAX_WORKERS = 16
"""Threads that compile at once (at most the CPU count)."""


class _LaunchSkipped(Exception):
    """Raised by the dry pass's module load to stop a launch there."""


def step_module_variants(step: Callable[[], None], device) -> dict[object, set[int]]:
    """Run ``step`` as a dry pass on ``device``; each Warp module it would load that is not loaded yet, with the
    block sizes its launches ask for."""
    from warp._src import context

    device = context.runtime.get_device(device) if context.runtime else wp.get_device(device)
    needed: dict[object, set[int]] = {}
    launching = [False]  # inside a launch: a load is recorded and the launch skipped; outside, a load is real
    load, launch, capture_while, capture_if = context.Module.load, context.launch, context.capture_while, context.capture_if
    public = wp.launch, wp.capture_while, wp.capture_if

    def recording_load(module, load_device, block_dim=None, *args, **kwargs):
        if not launching[0]:  # e.g. wp.get_suggested_block_size, which needs the loaded module's occupancy
            return load(module, load_device, block_dim, *args, **kwargs)
        block = block_dim if block_dim is not None else module.options["block_dim"]
        exec_ = module.execs.get((context.runtime.get_device(load_device).context, block))
        if exec_ is None or not (module.options["strip_hash"] or exec_.module_hash == module.get_module_hash(block)):
            needed.setdefault(module, set()).add(block)
        raise _LaunchSkipped

    def skipping_launch(*args, **kwargs):
        launching[0] = True
        try:
            launch(*args, **kwargs)
        except _LaunchSkipped:
            pass
        finally:
            launching[0] = False

    def body_once(condition, while_body, stream=None, **kwargs):
        if callable(while_body):
            while_body(**kwargs)

    def both_branches(condition, on_true=None, on_false=None, stream=None, **kwargs):
        for branch in (on_true, on_false):
            if callable(branch):
                branch(**kwargs)

    context.Module.load = recording_load
    context.launch, context.capture_while, context.capture_if = skipping_launch, body_once, both_branches
    wp.launch, wp.capture_while, wp.capture_if = skipping_launch, body_once, both_branches
    try:
        with wp.ScopedDevice(device):
            step()
    finally:
        context.Module.load = load
        context.launch, context.capture_while, context.capture_if = launch, capture_while, capture_if
        wp.launch, wp.capture_while, wp.capture_if = public
    return needed


def preload_step_modules(step: Callable[[], None], device, max_workers: int | None = None) -> int:
    """Compile and load, on ``max_workers`` threads (default ``min(cpu count, 16)``), every module variant ``step``
    would load on its first run (:func:`step_module_variants`); returns how many. The caller resets the state the
    dry pass touched."""
    from concurrent.futures import ThreadPoolExecutor

    needed = step_module_variants(step, device)
    variants = [(module, block) for module, blocks in needed.items() for block in sorted(blocks)]
    workers = max_workers or min(os.cpu_count() or 1, DEFAULT_MAX_WORKERS)
    if workers <= 1 or len(variants) <= 1:
        for module, block in variants:
            module.load(device, block_dim=block)
    else:
        # What wp.force_load does with max_workers, over every block size at once.
        with ThreadPoolExecutor(max_workers=workers) as executor:
            for future in [executor.submit(module.load, device, block_dim=block) for module, block in variants]:
                future.result()
    return len(variants)
