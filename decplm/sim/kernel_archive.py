"""Warp kernels compiled ahead of time for a GPU architecture and shipped with the package (a short cold start).

Warp compiles a module the first time one of its kernels runs on a device. The trainers' and the evaluation's steps
load about a hundred modules, MuJoCo-Warp's solver among them, and a fresh GPU machine spends minutes compiling them
before its first step. The package therefore ships the cubins of every module that ``decplm train plm``,
``decplm train locomotion`` and the sweeps load (team sizes 2-10, the other payloads, a robot lost: MuJoCo-Warp
specializes three solver kernels to each model's size), laid out as Warp's kernel cache, one archive an
architecture: ``decplm/data/kernels/sm_90.tar.xz`` for the H100 and H200 (others are built as below and put beside
it). Before the first kernel runs on a CUDA device, :func:`install` copies the entries its Warp kernel cache lacks
(``DECPLM_SHIPPED_KERNELS=0`` turns it off).

An archive is built on a machine without a GPU (``decplm kernels build --arch 90``, about 20 minutes on 2 cores;
``--arch 80,89,90`` builds several from one recording): the commands above run once on the CPU at their smallest
while every launch's module and CUDA block size is recorded, then each (module, block size) variant is compiled for
each architecture with Warp's NVRTC. The block size is recorded as the CUDA runtime would resolve it, because the
CPU replaces the sizes of tiled launches by 1 and an entry is named by it.

Warp names each entry by a hash of the module's code and options, so an entry serves only the very module it was
built from: a module changed since the build (other code, another team size's specialized solver kernels) is
compiled as before, and a foreign or stale entry is never used. The archives hold cubins, which load on their exact
architecture. Warp picks cubins by itself when the driver is older than its NVRTC (as on CUDA 13.0 drivers) and PTX
otherwise, so :func:`install` asks for cubins (``wp.config.cuda_output``) unless the user chose a format.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import tarfile
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ARCHIVE_DIR = Path(__file__).resolve().parent.parent / "data" / "kernels"
MANIFEST = "manifest.json"
CUDA_DEFAULT_BLOCK_DIM = 256
"""What a CUDA launch uses when it names no block size (Warp's ``_resolve_launch_block_dim``)."""

_installed: set[tuple[str, int]] = set()


def archive_path(arch: int) -> Path:
    """Where the package keeps the archive for ``sm_<arch>``."""
    return ARCHIVE_DIR / f"sm_{arch}.tar.xz"


def install(device) -> int:
    """Copy into Warp's kernel cache the shipped entries for ``device``'s architecture that it lacks, once per process
    and architecture; returns how many files were added (0 on the CPU, without an archive for the architecture, for
    another Warp version, or with ``DECPLM_SHIPPED_KERNELS=0``)."""
    import warp as wp

    device = wp.get_device(device)
    if not device.is_cuda or os.environ.get("DECPLM_SHIPPED_KERNELS", "1") == "0":
        return 0
    cache = str(wp.config.kernel_cache_dir)
    if (cache, device.arch) in _installed:
        return 0
    _installed.add((cache, device.arch))
    path = archive_path(device.arch)
    if not path.is_file():
        return 0
    if wp.config.cuda_output is None:
        wp.config.cuda_output = "cubin"  # the archive's format, whatever the driver's version
    return install_archive(path, Path(cache), wp.__version__)


def install_archive(path: Path, cache: Path, warp_version: str) -> int:
    """Add to the kernel cache folder ``cache`` each file of the archive ``path`` it lacks; returns how many. An
    archive built with another Warp version is skipped (its entries could not match). Each file is written beside its
    place and renamed into it, so processes installing at once never see half a file."""
    added, root = 0, cache.resolve()
    with tarfile.open(path) as tar:
        manifest = json.load(tar.extractfile(MANIFEST))
        if manifest.get("warp") != warp_version:
            return 0
        for member in tar:
            if not member.isfile() or member.name == MANIFEST:
                continue
            target = cache / member.name
            if root not in target.resolve().parents:
                raise ValueError(f"{path}: entry {member.name!r} lies outside the kernel cache")
            if target.exists():
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=target.parent, delete=False) as part:
                part.write(tar.extractfile(member).read())
            os.replace(part.name, target)
            added += 1
    return added


def archive_manifest(path: Path) -> dict:
    """The manifest an archive was written with (Warp version, architecture, commit, modules, commands)."""
    with tarfile.open(path) as tar:
        return json.load(tar.extractfile(MANIFEST))


# ------------------------------------------------------------------------------------------------------------------
# building an archive (CPU)
# ------------------------------------------------------------------------------------------------------------------


def recorded_commands(work: Path, low_level: str, policy: str, sweep: bool) -> list[list[str]]:
    """The ``decplm`` commands whose launches an archive is built from, each at its smallest, on the CPU."""
    commands = [
        ["train", "plm", "--variant", "const+,cf+", "--robots", "2", "--phase", "3", "--worlds", "2", "--iterations", "1",
         "--device", "cpu", "--low-level", low_level, "--out", str(work / "plm")],
        ["train", "locomotion", "--worlds", "2", "--iterations", "1", "--device", "cpu", "--out", str(work / "locomotion")],
    ]
    if sweep:
        commands.append(["sweep", "--policy", f"shipped={policy}", "--parts", "team,ood,lose", "--lose-robots", "3",
                         "--episodes", "1",
                         "--worlds", "1", "--device", "cpu", "--out", str(work / "sweep")])
    return commands


def build(out_dir: Path = ARCHIVE_DIR, archs: tuple[int, ...] = (90,), low_level: str | None = None,
          policy: str | None = None, sweep: bool = True, log=print) -> dict[int, dict]:
    """Run :func:`recorded_commands` on the CPU once, compile every (module, block size) variant they loaded for each
    ``sm_<arch>`` of ``archs``, and write each architecture's with a manifest to ``out_dir/sm_<arch>.tar.xz``;
    returns the manifests by architecture."""
    from warp._src import context  # its registry of loaded modules, which Warp does not expose publicly

    from decplm.cli import main as decplm_main
    from decplm.sim.policy_sources import SHIPPED_POLICIES

    low_level = low_level or str(SHIPPED_POLICIES / "locomotion.pt")
    policy = policy or str(SHIPPED_POLICIES / "high_level.pt")
    manifests = {}
    with tempfile.TemporaryDirectory() as work_dir:
        work = Path(work_dir)
        commands = recorded_commands(work, low_level, policy, sweep)
        start = time.perf_counter()
        with recording_block_dims() as requested:
            for argv in commands:
                if decplm_main(argv):
                    raise RuntimeError(f"'decplm {' '.join(argv)}' failed on the CPU; no archive was written")
        used = [m for m in context.user_modules.values() if m.execs]
        variants = [(m, b) for m in used for b in sorted(requested.get(m) or {int(m.options["block_dim"])})]
        log(f"{len(used)} modules loaded ({time.perf_counter() - start:.0f} s), {len(variants)} (module, block size) variants")
        for module, block_dim in variants:
            module.get_module_hash(block_dim)  # resolved here, one thread, before the compiles run on several
        checkout = str(SHIPPED_POLICIES.parents[1]) + os.sep  # the manifest names files as the checkout does
        recorded = ["decplm " + " ".join(argv).replace(work_dir, "WORK").replace(checkout, "") for argv in commands]
        for arch in archs:
            manifests[arch] = _write_archive(variants, arch, work / f"cache_{arch}", out_dir / f"sm_{arch}.tar.xz", recorded, log)
    return manifests


def _write_archive(variants: list, arch: int, cache: Path, out: Path, commands: list[str], log) -> dict:
    """Compile ``variants`` for ``sm_<arch>`` into the folder ``cache`` on every core (as ``wp.force_load`` compiles)
    and pack their binaries with a manifest into ``out``; returns the manifest."""
    import warp as wp

    from decplm.provenance import git_commit

    built, failed = [], []
    start = time.perf_counter()
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as executor:
        futures = {executor.submit(compile_for_block_dim, m, b, arch, cache): (m, b) for m, b in variants}
        for future, (module, block_dim) in futures.items():
            try:
                built.append(future.result())
            except Exception as exc:  # noqa: BLE001 (a module that cannot be built ahead of time compiles on the GPU)
                failed.append(f"{module.name} (block {block_dim}): {type(exc).__name__}: {exc}"[:200])
    log(f"built {len(built)} variants for sm_{arch} in {time.perf_counter() - start:.0f} s; {len(failed)} not built")
    for line in failed:
        log(f"  not built: {line}")
    manifest = {"warp": wp.__version__, "arch": arch, "commit": git_commit(), "modules": sorted(built),
                "not_built": failed, "commands": commands}
    out.parent.mkdir(parents=True, exist_ok=True)
    with tarfile.open(out, "w:xz", preset=9) as tar:
        text = json.dumps(manifest, indent=1).encode()
        info = tarfile.TarInfo(MANIFEST)
        info.size = len(text)
        tar.addfile(info, io.BytesIO(text))
        for path in sorted(cache.rglob("*")):
            if path.is_file() and path.suffix in (".cubin", ".meta"):
                tar.add(path, arcname=str(path.relative_to(cache)), filter=_plain_member)
    log(f"wrote {out} ({out.stat().st_size / 2**20:.1f} MiB)")
    return manifest


def _plain_member(info: tarfile.TarInfo) -> tarfile.TarInfo:
    """An archive member without this machine's owner and times (the same build gives the same bytes)."""
    info.uid = info.gid = 0
    info.uname = info.gname = ""
    info.mtime = 0
    return info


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


def compile_for_block_dim(module, block_dim: int, arch: int, cache: Path) -> str:
    """Build ``module``'s cubin for ``sm_arch`` and CUDA block size ``block_dim`` into ``cache``, named as a GPU's
    ``Module.load`` would look it up (what ``wp.compile_aot_module`` does for the module's default size only);
    returns the entry's name."""
    module.get_module_hash(block_dim)  # resolves and keeps this variant's options, as Module.load does
    options = module.resolved_options[block_dim]
    identifier = module.get_module_identifier(block_dim=block_dim)
    module._compile(None, cache / identifier, output_arch=arch, use_ptx=False, options=options)
    return identifier
