"""Which Warp device to run on, and what to call it in results."""

from __future__ import annotations

import os
import platform
from pathlib import Path

from decplm.errors import DecplmError


def resolve_device(device: str | None) -> str:
    """``cuda:0`` when Warp sees a GPU (unless ``CUDA_VISIBLE_DEVICES`` is empty) for ``None``; ``cuda`` means
    ``cuda:0``; a CUDA device asked for on a machine without one (or past its GPU count) is refused with a clear
    message."""
    import warp as wp

    wp.init()
    if device is None:
        if os.environ.get("CUDA_VISIBLE_DEVICES", None) == "":
            return "cpu"
        return "cuda:0" if wp.is_cuda_available() else "cpu"
    if device.startswith("cuda") and not wp.is_cuda_available():
        raise DecplmError(f"device '{device}' asked for, but Warp sees no CUDA device")
    if device == "cuda":
        device = "cuda:0"
    if device.startswith("cuda:") and int(device.split(":", 1)[1]) >= wp.get_cuda_device_count():
        raise DecplmError(f"device '{device}' asked for, but Warp sees {wp.get_cuda_device_count()} CUDA device(s)")
    return device


def device_name(device: str) -> str:
    """The GPU's name for a CUDA device, else the CPU's model and core count (for benchmark rows)."""
    if device.startswith("cuda"):
        import warp as wp

        return wp.get_device(device).name
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return f"{line.split(':', 1)[1].strip()} ({os.cpu_count()} cores)"
    except OSError:
        pass
    return f"{platform.processor() or 'cpu'} ({os.cpu_count()} cores)"
