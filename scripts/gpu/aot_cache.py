"""Build, on a machine with no GPU, the Warp kernel cache a fresh H100 or H200 would spend minutes compiling.

``python scripts/gpu/aot_cache.py OUT.tgz [LOW_LEVEL] [ARCH]`` (CPU; ~10 minutes on 2 cores the first time):
trains the PLM high level for one iteration on 2 CPU worlds (every Warp module the trainer's step loads, MuJoCo-Warp's
per-model kernels included, is then known), compiles each of those modules ahead of time for ``sm_ARCH`` (90: H100 and
H200) as the CUDA runtime would (a cubin: the GPU machines' driver, CUDA 13.0, is older than Warp's NVRTC, 13.4, so
Warp loads cubins there rather than PTX), and packs the binaries and their metadata, laid out as Warp's kernel cache,
into OUT.tgz. ``bash scripts/gpu/warp_cache.sh restore OUT.tgz`` on the GPU machine puts them in its cache.

Warp names each cache entry by a hash of the module's code and options, and the binary by its architecture, so an
entry only serves the very module it was built from: a module whose code differs on the GPU (another commit, or a
kernel MuJoCo-Warp generates differently there) is compiled as usual. The script prints how many modules it built.
"""

from __future__ import annotations

import sys
import tarfile
import tempfile
import time
from pathlib import Path


def main(out: str, low_level: str = "assets/policies/locomotion.pt", arch: int = 90) -> None:
    import warp as wp

    wp.config.quiet = True
    from warp._src import context  # its registry of loaded modules, which Warp does not expose publicly

    from decplm.cli import main as decplm_main

    with tempfile.TemporaryDirectory() as work:
        start = time.perf_counter()
        code = decplm_main([
            "train", "plm", "--variant", "const+,cf+", "--robots", "2", "--phase", "1", "--worlds", "2", "--iterations", "1",
            "--device", "cpu", "--low-level", low_level, "--out", str(Path(work) / "run"),
        ])
        if code:
            raise SystemExit(f"the one-iteration CPU run failed ({code})")
        used = [m for m in context.user_modules.values() if m.execs]
        print(f"{len(used)} modules loaded by the trainer's step ({time.perf_counter() - start:.0f} s)", flush=True)
        cache = Path(work) / "cache"
        built, failed = 0, []
        start = time.perf_counter()
        for module in used:
            identifier = module.get_module_identifier(block_dim=module.options["block_dim"])
            try:
                wp.compile_aot_module(module, arch=arch, use_ptx=False, module_dir=cache / identifier)
                built += 1
            except Exception as exc:  # a module that cannot be built ahead of time is compiled on the GPU as before
                failed.append(f"{module.name}: {type(exc).__name__}: {exc}"[:200])
        print(f"built {built} modules for sm_{arch} in {time.perf_counter() - start:.0f} s; {len(failed)} not built", flush=True)
        for line in failed:
            print("  not built:", line)
        with tarfile.open(out, "w:gz") as tar:
            for path in sorted(cache.rglob("*")):
                if path.is_file() and path.suffix in (".cubin", ".meta"):
                    tar.add(path, arcname=str(path.relative_to(cache)))
        print(f"wrote {out} ({Path(out).stat().st_size / 2**20:.1f} MiB)")


if __name__ == "__main__":
    main(sys.argv[1], *sys.argv[2:3], *[int(a) for a in sys.argv[3:4]])
