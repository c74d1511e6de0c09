"""Build, on a machine with no GPU, the Warp kernel cache a fresh H100 or H200 would spend minutes compiling.

``python scripts/gpu/aot_cache.py OUT.tgz [LOW_LEVEL] [ARCH]`` (CPU; ~10 minutes on 2 cores the first time):
trains the PLM high level for one iteration on 2 CPU worlds (every Warp module the trainer's step loads, MuJoCo-Warp's
per-model kernels included, is then known), compiles each of those modules ahead of time for ``sm_ARCH`` (90: H100 and
H200) as the CUDA runtime would (a cubin: the GPU machines' driver, CUDA 13.0, is older than Warp's NVRTC, 13.4, so
Warp loads cubins there rather than PTX), and packs the binaries and their metadata, laid out as Warp's kernel cache,
into OUT.tgz. ``bash scripts/gpu/warp_cache.sh restore OUT.tgz`` on the GPU machine puts them in its cache.

With ``AOT_SWEEP_POLICY=POLICY`` (a policy as ``decplm sweep --policy`` takes it, e.g. the committed
``assets/policies/high_level.pt``) it also runs issue 7's sweep of that policy, one episode in one world a job, over
the team sizes 2..10 and the other payloads (``--parts team,ood``; about 5 more minutes). MuJoCo-Warp specializes three
of its solver kernels to a model's size (``solve_init_jaref``, ``update_gradient_cholesky_blocked``,
``linesearch_jv_fused``: checked on the CPU, a 7-robot evaluation compiled those three and nothing else), so a
training-only cache leaves each new team size of a GPU sweep to compile them; the evaluation's own kernels come in too.

Warp names each cache entry by a hash of the module's code and options, the CUDA block size among them, and the
binary by its architecture, so an entry only serves the very module it was built from: a module whose code differs
on the GPU (another commit, or a kernel MuJoCo-Warp generates differently there) is compiled as usual. The block
size is the one each launch asks for: 256 by default, but MuJoCo-Warp launches its solver's tile kernels (Cholesky,
line search, gradient) with sizes of their own (``Model.block_dim``), which the CPU overrides to 1. So the CPU run
records the block size every launch requests, and each module is built once per size its launches asked for (a
module built for 256 alone would miss on the GPU wherever its launches ask for 32 or 64). The script prints how many
modules and variants it built.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tarfile
import tempfile
import time
from pathlib import Path


def main(out: str, low_level: str = "assets/policies/locomotion.pt", arch: int = 90, sweep_policy: str | None = None) -> None:
    import warp as wp

    wp.config.quiet = True
    from warp._src import context  # its registry of loaded modules, which Warp does not expose publicly

    from decplm.cli import main as decplm_main

    with tempfile.TemporaryDirectory() as work:
        start = time.perf_counter()
        with recording_block_dims() as requested:
            code = decplm_main([
                "train", "plm", "--variant", "const+,cf+", "--robots", "2", "--phase", "1", "--worlds", "2", "--iterations", "1",
                "--device", "cpu", "--low-level", low_level, "--out", str(Path(work) / "run"),
            ])
            if code:
                raise SystemExit(f"the one-iteration CPU run failed ({code})")
            if sweep_policy:
                code = decplm_main([
                    "sweep", "--policy", f"aot={sweep_policy}", "--parts", "team,ood", "--episodes", "1", "--worlds", "1",
                    "--device", "cpu", "--out", str(Path(work) / "sweep"),
                ])
                if code:
                    raise SystemExit(f"the one-episode CPU sweep failed ({code})")
        used = [m for m in context.user_modules.values() if m.execs]
        variants = {m: sorted(requested.get(m) or {int(m.options["block_dim"])}) for m in used}
        print(f"{len(used)} modules loaded by the trainer's step ({time.perf_counter() - start:.0f} s), "
              f"{sum(map(len, variants.values()))} (module, block size) variants", flush=True)
        for module, block_dims in variants.items():
            if block_dims != [CUDA_DEFAULT_BLOCK_DIM]:
                print(f"  {module.name}: block sizes {block_dims}", flush=True)
        cache = Path(work) / "cache"
        built, failed = 0, []
        start = time.perf_counter()
        for module, block_dims in variants.items():
            for block_dim in block_dims:
                try:
                    compile_for_block_dim(module, block_dim, arch, cache)
                    built += 1
                except Exception as exc:  # noqa: BLE001 (a module that cannot be built ahead of time is compiled on the GPU as before)
                    failed.append(f"{module.name} (block {block_dim}): {type(exc).__name__}: {exc}"[:200])
        print(f"built {built} variants for sm_{arch} in {time.perf_counter() - start:.0f} s; {len(failed)} not built", flush=True)
        for line in failed:
            print("  not built:", line)
        with tarfile.open(out, "w:gz") as tar:
            for path in sorted(cache.rglob("*")):
                if path.is_file() and path.suffix in (".cubin", ".meta"):
                    tar.add(path, arcname=str(path.relative_to(cache)))
        print(f"wrote {out} ({Path(out).stat().st_size / 2**20:.1f} MiB)")


CUDA_DEFAULT_BLOCK_DIM = 256
"""What a CUDA launch uses when it names no block size (Warp's ``_resolve_launch_block_dim``)."""


@contextlib.contextmanager
def recording_block_dims():
    """Inside the block, note for every ``wp.launch`` (and ``wp.launch_tiled``, which calls it) the block size it
    asks for, as the CUDA runtime would resolve it, under the kernel's module; yields ``{module: {block_dim, ...}}``
    and puts Warp's own functions back on leaving."""
    import warp as wp
    from warp._src import context

    requested: dict = {}
    launch, launch_tiled = context.launch, context.launch_tiled
    inside_tiled = []

    def note(kernel, block_dim) -> None:
        module = getattr(kernel, "module", None)
        if module is not None:
            size = int(block_dim) if block_dim is not None and block_dim > 0 else CUDA_DEFAULT_BLOCK_DIM
            requested.setdefault(module, set()).add(size)

    def recording_launch(kernel, *args, **kwargs):
        if not inside_tiled:
            note(kernel, kwargs.get("block_dim"))
        return launch(kernel, *args, **kwargs)

    def recording_launch_tiled(kernel, *args, **kwargs):
        # launch_tiled resolves the size for the device (1 on the CPU) before it calls launch: note it before that.
        note(kernel, kwargs.get("block_dim"))
        inside_tiled.append(True)
        try:
            return launch_tiled(kernel, *args, **kwargs)
        finally:
            inside_tiled.pop()

    saved = wp.launch, wp.launch_tiled
    context.launch, context.launch_tiled = recording_launch, recording_launch_tiled  # what launch_tiled calls
    wp.launch, wp.launch_tiled = recording_launch, recording_launch_tiled  # what ``wp.launch(...)`` finds
    try:
        yield requested
    finally:
        context.launch, context.launch_tiled = launch, launch_tiled
        wp.launch, wp.launch_tiled = saved


def compile_for_block_dim(module, block_dim: int, arch: int, cache: Path) -> None:
    """Build ``module``'s cubin for ``sm_arch`` and CUDA block size ``block_dim`` into ``cache``, named as a GPU's
    ``Module.load`` would look it up (what ``wp.compile_aot_module`` does for the module's default size only)."""
    module.get_module_hash(block_dim)  # resolves and keeps this variant's options, as Module.load does
    options = module.resolved_options[block_dim]
    identifier = module.get_module_identifier(block_dim=block_dim)
    module._compile(None, cache / identifier, output_arch=arch, use_ptx=False, options=options)


if __name__ == "__main__":
    main(sys.argv[1], *sys.argv[2:3], *[int(a) for a in sys.argv[3:4]], sweep_policy=os.environ.get("AOT_SWEEP_POLICY") or None)
