"""The GPU kernels shipped ahead of time (:mod:`decplm.sim.kernel_archive`): the build records the block size each
launch asks for and the commands it is given, the install adds what a kernel cache lacks and nothing else, and the
shipped archive holds the modules this code's step loads."""

from __future__ import annotations

import io
import json
import tarfile

import numpy as np
import pytest
import warp as wp

from decplm.sim import kernel_archive
from decplm.sim.kernel_archive import CUDA_DEFAULT_BLOCK_DIM, compile_for_block_dim, recording_block_dims


@wp.kernel(module="unique")
def _plain(values: wp.array(dtype=float)):
    values[wp.tid()] += 1.0


@wp.kernel(module="unique")
def _tiled(values: wp.array(dtype=float)):
    i, lane = wp.tid()
    if lane == 0:
        values[i] += 1.0


def test_the_build_notes_the_block_size_each_launch_asks_for_and_names_each_cubin_by_it(tmp_path):
    values = wp.zeros(4, dtype=float, device="cpu")
    launch, launch_tiled = wp.launch, wp.launch_tiled
    with recording_block_dims() as requested:
        wp.launch(_plain, dim=4, inputs=[values], device="cpu")
        wp.launch(_plain, dim=4, inputs=[values], device="cpu", block_dim=128)
        # The CPU runs it with a block of 1; a GPU would launch it with 64, and its cache entry is named by that.
        wp.launch_tiled(_tiled, dim=[4], inputs=[values], block_dim=64, device="cpu")
    assert requested[_plain.module] == {CUDA_DEFAULT_BLOCK_DIM, 128}
    assert requested[_tiled.module] == {64}
    assert np.allclose(values.numpy(), 3.0)  # the launches ran
    assert wp.launch is launch and wp.launch_tiled is launch_tiled  # Warp's own functions are back

    identifier = compile_for_block_dim(_tiled.module, 64, 90, tmp_path)
    assert identifier == _tiled.module.get_module_identifier(block_dim=64)
    assert identifier != _tiled.module.get_module_identifier(block_dim=CUDA_DEFAULT_BLOCK_DIM)
    built = sorted(p.name for p in (tmp_path / identifier).iterdir())
    assert any(name.endswith(".sm90.cubin") for name in built) and any(name.endswith(".meta") for name in built), built


def test_the_build_records_its_commands_and_writes_their_modules_with_a_manifest(tmp_path, monkeypatch):
    """The commands run while the block sizes are recorded (here stand-ins that launch one kernel); each variant they
    loaded is built and packed beside the manifest; a failing command stops the build before an archive is written."""
    import decplm.cli

    calls, recording = [], []
    values = wp.zeros(4, dtype=float, device="cpu")

    def fake_main(argv):
        calls.append(argv)
        recording.append(wp.launch.__name__ == "recording_launch")
        wp.launch(_plain, dim=4, inputs=[values], device="cpu", block_dim=32)
        return 0

    monkeypatch.setattr(decplm.cli, "main", fake_main)
    monkeypatch.setattr(kernel_archive, "compile_for_block_dim", _fake_compile)
    manifests = kernel_archive.build(tmp_path, archs=(90, 80), low_level="low.pt", policy="team.pt", log=lambda line: None)
    out, manifest = tmp_path / "sm_90.tar.xz", manifests[90]
    assert [argv[:2] for argv in calls] == [["train", "plm"], ["train", "locomotion"], ["sweep", "--policy"]]
    assert calls[0][calls[0].index("--low-level") + 1] == "low.pt" and "cpu" in calls[0]
    assert calls[2][calls[2].index("--policy") + 1] == "shipped=team.pt" and "team,ood,lose" in calls[2]
    assert all(recording)
    entry = _plain.module.get_module_identifier(block_dim=32)
    assert entry in manifest["modules"] and manifest["warp"] == wp.__version__ and manifest["arch"] == 90
    assert kernel_archive.archive_manifest(out) == manifest
    with tarfile.open(out) as tar:
        assert f"{entry}/{entry}.sm90.cubin" in tar.getnames()
    with tarfile.open(tmp_path / "sm_80.tar.xz") as tar:  # the same recording, built for another architecture
        assert f"{entry}/{entry}.sm80.cubin" in tar.getnames() and manifests[80]["modules"] == manifest["modules"]
    assert len(calls) == 3  # one recording for both

    calls.clear()
    kernel_archive.build(tmp_path / "trainers", sweep=False, log=lambda line: None)
    assert [argv[1] for argv in calls] == ["plm", "locomotion"]

    monkeypatch.setattr(decplm.cli, "main", lambda argv: 3)
    with pytest.raises(RuntimeError, match="failed on the CPU; no archive"):
        kernel_archive.build(tmp_path / "failed", log=lambda line: None)
    assert not (tmp_path / "failed").exists()


def _fake_compile(module, block_dim, arch, cache):
    """What compile_for_block_dim leaves in the cache, without NVRTC: a cubin and a meta file under the entry."""
    module.get_module_hash(block_dim)
    identifier = module.get_module_identifier(block_dim=block_dim)
    (cache / identifier).mkdir(parents=True, exist_ok=True)
    (cache / identifier / f"{identifier}.sm{arch}.cubin").write_bytes(b"cubin " + identifier.encode())
    (cache / identifier / f"{identifier}.sm{arch}.meta").write_text("{}")
    return identifier


def _archive(path, files: dict[str, bytes], warp_version: str = wp.__version__):
    with tarfile.open(path, "w:xz") as tar:
        for name, data in {kernel_archive.MANIFEST: json.dumps({"warp": warp_version}).encode(), **files}.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return path


def test_install_adds_the_entries_a_kernel_cache_lacks_and_leaves_the_rest(tmp_path):
    cache = tmp_path / "cache"
    (cache / "m_1").mkdir(parents=True)
    (cache / "m_1" / "m_1.sm90.cubin").write_bytes(b"compiled here")
    archive = _archive(tmp_path / "sm_90.tar.xz", {"m_1/m_1.sm90.cubin": b"shipped", "m_1/m_1.sm90.meta": b"{}",
                                                   "m_2/m_2.sm90.cubin": b"shipped 2"})
    assert kernel_archive.install_archive(archive, cache, wp.__version__) == 2
    assert (cache / "m_1" / "m_1.sm90.cubin").read_bytes() == b"compiled here"  # what was there stays
    assert (cache / "m_2" / "m_2.sm90.cubin").read_bytes() == b"shipped 2"
    assert not (cache / kernel_archive.MANIFEST).exists()
    assert kernel_archive.install_archive(archive, cache, wp.__version__) == 0  # a second install adds nothing
    assert sorted(p.name for p in (cache / "m_2").iterdir()) == ["m_2.sm90.cubin"]  # no partial files left

    other = _archive(tmp_path / "other.tar.xz", {"m_3/m_3.sm90.cubin": b"x"}, warp_version="0.0.1")
    assert kernel_archive.install_archive(other, cache, wp.__version__) == 0  # another Warp's entries cannot match
    outside = _archive(tmp_path / "outside.tar.xz", {"../evil.cubin": b"x"})
    with pytest.raises(ValueError, match="outside the kernel cache"):
        kernel_archive.install_archive(outside, cache, wp.__version__)


def test_install_does_nothing_on_the_cpu(monkeypatch):
    monkeypatch.setattr(kernel_archive, "install_archive", lambda *args: pytest.fail("installed for the CPU"))
    assert kernel_archive.install("cpu") == 0


SHIPPED_ARCHIVES = sorted(kernel_archive.ARCHIVE_DIR.glob("sm_*.tar.xz"))


@pytest.fixture(scope="module")
def step_variants(tmp_path_factory) -> dict[str, str]:
    """``{entry name: "module (block size)"}`` of every (module, block size) a PLM env's step in the training
    condition (with and without the IK arm reference) and a locomotion env's step run, named as a GPU would look them up (zero-sized launches load nothing
    and are left out)."""
    from decplm.sim.locomotion_env import LocomotionEnv, LocomotionEnvConfig
    from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
    from decplm.usd.scene import SceneConfig, write_scene_usd

    path = write_scene_usd(tmp_path_factory.mktemp("archive") / "box2.usda", SceneConfig(payload="box", robot_count=2))
    env = PLMEnv(path, PLMEnvConfig(world_count=1, device="cpu", phase=3, seed=1, capture_graph=False))
    # the shipped team's recipe: the IK arm reference (its own module), here with the grip loop on
    ik_env = PLMEnv(path, PLMEnvConfig(world_count=1, device="cpu", phase=3, seed=1, capture_graph=False, arm_reference_ik=True,
                                       arm_squeeze_reference=0.06, arm_reference_grip_gain=0.002))
    walker = LocomotionEnv(LocomotionEnvConfig(world_count=1, capture_graph=False), device="cpu")
    walker.reset()
    with recording_block_dims() as requested:
        for plm in (env, ik_env):
            plm.actions.assign(np.full((1, 2, 9), 0.1, dtype=np.float32))
            plm.step()
        walker.actions.assign(np.full(walker.actions.shape, 0.1, dtype=np.float32))
        walker.step()
    variants = {}
    for module, block_dims in requested.items():
        for block_dim in block_dims if module.execs else ():
            module.get_module_hash(block_dim)
            variants[module.get_module_identifier(block_dim=block_dim)] = f"{module.name} (block {block_dim})"
    assert len(variants) > 20
    return variants


def test_the_package_ships_kernels_for_the_h100_and_h200():
    assert kernel_archive.archive_path(90) in SHIPPED_ARCHIVES


@pytest.mark.parametrize("archive", SHIPPED_ARCHIVES, ids=[path.name for path in SHIPPED_ARCHIVES])
def test_the_shipped_archive_holds_every_module_this_codes_step_runs(archive, step_variants):
    """Each module variant the steps run is in each shipped archive: a kernel changed without ``decplm kernels build``
    fails here."""
    manifest = kernel_archive.archive_manifest(archive)
    assert manifest["warp"] == wp.__version__, "the shipped kernels were built with another Warp: decplm kernels build"
    assert archive.name == f"sm_{manifest['arch']}.tar.xz"
    missing = sorted(name for entry, name in step_variants.items() if entry not in manifest["modules"])
    assert not missing, f"not in {archive.name} (rebuild it: decplm kernels build): {missing}"
