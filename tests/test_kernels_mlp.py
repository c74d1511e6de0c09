"""Frozen-MLP kernels against a NumPy forward pass and against the trainer's torch actor, on random weights."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from decplm.kernels import mlp
from decplm.sim.policy_weights import FrozenMLP, MLPWeights, mlp_weights_from_state_dict


def numpy_mlp(x, mean, inv_std, clip, weights, biases, activation):
    x = np.clip((x - mean) * inv_std, -clip, clip)
    for k, (w, b) in enumerate(zip(weights, biases)):
        x = x @ w.T + b
        if k < len(weights) - 1:
            if activation == "elu":
                x = np.where(x > 0, x, np.expm1(np.minimum(x, 0)))
            elif activation == "relu":
                x = np.maximum(x, 0)
            elif activation == "tanh":
                x = np.tanh(x)
    return x


def random_weights(rng, sizes):
    weights = [rng.normal(scale=1.0 / np.sqrt(i), size=(o, i)) for i, o in zip(sizes[:-1], sizes[1:])]
    biases = [rng.normal(scale=0.3, size=o) for o in sizes[1:]]
    return weights, biases


@pytest.mark.parametrize("activation", ["elu", "relu", "tanh"])
@pytest.mark.parametrize("world_count,robot_count", [(1, 1), (3, 2), (257, 4)])
def test_evaluate_mlp_matches_numpy(device, activation, world_count, robot_count):
    rng = np.random.default_rng(world_count * 7 + robot_count)
    sizes = (54, 32, 16, 12)
    weights, biases = random_weights(rng, sizes)
    mean = rng.normal(size=sizes[0])
    inv_std = rng.uniform(0.2, 3.0, size=sizes[0])
    clip = 2.5  # small enough that some inputs are clipped
    x = rng.normal(scale=2.0, size=(world_count, robot_count, sizes[0]))
    f32 = lambda a: wp.array(np.asarray(a, dtype=np.float32), dtype=float, device=device)
    hidden = [wp.zeros((world_count, robot_count, h), dtype=float, device=device) for h in sizes[1:-1]]
    out = wp.zeros((world_count, robot_count, sizes[-1]), dtype=float, device=device)
    mlp.evaluate_mlp(
        f32(x), f32(mean), f32(inv_std), clip, [f32(w.T) for w in weights], [f32(b) for b in biases],
        mlp.ACTIVATIONS[activation], hidden, out,
    )
    expected = numpy_mlp(x, mean, inv_std, clip, weights, biases, activation)
    assert np.abs((x - mean) * inv_std).max() > clip  # the clip is exercised
    np.testing.assert_allclose(out.numpy(), expected, rtol=1e-4, atol=1e-4)


def test_evaluate_mlp_rejects_mismatched_lists(device):
    a = wp.zeros((1, 1, 2), dtype=float, device=device)
    with pytest.raises(ValueError):
        mlp.evaluate_mlp(a, a, a, 1.0, [a], [a, a], 1, [], a)


def test_frozen_mlp_matches_torch_actor(device):
    torch = pytest.importorskip("torch")
    from decplm.train.models import ActorCritic, ModelConfig

    torch.manual_seed(0)
    config = ModelConfig(normalize_observations=True)
    actor_critic = ActorCritic(54, 60, 12, 1, config)
    with torch.no_grad():
        for parameter in actor_critic.actor.parameters():
            parameter.add_(0.3 * torch.randn_like(parameter))
    actor_critic.update_normalizers(3.0 * torch.randn(500, 54) + 1.0, torch.randn(500, 60))
    weights = mlp_weights_from_state_dict(actor_critic.state_dict())
    assert weights.hidden_sizes == (128, 128, 128) and weights.input_size == 54 and weights.output_size == 12
    observations = 4.0 * torch.randn(5, 3, 54)  # some entries beyond the normalizer's ±10 clip
    frozen = FrozenMLP(weights, 5, 3, device)
    frozen.inputs.assign(observations.numpy())
    frozen.evaluate()
    with torch.no_grad():
        expected = actor_critic.actor(actor_critic.policy_normalizer(observations)).numpy()
    np.testing.assert_allclose(frozen.outputs.numpy(), expected, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(weights.evaluate_numpy(observations.numpy().astype(np.float64)), expected, rtol=1e-4, atol=1e-4)


def test_frozen_mlp_without_normalizer_and_in_place_reload(device):
    rng = np.random.default_rng(3)
    w1, b1 = random_weights(rng, (6, 8, 3))
    state = {f"actor.mean_net.{k}.{name}": value for k, (w, b) in zip((0, 2), zip(w1, b1)) for name, value in (("weight", w), ("bias", b))}
    weights = mlp_weights_from_state_dict(state)
    np.testing.assert_array_equal(weights.input_inv_std, np.ones(6, dtype=np.float32))
    frozen = FrozenMLP(weights, 2, 1, device)
    x = rng.normal(size=(2, 1, 6))
    frozen.inputs.assign(x.astype(np.float32))
    np.testing.assert_allclose(frozen.evaluate().numpy(), numpy_mlp(x, 0, 1, 1e30, w1, b1, "elu"), rtol=1e-4, atol=1e-5)
    w2, b2 = random_weights(rng, (6, 8, 3))
    frozen.load(MLPWeights(tuple(np.float32(w) for w in w2), tuple(np.float32(b) for b in b2), np.zeros(6, np.float32), np.ones(6, np.float32)))
    np.testing.assert_allclose(frozen.evaluate().numpy(), numpy_mlp(x, 0, 1, 1e30, w2, b2, "elu"), rtol=1e-4, atol=1e-5)
    with pytest.raises(Exception, match="other shapes"):
        frozen.load(mlp_weights_from_state_dict({"actor.mean_net.0.weight": np.zeros((3, 5)), "actor.mean_net.0.bias": np.zeros(3)}))
