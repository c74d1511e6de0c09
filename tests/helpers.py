"""Small shared pieces for tests: stepping a loaded scene eagerly or through a captured graph; a ``decplm`` command
run in the test's own process; a policy that does nothing."""

from __future__ import annotations

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


class Stepper:
    """Steps a :class:`decplm.sim.scene.LoadedScene` with its own states; graph-captured on the CPU too."""

    def __init__(self, scene, capture: bool = True):
        import newton
        import warp as wp

        self.scene = scene
        model = scene.model
        self.state_0, self.state_1 = model.state(), model.state()
        self.control = model.control()
        newton.eval_fk(model, model.joint_q, model.joint_qd, self.state_0)
        self.dt = scene.solver_config.physics_dt
        self._step_pair()  # warm-up (compiles kernels) before capture
        self.graph = None
        if capture:
            with wp.ScopedCapture(device=model.device) as cap:
                self._step_pair()
            self.graph = cap.graph

    def _step_pair(self):
        for _ in range(2):
            self.state_0.clear_forces()
            self.scene.solver.step(self.state_0, self.state_1, self.control, None, self.dt)
            self.state_0, self.state_1 = self.state_1, self.state_0

    def run(self, seconds: float) -> None:
        import warp as wp

        pairs = int(round(seconds / self.dt / 2))
        for _ in range(pairs):
            if self.graph is not None:
                wp.capture_launch(self.graph)
            else:
                self._step_pair()
        wp.synchronize()

    def joint_q(self) -> np.ndarray:
        return self.state_0.joint_q.numpy()

    def joint_qd(self) -> np.ndarray:
        return self.state_0.joint_qd.numpy()


def run_main(args, capfd) -> tuple[int, str, str]:
    """``decplm ARGS`` in this process: the exit status, standard output and standard error (file-descriptor level,
    so whatever Warp or Newton print counts too).

    The same code as ``python -m decplm ARGS`` (``decplm/__main__.py`` only calls ``main``) without a fresh
    interpreter's imports and Warp's hashing of every kernel module, about 25 s a call on the 2-core CI machine. The
    tests that need a process of its own (one killed with SIGKILL, torchrun's two ranks, the README's demo) still
    start one; environment variables come from ``monkeypatch.setenv``."""
    from decplm.cli import main

    capfd.readouterr()  # what came before is not this command's
    try:
        code = main([str(arg) for arg in args])
    except SystemExit as exc:  # argparse's errors and --help: what the interpreter would exit with
        code = exc.code if isinstance(exc.code, int) else 1
    out, err = capfd.readouterr()
    return code, out, err


class StillPolicy:
    """Zero actions (:class:`decplm.sim.evaluation.Policy`): the arms stay at their contact reference, the base
    command is zero."""

    name = "still"

    def bind(self, env):
        pass

    def reset(self, env):
        pass

    def act(self, env):
        env.actions.zero_()
