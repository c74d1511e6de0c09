"""Compiling the step's Warp modules before it first runs (a shorter cold start): the dry pass finds every module
variant the step loads, leaves no trace in the physics, and the step then compiles nothing."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest
import warp as wp

from decplm.sim.module_preload import step_module_variants
from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
from decplm.usd.scene import SceneConfig, write_scene_usd


@contextlib.contextmanager
def counting_new_loads():
    """Counts the module variants loaded that were not loaded yet, while inside."""
    from warp._src import context

    load, new = context.Module.load, []

    def counting(module, device, block_dim=None, *args, **kwargs):
        block = block_dim if block_dim is not None else module.options["block_dim"]
        if (context.runtime.get_device(device).context, block) not in module.execs:
            new.append(module.name)
        return load(module, device, block_dim, *args, **kwargs)

    context.Module.load = counting
    try:
        yield new
    finally:
        context.Module.load = load


def unload_every_module() -> None:
    """Forget every loaded Warp module in this process (the next launch loads it again, from the kernel cache)."""
    import warp as wp
    from warp._src import context

    wp.synchronize()
    for module in list(context.user_modules.values()):
        module.unload()


@pytest.fixture(scope="module")
def scene_path(tmp_path_factory):
    return write_scene_usd(tmp_path_factory.mktemp("preload") / "box2.usda", SceneConfig(payload="box", robot_count=2))


def test_a_preloaded_env_compiles_nothing_at_its_first_step_and_steps_as_one_that_did(scene_path):
    rng = np.random.default_rng(4)
    actions = [rng.uniform(-0.3, 0.3, size=(2, 2, 9)).astype(np.float32) for _ in range(6)]
    make = lambda preload: PLMEnv(scene_path, PLMEnvConfig(world_count=2, device="cpu", phase=3, seed=5, capture_graph=False,
                                                           preload_modules=preload))
    unload_every_module()
    plain = make(False)
    plain.actions.assign(actions[0])
    with counting_new_loads() as loaded_by_first_step:
        plain.step()
    assert loaded_by_first_step, "the control loaded nothing at its first step: the test would not see a preload"
    assert step_module_variants(plain._step, "cpu") == {}  # everything it launches is loaded now

    unload_every_module()
    preloaded = make(True)
    preloaded.actions.assign(actions[0])
    with counting_new_loads() as loaded_late:
        preloaded.step()
    assert loaded_late == [], f"modules the dry pass missed: {sorted(set(loaded_late))}"
    assert set(loaded_by_first_step) <= {m.name for m in _loaded_modules()}

    # The dry pass launched nothing that the reset did not write anew: both envs step alike.
    for step_actions in actions[1:]:
        for env in (plain, preloaded):
            env.actions.assign(step_actions)
            env.step()
    for group in ("policy", "critic"):
        np.testing.assert_array_equal(preloaded.observations[group].numpy(), plain.observations[group].numpy())
    np.testing.assert_array_equal(preloaded.state_0.joint_q.numpy(), plain.state_0.joint_q.numpy())


def _loaded_modules():
    from warp._src import context

    return [module for module in context.user_modules.values() if module.execs]


@wp.kernel
def _fill_ones(values: wp.array(dtype=float)):
    values[wp.tid()] = 1.0


def test_a_module_loaded_outside_a_launch_is_loaded_for_real_in_the_dry_pass():
    # On CUDA, MuJoCo-Warp's broadphase calls wp.get_suggested_block_size, which loads the kernel's module outside any
    # launch (to read its occupancy) and then launches with the answer: the dry pass must let that load happen.
    values = wp.zeros(4, device="cpu")

    def step():
        _fill_ones.module.load("cpu")  # what get_suggested_block_size does on a CUDA device
        wp.launch(_fill_ones, dim=4, inputs=[values], device="cpu")

    unload_every_module()
    variants = step_module_variants(step, "cpu")  # before, the load raised the dry pass's skip out of the step
    assert set(variants) <= {_fill_ones.module}
    assert _fill_ones.module.execs, "the load outside the launch did not happen"
    assert values.numpy().tolist() == [0.0] * 4  # the launch itself was skipped
