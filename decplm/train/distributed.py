"""Data-parallel training over several processes (one per GPU) with ``torch.distributed``.

Launch with torchrun, which starts the processes and sets ``RANK``, ``LOCAL_RANK`` and ``WORLD_SIZE``::

    torchrun --standalone --nproc_per_node=2 -m decplm train locomotion --distributed --device cuda

Every process simulates its own worlds on its own device with its own seed (:func:`process_seed`) and
keeps a full copy of the networks. The trainer keeps the copies identical:

* the networks start from the same seed and are broadcast from rank 0 before the first iteration;
* gradients are averaged over the processes after ``backward`` and before clipping
  (:func:`all_reduce_gradients_`, one flat buffer), so every process takes the same optimizer step;
* the running normalizers merge every process's batch (count, mean and squared deviations, see
  :meth:`decplm.train.models.RunningMeanStd.update`), and advantages are standardized over all processes;
* the adaptive learning rate follows the KL averaged over the processes;
* logged scalars are reduced over the processes; only rank 0 writes TensorBoard events, the progress bar,
  ``config.json`` and checkpoints.

"Process count" is torch's *world size*; it is never called that here, where a world is a simulated scene.
With one process nothing in this module calls ``torch.distributed``, so a plain run is unchanged.

``decplm train plm --distributed`` works the same way: each process builds its env (and contact-set bank) from
its own seed in ``RUN/rank_<r>/``, and the curriculum's success shares are pooled over the processes
(count-weighted) so that every process switches phase at the same iteration.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn


@dataclass(frozen=True)
class DistributedContext:
    """Where this process sits among the training processes.

    Attributes:
        rank: index of this process among all of them, 0 for the one that writes (``RANK``).
        local_rank: index of this process on its host, which picks its GPU (``LOCAL_RANK``).
        process_count: number of training processes (torch's world size, ``WORLD_SIZE``).
        device: the device this process simulates and trains on.
        backend: ``"nccl"`` or ``"gloo"`` when a process group is up, None for a single process.
    """

    rank: int = 0
    local_rank: int = 0
    process_count: int = 1
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    backend: str | None = None

    @property
    def enabled(self) -> bool:
        """Several processes train together (the only case where collectives are called)."""
        return self.process_count > 1

    @property
    def is_main(self) -> bool:
        """This process writes logs, config and checkpoints."""
        return self.rank == 0

    def barrier(self) -> None:
        """Wait for every process (no-op for a single process)."""
        if self.enabled:
            dist.barrier()


def launch_environment() -> tuple[int, int, int]:
    """``(rank, local_rank, process_count)`` from torchrun's environment variables (``(0, 0, 1)`` without them)."""
    return (
        int(os.environ.get("RANK", "0")),
        int(os.environ.get("LOCAL_RANK", "0")),
        int(os.environ.get("WORLD_SIZE", "1")),
    )


def launched_by_torchrun() -> bool:
    """True when torchrun (or another launcher setting ``WORLD_SIZE > 1``) started several processes."""
    return launch_environment()[2] > 1


def device_for_local_rank(local_rank: int, device: str | torch.device | None = None) -> torch.device:
    """The device of the process with ``local_rank``.

    Args:
        local_rank: the process's index on its host.
        device: ``"cpu"``, ``"cuda"`` (made ``cuda:<local_rank>``) or an explicit ``"cuda:N"``; None: CUDA where
            available, else the CPU.
    """
    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(device)
    if device.type == "cuda" and device.index is None:
        device = torch.device("cuda", local_rank)
    return device


def backend_for_device(device: torch.device) -> str:
    """NCCL for GPUs, gloo for CPUs."""
    return "nccl" if device.type == "cuda" else "gloo"


def init_distributed(device: str | torch.device | None = None) -> DistributedContext:
    """Join the process group torchrun set up (or describe the single process when there is none).

    Args:
        device: as for :func:`device_for_local_rank`.

    Returns:
        This process's context; :func:`shutdown_distributed` ends the group.
    """
    rank, local_rank, process_count = launch_environment()
    resolved = device_for_local_rank(local_rank, device)
    if process_count == 1:
        return DistributedContext(device=resolved)
    backend = backend_for_device(resolved)
    if resolved.type == "cuda":
        # NCCL uses the current device; set it before the group so no process touches GPU 0 by accident.
        torch.cuda.set_device(resolved)
    if not dist.is_initialized():
        dist.init_process_group(backend, rank=rank, world_size=process_count)
    return DistributedContext(rank, local_rank, process_count, resolved, backend)


def shutdown_distributed(barrier: bool = True) -> None:
    """Leave the process group, if one is up.

    Args:
        barrier: meet the other processes first (a normal end). A process that tears its gloo group down while a
            peer is still in its last collective can abort that peer ("terminate called without an active
            exception", seen once in a full test-suite run on a loaded 2-core machine). Pass False when leaving
            on an error: the peers may never reach the barrier.
    """
    if dist.is_available() and dist.is_initialized():
        try:
            if barrier:
                dist.barrier()
        finally:
            dist.destroy_process_group()


@contextlib.contextmanager
def distributed_process_group(device: str | torch.device | None = None) -> Iterator[DistributedContext]:
    """:func:`init_distributed` for a ``with`` block; leaves the group at its end (meeting the other processes at a
    barrier on a normal end, not on an error)."""
    context = init_distributed(device)
    try:
        yield context
    except BaseException:
        shutdown_distributed(barrier=False)
        raise
    shutdown_distributed()


def current_context(device: str | torch.device = "cpu") -> DistributedContext:
    """The context of an already initialized process group, or the single process when none is up.

    Args:
        device: this process's device (the trainer passes the env's).
    """
    device = torch.device(device)
    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return DistributedContext(device=device)
    return DistributedContext(
        dist.get_rank(), launch_environment()[1], dist.get_world_size(), device, dist.get_backend()
    )


def process_seed(seed: int, rank: int, iteration: int = 0) -> int:
    """A distinct, well-mixed 31-bit seed for process ``rank`` of a run seeded ``seed``, from ``iteration`` on.

    Mixing (rather than ``seed + rank``) keeps the streams of (run 0, rank 1) and (run 1, rank 0) apart; the
    iteration gives a resumed distributed run fresh random numbers instead of replaying its first ones.
    """
    return int(np.random.SeedSequence((seed, rank, iteration)).generate_state(1)[0] & 0x7FFFFFFF)


def all_reduce_sum_(tensor: torch.Tensor) -> torch.Tensor:
    """Sum ``tensor`` over the processes, in place; returns it."""
    dist.all_reduce(tensor, op=dist.ReduceOp.SUM)
    return tensor


def all_reduce_mean_(tensor: torch.Tensor) -> torch.Tensor:
    """Average ``tensor`` over the processes, in place; returns it."""
    dist.all_reduce(tensor, op=dist.ReduceOp.SUM)
    return tensor.div_(dist.get_world_size())


def all_reduce_gradients_(parameters: Iterable[nn.Parameter]) -> None:
    """Average the gradients of ``parameters`` over the processes through one flat buffer (one collective).

    A parameter without a gradient takes part as zeros, so every process reduces the same buffer layout.
    """
    parameters = list(parameters)
    gradients = [p.grad if p.grad is not None else torch.zeros_like(p) for p in parameters]
    flat = torch.cat([g.reshape(-1) for g in gradients])
    all_reduce_mean_(flat)
    offset = 0
    for parameter, gradient in zip(parameters, gradients):
        count = gradient.numel()
        averaged = flat[offset : offset + count].view_as(gradient)
        if parameter.grad is None:
            parameter.grad = averaged.clone()
        else:
            parameter.grad.copy_(averaged)
        offset += count


def global_mean_std(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and unbiased standard deviation of every element of ``x`` on every process (float64 sums).

    Returns:
        Scalars in ``x``'s dtype, the same on every process.
    """
    moments = torch.stack([torch.tensor(float(x.numel()), device=x.device, dtype=torch.float64),
                           x.double().sum(), x.double().square().sum()])
    count, total, total_square = all_reduce_sum_(moments).unbind()
    mean = total / count
    variance = (total_square - count * mean.square()).clamp_min(0.0) / (count - 1.0)
    return mean.to(x.dtype), variance.sqrt().to(x.dtype)


def broadcast_module_(module: nn.Module, source_rank: int = 0) -> None:
    """Copy ``module``'s parameters and buffers from ``source_rank`` to every process, in place."""
    with torch.no_grad():
        for tensor in [*module.parameters(), *module.buffers()]:
            dist.broadcast(tensor.data, src=source_rank)


def broadcast_object(value: Any, source_rank: int = 0) -> Any:
    """``value`` as ``source_rank`` has it (any picklable object), on every process."""
    holder = [value]
    dist.broadcast_object_list(holder, src=source_rank)
    return holder[0]


def max_over_processes(flag: bool, device: torch.device) -> bool:
    """True on every process when ``flag`` is True on any (e.g. a stop request seen by one of them)."""
    tensor = torch.tensor(float(flag), device=device)
    dist.all_reduce(tensor, op=dist.ReduceOp.MAX)
    return bool(tensor.item())
