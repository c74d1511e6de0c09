"""Shared test set-up: CPU by default (CI has no GPU), CUDA tests only where a device exists."""

from __future__ import annotations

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
