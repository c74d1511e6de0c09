"""Shared test set-up: CPU by default (CI has no GPU), CUDA tests only where a device exists."""

from __future__ import annotations

import hashlib
import os

# CI and the 2-core machines have no GPU; on a GPU machine, DECPLM_TEST_DEVICES=cuda runs the tests that take a
# ``device`` on cuda:0 as well.
if os.environ.get("DECPLM_TEST_DEVICES") != "cuda":
    os.environ.setdefault("CUDA_VISIBLE_DEVICES", "")

# Under pytest-xdist every worker is one process per core: torch's own thread pool on top of it (one thread per core
# in each worker, and in every subprocess a CLI test starts) oversubscribes the cores; a toy-training test took 74 s
# that way against 17 s alone on the 2-core CI machine. One thread a worker, unless the caller chose.
if "PYTEST_XDIST_WORKER" in os.environ:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")

import pytest


def _devices() -> list[str]:
    import warp as wp

    wp.config.quiet = True
    wp.init()
    devices = ["cpu"]
    if wp.is_cuda_available():
        devices.append("cuda:0")
    return devices


@pytest.fixture(scope="session", autouse=True)
def authored_scenes_once(tmp_path_factory):
    """A scene of a built-in payload is authored once per run: ``decplm.usd.scene.build_scene_stage`` (which
    ``write_scene_usd``, the evaluations, sweeps and training runs call) keeps each config's stage as USD text in a
    folder every xdist worker shares, and hands each later caller a fresh stage read from it. The contact planning
    and the arms' IK behind a scene took about 2 s each time, ~250 s of the suite's test time for 130 scenes of
    which 59 were the default two-robot box. The text is the authored stage's, so every test reads what authoring
    made; errors are never kept (each call raises anew), nor a payload file's scene (its file may change). A test
    that changes what authoring reads (a patched module constant) must not rely on this: its config is the key."""
    import fcntl

    from pxr import Sdf, Usd

    import decplm.usd.scene as scene_module
    from decplm.usd.payload import PAYLOAD_KINDS

    base = tmp_path_factory.getbasetemp()
    folder = (base.parent if "PYTEST_XDIST_WORKER" in os.environ else base) / "authored-scenes"
    folder.mkdir(exist_ok=True)
    build = scene_module.build_scene_stage

    def build_scene_stage(config):
        if config.payload not in PAYLOAD_KINDS:
            return build(config)
        path = folder / f"{hashlib.sha1(repr(config).encode()).hexdigest()}.usda"
        with open(path.with_suffix(".lock"), "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # the other worker waits for a scene it is authoring, not author it too
            if path.exists():
                text = path.read_text()
            else:
                stage = build(config)  # held: the root layer is a weak pointer that dies with its stage
                text = stage.GetRootLayer().ExportToString()
                path.with_suffix(".part").write_text(text)
                path.with_suffix(".part").replace(path)
        layer = Sdf.Layer.CreateAnonymous(".usda")
        layer.ImportFromString(text)
        return Usd.Stage.Open(layer)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(scene_module, "build_scene_stage", build_scene_stage)
        yield


@pytest.fixture(scope="session")
def warp_devices() -> list[str]:
    """The Warp devices every kernel test runs on: cpu, and cuda:0 where present."""
    return _devices()


def pytest_generate_tests(metafunc):
    # Any test that takes a ``device`` argument runs once per available Warp device.
    if "device" in metafunc.fixturenames:
        metafunc.parametrize("device", _devices())


@pytest.fixture
def decplm_cli(capfd, monkeypatch):
    """``decplm_cli(*args, **env)``: ``decplm ARGS`` run in the test's process (:func:`tests.helpers.run_main`), as
    a ``subprocess.CompletedProcess`` (returncode, stdout, stderr); keyword arguments are environment variables it
    runs with (they stay set for the rest of the test), CUDA_VISIBLE_DEVICES is empty."""
    import subprocess

    from tests.helpers import run_main

    def run(*args, **env) -> subprocess.CompletedProcess:
        monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "")
        for name, value in env.items():
            monkeypatch.setenv(name, str(value))
        code, out, err = run_main(args, capfd)
        return subprocess.CompletedProcess(["decplm", *map(str, args)], code, out, err)

    return run


@pytest.fixture
def env_step_clock(monkeypatch):
    """A clock for ``--time-limit`` tests on which every step of the torch env takes one second: ``decplm.time_limit``
    reads it, each ``TorchVecEnv.step`` advances it. Returns the one-element list holding the time [s]."""
    from decplm import time_limit
    from decplm.sim.torch_bridge import TorchVecEnv

    now = [0.0]
    step = TorchVecEnv.step

    def timed_step(self, actions):
        now[0] += 1.0
        return step(self, actions)

    monkeypatch.setattr(time_limit, "clock", lambda: now[0])
    monkeypatch.setattr(TorchVecEnv, "step", timed_step)
    return now
