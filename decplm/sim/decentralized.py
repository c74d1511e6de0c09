"""Decentralized execution: every robot runs its own copy of the exported policy on its own observation only.

:class:`DecentralizedOnnxPolicy` holds one onnxruntime session per robot of a team and, every control step,
calls robot ``r``'s session with nothing but robot ``r``'s ``(1, 66)`` observation row, for each world, and
writes the ``(1, 9)`` answer into that robot's action slot. No robot sees another's observation, action or
hidden state; the only thing they share is the payload they push on. It is a :class:`decplm.sim.evaluation.Policy`,
so :func:`evaluate_decentralized` is the batched protocol with this policy in place of the batched network, and
the tests check both give the same metrics.

This runs on the host (one ``session.run`` per robot and world per step): it is the deployment check, not the
fast path.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from decplm.errors import CheckpointMismatchError, DecplmError
from decplm.kernels.observations import ACTOR_OBSERVATION_SIZE
from decplm.sim.plm_env import ACTION_SIZE


def _session(path: Path):
    import onnxruntime

    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = 1  # a robot's computer runs one small network; keeps runs reproducible
    options.inter_op_num_threads = 1
    try:
        return onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types with long messages
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DecplmError(f"cannot load {path} as an ONNX policy: {first}") from exc


class DecentralizedOnnxPolicy:
    """One onnxruntime session per robot; robot ``r`` is called with only its own observation row.

    Args:
        onnx_path: an actor exported by ``decplm export`` (input ``observation (batch, 66)``, output
            ``action (batch, 9)``).
        name: what results call it (default: the file's path).

    Raises:
        DecplmError: the file is not a loadable ONNX model.
        CheckpointMismatchError: its input or output width is not the PLM actor's.
    """

    def __init__(self, onnx_path: str | Path, name: str | None = None):
        self.path = Path(onnx_path)
        if not self.path.exists():
            raise DecplmError(f"ONNX policy {self.path} does not exist")
        self.name = name or str(self.path)
        probe = _session(self.path)
        inputs, outputs = probe.get_inputs(), probe.get_outputs()
        width_in, width_out = inputs[0].shape[-1], outputs[0].shape[-1]
        if width_in != ACTOR_OBSERVATION_SIZE or width_out != ACTION_SIZE:
            raise CheckpointMismatchError(
                f"{self.path}: ONNX policy maps {width_in} -> {width_out}, the PLM actor needs {ACTOR_OBSERVATION_SIZE} -> {ACTION_SIZE}"
            )
        self.input_name, self.output_name = inputs[0].name, outputs[0].name
        self.sessions: list = []
        self.calls = 0
        """Number of ``session.run`` calls made (one per robot per world per step)."""

    def bind(self, env) -> None:
        # One session per robot of the team: each robot's "computer" loads its own copy of the policy file.
        self.sessions = [_session(self.path) for _ in range(env.robot_count)]
        self._actions = np.zeros((env.world_count, env.robot_count, ACTION_SIZE), dtype=np.float32)

    def reset(self, env) -> None:
        return None

    def act(self, env) -> None:
        observations = env.observations["policy"].numpy()
        for world in range(env.world_count):
            for robot, session in enumerate(self.sessions):
                own_row = observations[world, robot][None]  # (1, 66): this robot's observation only
                self._actions[world, robot] = session.run([self.output_name], {self.input_name: own_row})[0][0]
                self.calls += 1
        env.actions.assign(self._actions)


def evaluate_decentralized(config, onnx_path: str | Path, **kwargs):
    """:func:`decplm.sim.evaluation.evaluate_plm` with every robot running its own ONNX session."""
    from decplm.sim.evaluation import evaluate_plm

    return evaluate_plm(config, DecentralizedOnnxPolicy(onnx_path), **kwargs)
