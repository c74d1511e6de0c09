"""Shared test set-up: CPU by default (CI has no GPU), CUDA tests only where a device exists."""

from __future__ import annotations

import os

os.environ.setdefault("CUDA_VISIBLE_DEVICES", "")

import pytest  # noqa: E402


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
