"""Export a trained actor (with its observation normalizer) to ONNX for deployment, and check it.

The exported graph maps raw ``"policy"`` observations ``(batch, policy_size)`` (one row per robot) to the
deterministic action ``(batch, action_size)``: ``actor(normalize(obs))``. The exploration noise is not part
of it.
"""

from __future__ import annotations

import copy
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from decplm.train.models import ActorCritic


class DeployedActor(nn.Module):
    """Observation normalizer then actor mean, as one module (what runs on the robot).

    Args:
        actor_critic: the trained networks (copied, so the export never touches training state).
    """

    def __init__(self, actor_critic: ActorCritic):
        super().__init__()
        self.normalizer = copy.deepcopy(actor_critic.policy_normalizer).cpu()
        self.actor = copy.deepcopy(actor_critic.actor).cpu()

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """``(batch, policy_size)`` raw observation -> ``(batch, action_size)`` action."""
        return self.actor(self.normalizer(observation))


def export_actor_onnx(
    actor_critic: ActorCritic, path: Path | str, check: bool = True, tolerance: float = 1e-5
) -> Path:
    """Write the deployed actor to ``path`` as ONNX (dynamic batch axis), optionally checked.

    Args:
        actor_critic: trained networks.
        path: output ``.onnx`` file.
        check: run the file with onnxruntime on random observations and compare with torch.
        tolerance: largest accepted absolute difference of the check.

    Returns:
        ``path``.

    Raises:
        AssertionError: if the check finds a difference larger than ``tolerance``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    module = DeployedActor(actor_critic).eval()
    observation_size = module.actor.mean_net[0].in_features
    example = torch.zeros(1, observation_size)
    with warnings.catch_warnings():
        # The TorchScript-based exporter is deprecated in favour of the dynamo one, which needs onnxscript.
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            module,
            (example,),
            str(path),
            dynamo=False,
            input_names=["observation"],
            output_names=["action"],
            dynamic_axes={"observation": {0: "batch"}, "action": {0: "batch"}},
            opset_version=17,
        )
    if check:
        observations = torch.randn(64, observation_size, generator=torch.Generator().manual_seed(0))
        difference = np.abs(run_onnx(path, observations.numpy()) - module(observations).detach().numpy()).max()
        assert difference <= tolerance, f"ONNX and torch actions differ by {difference:.3g} (> {tolerance:g})"
    return path


def run_onnx(path: Path | str, observations: np.ndarray) -> np.ndarray:
    """Actions from an exported actor with onnxruntime on the CPU.

    Args:
        path: the ``.onnx`` file.
        observations: ``(batch, policy_size)`` float32.

    Returns:
        ``(batch, action_size)`` float32.
    """
    import onnxruntime

    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return session.run(["action"], {"observation": observations.astype(np.float32)})[0]


def export_policy(checkpoint: dict, source: str, onnx_path: Path | str) -> dict:
    """Export a checkpoint's actor (with normalizer) to ONNX, check it against torch, and write the JSON sidecar
    beside it (``onnx_path`` with ``.json``); returns the sidecar.

    The checkpoint is a high-level (pinch-lift-move) one or a low-level locomotion one (``kind`` in the sidecar);
    a high-level sidecar also keeps the arm references the policy was trained with
    (``PLMEnvConfig.ARM_REFERENCE_FIELDS``: part of what its actions mean), which evaluation reads back.

    Raises:
        CheckpointMismatchError: the checkpoint's actor is neither.
    """
    import json

    from decplm.errors import CheckpointMismatchError
    from decplm.provenance import git_commit, software_versions
    from decplm.sim.evaluation import check_actor_layout
    from decplm.sim.low_level import is_locomotion_checkpoint
    from decplm.train.checkpoint import actor_critic_from_checkpoint

    onnx_path = Path(onnx_path)
    kind = "high_level"
    try:
        check_actor_layout(checkpoint, source)
    except CheckpointMismatchError as plm_error:
        if not is_locomotion_checkpoint(checkpoint):
            raise CheckpointMismatchError(f"{plm_error}; nor is it a low-level locomotion policy") from None
        kind = "low_level"
    actor_critic = actor_critic_from_checkpoint(checkpoint)
    export_actor_onnx(actor_critic, onnx_path, check=True)
    deployed = DeployedActor(actor_critic).eval()
    size = deployed.actor.mean_net[0].in_features
    observations = torch.randn(256, size, generator=torch.Generator().manual_seed(1)) * 2.0
    difference = float(np.abs(run_onnx(onnx_path, observations.numpy()) - deployed(observations).detach().numpy()).max())
    sidecar = {
        "kind": kind, "input": "observation", "output": "action", "observation_size": size,
        "action_size": checkpoint["action_size"], "observation_layout": checkpoint["observation_layout"]["policy"],
        "source": source, "source_commit": checkpoint.get("git_commit", "unknown"), "export_commit": git_commit(),
        "export_software": software_versions(), "onnx_vs_torch_max_abs_difference": difference,
    }
    if kind == "high_level":
        from decplm.sim.plm_env import arm_reference_settings
        from decplm.sim.policy_sources import contact_frame_settings

        sidecar.update(arm_reference_settings((checkpoint.get("plm") or {}).get("env") or {}))
        sidecar.update(contact_frame_settings(checkpoint.get("plm") or {}))
    onnx_path.with_suffix(".json").write_text(json.dumps(sidecar, indent=2) + "\n")
    return sidecar


def export_policies(policy: str | Path, onnx_path: Path | str, low_level: str | Path | None = None) -> tuple[dict, list[tuple[Path, dict]]]:
    """``decplm export``: the checkpoint ``policy`` names as ONNX at ``onnx_path`` (:func:`export_policy`), and a
    low level beside it as ``<stem>.low_level.onnx``: the checkpoint ``low_level`` names, else the one ``policy``
    bundles (if any).

    Returns:
        ``(checkpoint, exported)``: the policy's checkpoint, read, and ``(onnx path, sidecar)`` per exported file.

    Raises:
        DecplmError: a checkpoint is missing (see :func:`decplm.sim.policy_sources.load_policy_checkpoint`).
        CheckpointMismatchError: a checkpoint is no policy :func:`export_policy` exports.
    """
    from decplm.sim.policy_sources import load_policy_checkpoint

    onnx_path = Path(onnx_path)
    checkpoint = load_policy_checkpoint(Path(policy))
    exported = [(onnx_path, export_policy(checkpoint, str(policy), onnx_path))]
    source = None
    if low_level:
        source = (load_policy_checkpoint(Path(low_level)), str(low_level))
    elif isinstance(checkpoint.get("low_level"), dict) and "model" in checkpoint["low_level"]:
        source = (checkpoint["low_level"], f"{policy} (bundled low-level policy)")
    if source is not None:
        path = onnx_path.with_name(onnx_path.stem + ".low_level.onnx")
        exported.append((path, export_policy(source[0], source[1], path)))
    return checkpoint, exported


def write_shipping_checkpoint(checkpoint: dict, path: Path | str, *, weights_only: bool = False) -> str:
    """Write the copy of ``checkpoint`` to ship at ``path``: all it learned, without the pending episodes of every
    world (:func:`decplm.train.checkpoint.shipping_copy`; with ``weights_only``, without the optimizer and RNG
    states too: :func:`~decplm.train.checkpoint.weights_copy`). Returns what the copy keeps, in words."""
    from decplm.train.checkpoint import save_checkpoint, shipping_copy, weights_copy

    copy_of, what = (weights_copy, "its weights only, no optimizer state") if weights_only else (shipping_copy, "resumable")
    save_checkpoint(path, copy_of(checkpoint))
    return what
