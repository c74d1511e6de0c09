"""Inference of a frozen MLP over ``(world, robot, in) -> (world, robot, out)`` arrays.

The network is the trainer's deployed actor: observation normalizer, then ``Linear, act, ..., Linear``.
The normalizer (``(x - mean) / std``, clipped to ``±clip``) is folded into the first layer's kernel, so the
raw observation goes in and the action comes out. Hidden layers use one activation (ELU for the low-level
policy); the output layer is linear.

Each layer is one launch over ``(row group, out)``: a thread computes one output unit's dot products for
:data:`ROBOTS_PER_THREAD` robots at once, so each weight it loads serves that many rows. The kernels take each
weight matrix transposed, ``(in, out)``: the threads of a warp are neighbouring output units of one row group,
so at every step of the dot product they read neighbouring weights (one coalesced load on CUDA instead of 32
loads ``in`` floats apart with torch's ``(out, in)``) and shared inputs.
Weights live in preallocated ``wp.array`` (filled by :mod:`decplm.sim.policy_weights`), hidden activations in
preallocated scratch arrays, so :func:`evaluate_mlp` allocates nothing and can be captured in a CUDA graph
(the high-level environment runs the frozen low-level policy inside its own step this way).
"""

from __future__ import annotations

from collections.abc import Sequence

import warp as wp

# Nothing differentiates through these kernels: no adjoint code to generate and compile (a cold start compiles
# every module of the step).
wp.set_module_options({"enable_backward": False})

ACTIVATION_NONE = wp.constant(0)
"""Identity (the output layer)."""
ACTIVATION_ELU = wp.constant(1)
"""``x`` for ``x > 0`` else ``exp(x) - 1`` (torch's ``nn.ELU`` with alpha 1)."""
ACTIVATION_RELU = wp.constant(2)
"""``max(x, 0)``."""
ACTIVATION_TANH = wp.constant(3)
"""``tanh(x)``."""

ACTIVATIONS = {"none": 0, "elu": 1, "relu": 2, "tanh": 3}
"""Activation name (as in :class:`decplm.train.models.ModelConfig`) -> the code the kernels take."""


# ----------------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------------


@wp.func
def activate(x: float, activation: int) -> float:
    """``x`` through the activation named by its code (see :data:`ACTIVATIONS`)."""
    if activation == ACTIVATION_ELU:
        return wp.where(x > 0.0, x, wp.exp(x) - 1.0)
    if activation == ACTIVATION_RELU:
        return wp.max(x, 0.0)
    if activation == ACTIVATION_TANH:
        return wp.tanh(x)
    return x


# ----------------------------------------------------------------------------------------------------
# kernels
# ----------------------------------------------------------------------------------------------------

ROBOTS_PER_THREAD = 8
"""Rows (robots) one thread computes an output unit for: each weight it loads serves that many dot products.
With one robot a thread, every weight is loaded once per robot (16,384 × 128 × 128 loads for a hidden layer at
8,192 worlds × 2 robots), and the low-level network is bound by those loads rather than by its arithmetic."""


@wp.kernel
def evaluate_dense_layer_kernel(
    inputs: wp.array3d(dtype=float),
    normalize: int,
    input_mean: wp.array(dtype=float),
    input_inv_std: wp.array(dtype=float),
    input_clip: float,
    weight_t: wp.array2d(dtype=float),
    bias: wp.array(dtype=float),
    activation: int,
    outputs: wp.array3d(dtype=float),
):
    group, unit = wp.tid()
    robot_count = inputs.shape[1]
    row_count = inputs.shape[0] * robot_count
    # The (world, robot) of each of this thread's rows; rows past the end repeat the last one and are not written.
    worlds = wp.vector(dtype=int, length=ROBOTS_PER_THREAD)
    robots = wp.vector(dtype=int, length=ROBOTS_PER_THREAD)
    totals = wp.vector(dtype=float, length=ROBOTS_PER_THREAD)
    b = bias[unit]
    for j in range(ROBOTS_PER_THREAD):
        row = wp.min(group * ROBOTS_PER_THREAD + j, row_count - 1)
        worlds[j] = row // robot_count
        robots[j] = row - worlds[j] * robot_count
        totals[j] = b
    for i in range(weight_t.shape[0]):
        w = weight_t[i, unit]
        if normalize != 0:
            mean = input_mean[i]
            inv_std = input_inv_std[i]
            for j in range(ROBOTS_PER_THREAD):
                x = wp.clamp((inputs[worlds[j], robots[j], i] - mean) * inv_std, -input_clip, input_clip)
                totals[j] += w * x
        else:
            for j in range(ROBOTS_PER_THREAD):
                totals[j] += w * inputs[worlds[j], robots[j], i]
    for j in range(ROBOTS_PER_THREAD):
        if group * ROBOTS_PER_THREAD + j < row_count:
            outputs[worlds[j], robots[j], unit] = activate(totals[j], activation)


# ----------------------------------------------------------------------------------------------------
# launchers
# ----------------------------------------------------------------------------------------------------


def evaluate_dense_layer(
    inputs: wp.array,
    weight_t: wp.array,
    bias: wp.array,
    activation: int,
    outputs: wp.array,
    normalizer: tuple[wp.array, wp.array, float] | None = None,
) -> None:
    """``outputs = act(W · x + b)`` per (world, robot), with ``x = clip((in − mean) · inv_std, ±clip)`` when
    ``normalizer`` is given, else ``x = in``.

    Args:
        inputs: ``(world, robot, in)`` float.
        weight_t: ``(in, out)`` float, the transpose of torch's ``nn.Linear.weight``.
        bias: ``(out,)`` float.
        activation: a value of :data:`ACTIVATIONS`.
        outputs: ``(world, robot, out)`` float output.
        normalizer: ``(mean (in,), inv_std (in,), clip)``: ``1 / sqrt(var + eps)`` of the observation normalizer
            and the clip of its output.
    """
    rows = outputs.shape[0] * outputs.shape[1]
    # Without a normalizer the kernel never reads mean and inv_std (normalize = 0); any float array fills the slots.
    mean, inv_std, clip = normalizer if normalizer is not None else (bias, bias, 0.0)
    wp.launch(
        evaluate_dense_layer_kernel,
        dim=((rows + ROBOTS_PER_THREAD - 1) // ROBOTS_PER_THREAD, outputs.shape[2]),
        inputs=[inputs, int(normalizer is not None), mean, inv_std, float(clip), weight_t, bias, int(activation)],
        outputs=[outputs],
        device=outputs.device,
    )


def evaluate_mlp(
    inputs: wp.array,
    input_mean: wp.array,
    input_inv_std: wp.array,
    input_clip: float,
    weights_t: Sequence[wp.array],
    biases: Sequence[wp.array],
    hidden_activation: int,
    hidden: Sequence[wp.array],
    outputs: wp.array,
) -> None:
    """The whole network: normalize, hidden layers with ``hidden_activation``, linear output layer.

    Args:
        inputs: ``(world, robot, in)`` float raw observations.
        input_mean: ``(in,)`` float normalizer mean (zeros for none).
        input_inv_std: ``(in,)`` float normalizer ``1 / std`` (ones for none).
        input_clip: clip of the normalized inputs (a large number for none).
        weights_t: per layer ``(in_k, out_k)`` float, torch's weights transposed.
        biases: per layer ``(out_k,)`` float.
        hidden_activation: a value of :data:`ACTIVATIONS`, applied after every layer but the last.
        hidden: per hidden layer a ``(world, robot, out_k)`` float scratch array (``len(weights_t) - 1`` of them).
        outputs: ``(world, robot, out)`` float output.
    """
    if len(weights_t) != len(biases) or len(hidden) != len(weights_t) - 1:
        raise ValueError("evaluate_mlp needs one bias per weight and one scratch array per hidden layer")
    layer_inputs = [inputs, *hidden]
    layer_outputs = [*hidden, outputs]
    for k, (weight_t, bias) in enumerate(zip(weights_t, biases)):
        activation = hidden_activation if k < len(weights_t) - 1 else 0
        normalizer = (input_mean, input_inv_std, input_clip) if k == 0 else None
        evaluate_dense_layer(layer_inputs[k], weight_t, bias, activation, layer_outputs[k], normalizer)
