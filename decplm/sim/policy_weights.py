"""Frozen MLP policies on the device: weights out of a trainer state dict into preallocated Warp arrays.

:func:`mlp_weights_from_state_dict` reads the actor (``<prefix>mean_net.<k>.weight``/``bias``, the layout of
:func:`decplm.train.models.make_mlp`) and its observation normalizer (``mean``/``var`` buffers of
:class:`decplm.train.models.RunningMeanStd``) from a state dict; :class:`FrozenMLP` holds them as ``wp.array``
with scratch buffers for a fixed ``(world, robot)`` batch and runs :func:`decplm.kernels.mlp.evaluate_mlp`.

This module does not import torch: tensors are read through ``.detach().cpu().numpy()`` when they have it,
so a state dict of NumPy arrays works as well.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import warp as wp

from decplm.errors import CheckpointMismatchError
from decplm.kernels.mlp import ACTIVATIONS, evaluate_mlp

NO_CLIP = 1.0e30
"""Clip used when the policy has no normalizer (large enough never to bite)."""


def _numpy(value: Any) -> np.ndarray:
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    return np.asarray(value, dtype=np.float32)


@dataclass(frozen=True)
class MLPWeights:
    """A frozen MLP's parameters, host side (float32)."""

    weights: tuple[np.ndarray, ...]
    """Per layer ``(out, in)`` (torch ``nn.Linear`` layout)."""
    biases: tuple[np.ndarray, ...]
    """Per layer ``(out,)``."""
    input_mean: np.ndarray
    """``(in,)`` normalizer mean (zeros without a normalizer)."""
    input_inv_std: np.ndarray
    """``(in,)`` ``1 / sqrt(var + eps)`` of the normalizer (ones without one)."""
    input_clip: float = NO_CLIP
    """Normalized inputs are clipped to ``±input_clip``."""
    activation: str = "elu"
    """Hidden-layer activation, a key of :data:`decplm.kernels.mlp.ACTIVATIONS`."""

    @property
    def input_size(self) -> int:
        """Observation length."""
        return int(self.weights[0].shape[1])

    @property
    def output_size(self) -> int:
        """Action length."""
        return int(self.weights[-1].shape[0])

    @property
    def hidden_sizes(self) -> tuple[int, ...]:
        """Widths of the hidden layers."""
        return tuple(int(w.shape[0]) for w in self.weights[:-1])

    def evaluate_numpy(self, observations: np.ndarray) -> np.ndarray:
        """Reference forward pass in float64 (``(..., in) -> (..., out)``), for tests and debugging."""
        x = np.clip((observations - self.input_mean) * self.input_inv_std, -self.input_clip, self.input_clip)
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = x @ w.T.astype(np.float64) + b
            if k < len(self.weights) - 1:
                x = _activate_numpy(x, self.activation)
        return x


def _activate_numpy(x: np.ndarray, activation: str) -> np.ndarray:
    if activation == "elu":
        return np.where(x > 0.0, x, np.expm1(np.minimum(x, 0.0)))
    if activation == "relu":
        return np.maximum(x, 0.0)
    if activation == "tanh":
        return np.tanh(x)
    return x


def mlp_weights_from_state_dict(
    state_dict: Mapping[str, Any],
    actor_prefix: str = "actor.mean_net.",
    normalizer_prefix: str | None = "policy_normalizer.",
    activation: str = "elu",
    normalizer_epsilon: float = 1e-8,
    normalizer_clip: float = 10.0,
) -> MLPWeights:
    """Reads a trained actor and its observation normalizer out of a state dict.

    Args:
        state_dict: e.g. ``checkpoint["model"]`` (an ``ActorCritic`` state dict) or a ``DeployedActor``'s
            (then use ``normalizer_prefix="normalizer."``).
        actor_prefix: key prefix of the actor MLP's ``<index>.weight`` / ``<index>.bias`` entries.
        normalizer_prefix: key prefix of the normalizer's ``mean`` / ``var``; if those keys are absent (the
            trainer's normalizer was off), no normalization is applied.
        activation: hidden activation of the network (``ModelConfig.activation``).
        normalizer_epsilon: ``RunningMeanStd.epsilon``, added to the variance.
        normalizer_clip: ``RunningMeanStd.clip``.

    Raises:
        CheckpointMismatchError: no actor layers under ``actor_prefix``, or inconsistent shapes.
    """
    if activation not in ACTIVATIONS:
        raise CheckpointMismatchError(f"activation {activation!r} is not supported by the Warp MLP ({sorted(ACTIVATIONS)})")
    pattern = re.compile(re.escape(actor_prefix) + r"(\d+)\.weight$")
    indices = sorted(int(m.group(1)) for key in state_dict if (m := pattern.match(key)))
    if not indices:
        raise CheckpointMismatchError(f"no actor layers '{actor_prefix}<k>.weight' in the state dict")
    weights = tuple(_numpy(state_dict[f"{actor_prefix}{k}.weight"]) for k in indices)
    biases = tuple(_numpy(state_dict[f"{actor_prefix}{k}.bias"]) for k in indices)
    for previous, current in zip(weights[:-1], weights[1:]):
        if current.shape[1] != previous.shape[0]:
            raise CheckpointMismatchError(f"actor layer shapes do not chain: {previous.shape} then {current.shape}")
    size = weights[0].shape[1]
    mean = np.zeros(size, dtype=np.float32)
    inv_std = np.ones(size, dtype=np.float32)
    clip = NO_CLIP
    if normalizer_prefix is not None and f"{normalizer_prefix}mean" in state_dict:
        mean = _numpy(state_dict[f"{normalizer_prefix}mean"])
        var = _numpy(state_dict[f"{normalizer_prefix}var"]).astype(np.float64)
        inv_std = (1.0 / np.sqrt(var + normalizer_epsilon)).astype(np.float32)
        clip = float(normalizer_clip)
        if mean.shape != (size,):
            raise CheckpointMismatchError(f"normalizer size {mean.shape} does not match the actor input {size}")
    return MLPWeights(weights, biases, mean, inv_std, clip, activation)


class FrozenMLP:
    """A frozen MLP evaluated by Warp kernels over a fixed ``(world, robot)`` batch.

    Args:
        weights: parameters (:func:`mlp_weights_from_state_dict`).
        world_count: worlds of the batch.
        robot_count: robots per world.
        device: Warp device.

    Attributes:
        inputs: ``(world, robot, in)`` float, a buffer callers may write observations into.
        outputs: ``(world, robot, out)`` float, the actions of the last :meth:`evaluate` on :attr:`inputs`.
    """

    def __init__(self, weights: MLPWeights, world_count: int, robot_count: int, device: Any = None):
        self.device = wp.get_device(device)
        self.world_count = world_count
        self.robot_count = robot_count
        self.input_size = weights.input_size
        self.output_size = weights.output_size
        self.hidden_sizes = weights.hidden_sizes
        self.activation_code = ACTIVATIONS[weights.activation]
        # Transposed, (in, out): the layout the kernels read coalesced (decplm.kernels.mlp).
        self.weights_t = [wp.zeros(w.shape[::-1], dtype=float, device=self.device) for w in weights.weights]
        self.biases = [wp.zeros(b.shape, dtype=float, device=self.device) for b in weights.biases]
        self.input_mean = wp.zeros(self.input_size, dtype=float, device=self.device)
        self.input_inv_std = wp.zeros(self.input_size, dtype=float, device=self.device)
        self.input_clip = weights.input_clip
        self.hidden = [wp.zeros((world_count, robot_count, h), dtype=float, device=self.device) for h in self.hidden_sizes]
        self.inputs = wp.zeros((world_count, robot_count, self.input_size), dtype=float, device=self.device)
        self.outputs = wp.zeros((world_count, robot_count, self.output_size), dtype=float, device=self.device)
        self.load(weights)

    def load(self, weights: MLPWeights) -> None:
        """Copy new parameters of the same shapes in place (a captured graph that uses them stays valid).

        The clip is a kernel argument baked into a captured graph; a different clip needs a new capture.
        """
        if weights.hidden_sizes != self.hidden_sizes or weights.input_size != self.input_size or weights.output_size != self.output_size:
            raise CheckpointMismatchError("new MLP weights have other shapes than the loaded ones")
        for array, value in [*zip(self.weights_t, (w.T for w in weights.weights)), *zip(self.biases, weights.biases)]:
            array.assign(np.ascontiguousarray(value, dtype=np.float32))
        self.input_mean.assign(weights.input_mean.astype(np.float32))
        self.input_inv_std.assign(weights.input_inv_std.astype(np.float32))
        self.input_clip = weights.input_clip

    def evaluate(self, inputs: wp.array | None = None, outputs: wp.array | None = None) -> wp.array:
        """Run the network (no allocation, no host sync).

        Args:
            inputs: ``(world, robot, in)`` float observations; default :attr:`inputs`.
            outputs: ``(world, robot, out)`` float output; default :attr:`outputs`.

        Returns:
            The output array.
        """
        inputs = self.inputs if inputs is None else inputs
        outputs = self.outputs if outputs is None else outputs
        evaluate_mlp(
            inputs, self.input_mean, self.input_inv_std, self.input_clip, self.weights_t, self.biases,
            self.activation_code, self.hidden, outputs,
        )
        return outputs
