"""ONNX export of the actor with its observation normalizer matches torch."""

from __future__ import annotations

import numpy as np
import onnx
import torch

from decplm.train.export import DeployedActor, export_actor_onnx, run_onnx
from decplm.train.models import ActorCritic, ModelConfig


def test_onnx_actor_matches_torch(tmp_path):
    torch.manual_seed(0)
    model = ActorCritic(6, 9, 3, 2, ModelConfig(actor_hidden_sizes=(32, 16), normalize_observations=True))
    # Non-trivial statistics, so that a missing normalizer in the graph would show.
    model.update_normalizers(torch.randn(500, 6) * 3.0 + 2.0, torch.randn(500, 9))
    path = export_actor_onnx(model, tmp_path / "actor.onnx")
    onnx.checker.check_model(onnx.load(str(path)))

    observations = torch.randn(17, 6) * 3.0 + 2.0  # a batch size other than the export's
    expected = model.actor(model.policy_normalizer(observations)).detach().numpy()
    actual = run_onnx(path, observations.numpy())
    assert actual.shape == (17, 3)
    np.testing.assert_allclose(actual, expected, atol=1e-5, rtol=1e-5)
    without_normalizer = model.actor(observations).detach().numpy()
    assert np.abs(actual - without_normalizer).max() > 1e-2


def test_deployed_actor_is_a_copy():
    model = ActorCritic(2, 2, 1, 1, ModelConfig(actor_hidden_sizes=(4,), critic_hidden_sizes=(4,)))
    deployed = DeployedActor(model)
    with torch.no_grad():
        model.actor.mean_net[0].weight.add_(1.0)
    assert not torch.equal(deployed.actor.mean_net[0].weight, model.actor.mean_net[0].weight)
