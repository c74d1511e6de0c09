"""The frozen low-level MLP kernel of an older commit against the current one, side by side in one process.

``python scripts/gpu/mlp_ab.py [OLD_COMMIT] [DEVICE] [ROWS]``: graph-captured forward passes of a random
3x128 ELU network (48 inputs, 12 outputs) over ROWS robots (default 16,384: 8,192 worlds x 2), milliseconds
per pass and the largest output difference. OLD_COMMIT defaults to 09549c3, the last one-robot-per-thread kernel.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import warp as wp

from decplm.kernels import mlp as current


def load_old(commit: str):
    source = subprocess.run(["git", "show", f"{commit}:decplm/kernels/mlp.py"], check=True, capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "mlp_old.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("mlp_old", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main(commit: str = "09549c3", device: str = "cuda", rows: int = 16384) -> None:
    sizes = (48, 128, 128, 128, 12)
    rng = np.random.default_rng(0)
    f32 = lambda a: wp.array(np.asarray(a, np.float32), dtype=float, device=device)
    weights = [f32(rng.normal(size=(i, o)) / np.sqrt(i)) for i, o in zip(sizes[:-1], sizes[1:])]
    biases = [f32(rng.normal(size=o)) for o in sizes[1:]]
    x = f32(rng.normal(size=(rows // 2, 2, sizes[0])))
    mean, inv_std = f32(np.zeros(sizes[0])), f32(np.ones(sizes[0]))
    hidden = [wp.zeros((rows // 2, 2, h), dtype=float, device=device) for h in sizes[1:-1]]
    results = {}
    for name, module in (("old", load_old(commit)), ("new", current)):
        out = wp.zeros((rows // 2, 2, sizes[-1]), dtype=float, device=device)
        module.evaluate_mlp(x, mean, inv_std, 5.0, weights, biases, 1, hidden, out)  # compile and warm up
        with wp.ScopedCapture(device=device) as capture:
            module.evaluate_mlp(x, mean, inv_std, 5.0, weights, biases, 1, hidden, out)
        repeats = 20 if wp.get_device(device).is_cpu else 1000
        wp.capture_launch(capture.graph)
        wp.synchronize_device(device)
        start = time.perf_counter()
        for _ in range(repeats):
            wp.capture_launch(capture.graph)
        wp.synchronize_device(device)
        results[name] = (1e3 * (time.perf_counter() - start) / repeats, out.numpy().copy())
    (old_ms, old_out), (new_ms, new_out) = results["old"], results["new"]
    print(f"{wp.get_device(device).name}, {rows} rows: old {old_ms:.4f} ms, new {new_ms:.4f} ms, "
          f"{old_ms / new_ms:.2f}x, largest difference {np.abs(old_out - new_out).max():.1e}")


if __name__ == "__main__":
    args = sys.argv[1:]
    main(*(args[:1] or ["09549c3"]), *(args[1:2] or ["cuda"]), *([int(args[2])] if len(args) > 2 else []))
