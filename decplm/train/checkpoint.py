"""Training checkpoints: written atomically, checked against the environment before they are used.

Reading a file (:func:`decplm.checkpoints.load_checkpoint`, re-exported here) lives below both the simulator and
the trainer, in :mod:`decplm.checkpoints`; this module holds what only the trainer does with one.

A checkpoint is one ``torch.save`` dict (loadable with ``weights_only=True``) holding:

* ``format_version``, ``git_commit``, ``software`` (the installed versions,
  :func:`decplm.provenance.software_versions`; absent in checkpoints from before it), ``iteration`` (completed
  updates), ``global_step`` (world steps);
* ``config`` (the :class:`decplm.train.runner.RunnerConfig` as a dict), ``observation_layout``
  (:meth:`decplm.train.env.ObservationLayout.to_dict`), ``action_size``, ``agent_count``;
* ``model`` (the :class:`decplm.train.models.ActorCritic` state, normalizer statistics included),
  ``algorithm`` (optimizer state and adapted learning rate), ``rng`` (torch, CUDA, NumPy and Python states),
  ``runner`` (pending observations, running episode counters) and ``env`` (the env's own state, or None), or, for
  an env with a state of its own, both None and ``pending_episodes`` (``file``, ``token``): the file beside the
  checkpoint that holds them (:meth:`decplm.train.runner.Runner.save`).
  :func:`shipping_copy` drops them: a policy to ship keeps everything learned but not the pending
  episodes (at 4,096 worlds they were 1.9 of a locomotion checkpoint's 2.9 MB); :func:`weights_copy` drops the
  optimizer and RNG states too (a policy to start runs from or evaluate, not to resume).
"""

from __future__ import annotations

import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from decplm.checkpoints import FORMAT_VERSION, load_checkpoint  # noqa: F401 (re-exported: the trainer's readers import them here)
from decplm.errors import CheckpointMismatchError
from decplm.provenance import git_commit  # noqa: F401 (re-exported: the runner and the CLI import it from here)
from decplm.train.env import ObservationLayout
from decplm.train.models import ActorCritic, ModelConfig


def rng_state() -> dict[str, Any]:
    """Every global random state a training run draws from (tensors only, so ``weights_only`` loading works)."""
    numpy_state = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "numpy": [numpy_state[0], torch.from_numpy(numpy_state[1].copy()), *numpy_state[2:]],
        "python": random.getstate(),
    }


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore :func:`rng_state`."""
    # Generator states are CPU byte tensors, wherever load_checkpoint's map_location put the rest.
    torch.set_rng_state(state["torch"].cpu())
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"]])
    name, keys, *rest = state["numpy"]
    np.random.set_state((name, keys.cpu().numpy(), *rest))
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))


def save_checkpoint(path: Path | str, checkpoint: dict[str, Any]) -> None:
    """Write ``checkpoint`` to ``path`` atomically: a temporary file in the same folder, then a rename.

    A run killed while saving leaves the previous file intact, never a truncated one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(temporary, "wb") as file:
        torch.save(checkpoint, file)
        file.flush()
        os.fsync(file.fileno())
    os.replace(temporary, path)


def shipping_copy(checkpoint: dict[str, Any]) -> dict[str, Any]:
    """``checkpoint`` without its pending episodes (``runner``, ``env`` and ``pending_episodes`` None): what a policy
    to ship needs.

    Weights, normalizers, optimizer, learning rate, iteration and RNG stay, so a run resumed or warm-started from
    the copy learns on as from the original; it starts fresh episodes, as a resume with another world count does.
    """
    return {**checkpoint, "runner": None, "env": None, "pending_episodes": None}


def weights_copy(checkpoint: dict[str, Any]) -> dict[str, Any]:
    """:func:`shipping_copy` without the optimizer state and the random generators' states as well (``algorithm``
    and ``rng`` None): about a third of a high-level checkpoint (the critics' Adam moments are most of it). It
    warm-starts a new run (``--init``) and can be evaluated or exported, but cannot be resumed
    (:meth:`decplm.train.runner.Runner.load` says so)."""
    return {**shipping_copy(checkpoint), "algorithm": None, "rng": None}


WEIGHTLESS_MODEL_FIELDS = ("init_noise_std", "actor_output_gain", "max_noise_std")
"""Model settings that shape no saved weight (how a new network starts, the ceiling on its noise): a checkpoint
loads into a run whatever they are, e.g. a phase-1 policy from before the ceiling into a run that has one."""
CRITIC_MODEL_FIELDS = ("critic_hidden_sizes", "critic_per_agent", "critic_kind", "pooled_encoder_sizes", "normalize_values")
"""Model settings of the critic alone: a warm start that takes only the actor (``actor_only``) loads whatever they are."""


def check_compatible(
    checkpoint: dict[str, Any],
    observation_layout: ObservationLayout,
    action_size: int,
    agent_count: int | None = None,
    model_config: ModelConfig | None = None,
    actor_only: bool = False,
) -> None:
    """Raise :class:`~decplm.errors.CheckpointMismatchError` naming what differs between a checkpoint and a run.

    Args:
        checkpoint: from :func:`load_checkpoint`.
        observation_layout: the environment's.
        action_size: the environment's.
        agent_count: the environment's, when the critics matter (training); None to skip (deployment).
        model_config: the run's network config, when it must match (resuming; fields in
            :data:`WEIGHTLESS_MODEL_FIELDS` may differ); None to skip.
        actor_only: only the actor is taken (a warm start onto another team or critic): the critic's fields
            (:data:`CRITIC_MODEL_FIELDS`) may differ too.
    """
    problems = ObservationLayout.from_dict(checkpoint["observation_layout"]).differences(observation_layout)
    if checkpoint["action_size"] != action_size:
        problems.append(f"action size: checkpoint has {checkpoint['action_size']}, environment has {action_size}")
    if agent_count is not None and checkpoint["agent_count"] != agent_count:
        problems.append(f"agent count: checkpoint has {checkpoint['agent_count']}, environment has {agent_count}")
    if model_config is not None:
        saved = model_config_from_dict(checkpoint["config"]["model"])
        for name in model_config.__dataclass_fields__:
            skipped = WEIGHTLESS_MODEL_FIELDS + (CRITIC_MODEL_FIELDS if actor_only else ())
            if name not in skipped and getattr(saved, name) != getattr(model_config, name):
                problems.append(
                    f"model.{name}: checkpoint has {getattr(saved, name)!r}, run has {getattr(model_config, name)!r}"
                )
    if problems:
        raise CheckpointMismatchError("checkpoint does not fit: " + "; ".join(problems))


def model_config_from_dict(data: dict[str, Any]) -> ModelConfig:
    """A :class:`ModelConfig` from its JSON form (lists become tuples)."""
    return ModelConfig(**{key: tuple(value) if isinstance(value, list) else value for key, value in data.items()})


def actor_critic_from_checkpoint(checkpoint: dict[str, Any], device: torch.device | str = "cpu") -> ActorCritic:
    """Rebuild the trained networks (with normalizer statistics) from a checkpoint, for export or evaluation."""
    layout = ObservationLayout.from_dict(checkpoint["observation_layout"])
    actor_critic = ActorCritic(
        layout.size("policy"),
        layout.size("critic"),
        checkpoint["action_size"],
        checkpoint["agent_count"],
        model_config_from_dict(checkpoint["config"]["model"]),
        critic_terms=layout.groups["critic"],
    )
    actor_critic.load_state_dict(checkpoint["model"])
    return actor_critic.to(device)
