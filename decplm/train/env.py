"""The one interface between the trainer and an environment.

The trainer sees torch tensors only. An environment (the Newton scene behind the zero-copy bridge, or the
pure-torch toy task of :mod:`decplm.train.toy`) implements :class:`VecEnv`:

* ``reset() -> obs`` and ``step(actions) -> (obs, reward, terminated, truncated, extras)``;
* ``obs`` is a dict of observation groups, ``"policy"`` (what the actor sees, also on the robot) and
  ``"critic"`` (what the critic sees during training; may hold other robots' and privileged inputs);
* multi-agent axes are always ``(world, agent, ...)``, also for a single-robot task (``agent_count == 1``);
* episodes belong to a world: every agent of a world starts and ends its episode together, so
  ``terminated`` and ``truncated`` are ``(world,)``;
* the environment resets ended worlds itself inside ``step`` and returns the first observation of the new
  episode; time-outs (``truncated``) are kept apart from terminations so the trainer can bootstrap them.

``extras`` (a dict) may carry:

* ``"reward_terms"``: either a dict ``name -> (world, agent)`` tensor, or a ``(world, agent, term)`` tensor
  with its names in ``extras["reward_term_names"]``; logged as ``reward/<name>`` (mean per agent step). Terms
  are the contributions to the reward (they sum to it), or, with ``extras["reward_term_weights"]`` (a
  ``(term,)`` tensor), raw terms that the trainer multiplies by those weights before logging;
* ``"final_observation"``: a dict group -> ``(world, agent, size)`` holding, for worlds that ended this step,
  the last observation before the reset (other rows are ignored). With it the trainer bootstraps a time-out
  with the critic's value of the state actually reached; without it, with the value of the state the step
  started from (rsl_rl's approximation);
* ``"episode_stats"``: a dict ``name -> (world,)`` tensor, meaningful where the world's episode ended this
  step (e.g. a success flag); logged as ``episode/<name>``, averaged over ended episodes;
* ``"episode_counted"``: a ``(world,)`` bool tensor, meaningful where an episode ended: False for one the env cut
  short on purpose (e.g. to stagger the episodes after a reset), which then stays out of the episode return,
  length and ``episode/*`` means (it is still bootstrapped as a time-out).

Episode return and length are counted by the trainer from ``reward`` and the done flags.

An environment that also has ``state_dict() -> dict`` and ``load_state_dict(dict)`` (see
:class:`SupportsStateDict`) gets its state stored in training checkpoints, so that a resumed run continues
exactly where the interrupted one stopped; without them, a resumed run starts from ``reset()``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import torch

POLICY = "policy"
"""Name of the actor's observation group."""

CRITIC = "critic"
"""Name of the critic's observation group."""

Observations = dict[str, torch.Tensor]
"""Observation group name -> ``(world, agent, size)`` float tensor."""


@dataclass(frozen=True)
class ObservationTerm:
    """One named slice of an observation group.

    Attributes:
        name: what the numbers are, e.g. ``"base_lin_vel"``.
        size: how many numbers the term takes in the concatenated group vector.
    """

    name: str
    size: int


@dataclass(frozen=True)
class ObservationLayout:
    """Which terms, in which order and size, make up each observation group.

    Checkpoints record it so a policy is never run on observations it was not trained on.

    Attributes:
        groups: group name -> its terms in concatenation order.
    """

    groups: dict[str, tuple[ObservationTerm, ...]]

    def size(self, group: str) -> int:
        """Length of the concatenated vector of ``group``."""
        return sum(term.size for term in self.groups[group])

    def to_dict(self) -> dict[str, list[list[Any]]]:
        """A JSON-friendly form: group -> ``[[name, size], ...]``."""
        return {group: [[term.name, term.size] for term in terms] for group, terms in self.groups.items()}

    @classmethod
    def from_dict(cls, data: dict[str, list[list[Any]]]) -> ObservationLayout:
        """Inverse of :meth:`to_dict`."""
        return cls({group: tuple(ObservationTerm(str(n), int(s)) for n, s in terms) for group, terms in data.items()})

    def differences(self, other: ObservationLayout, listed: int = 3) -> list[str]:
        """Human-readable differences between ``self`` (e.g. a checkpoint's) and ``other`` (e.g. the env's).

        Args:
            other: the layout to compare with.
            listed: how many differing terms of a group to name one by one; a group with more (a checkpoint of
                another task altogether) is summed up by its term count and size, then its first ``listed``.

        Returns:
            One line per difference; empty when the layouts are equal.
        """
        describe = lambda t: "nothing" if t is None else f"'{t.name}' ({t.size})"
        lines = []
        for group in sorted(set(self.groups) | set(other.groups)):
            if group not in other.groups:
                lines.append(f"group '{group}' is in the checkpoint but not in the environment")
                continue
            if group not in self.groups:
                lines.append(f"group '{group}' is in the environment but not in the checkpoint")
                continue
            mine, theirs = self.groups[group], other.groups[group]
            terms = []
            for index in range(max(len(mine), len(theirs))):
                a = mine[index] if index < len(mine) else None
                b = theirs[index] if index < len(theirs) else None
                if a != b:
                    terms.append(f"group '{group}' term {index}: checkpoint has {describe(a)}, environment has {describe(b)}")
            if len(terms) > listed:
                size = lambda layout: sum(term.size for term in layout)
                lines.append(
                    f"group '{group}': checkpoint has {len(mine)} terms ({size(mine)} numbers), environment has "
                    f"{len(theirs)} ({size(theirs)}), {len(terms)} differ (the first {listed} follow)"
                )
                terms = [*terms[:listed], f"... {len(terms) - listed} more in group '{group}'"]
            lines += terms
        return lines


@runtime_checkable
class VecEnv(Protocol):
    """A batch of ``world_count`` worlds with ``agent_count`` agents each, stepped together.

    Attributes:
        world_count: number of independent worlds simulated in parallel.
        agent_count: agents (robots) per world; 1 for a single-robot task.
        action_size: numbers per agent action.
        device: where every tensor in and out lives.
        observation_layout: the terms of the ``"policy"`` and ``"critic"`` groups.
    """

    world_count: int
    agent_count: int
    action_size: int
    device: torch.device
    observation_layout: ObservationLayout

    def reset(self) -> Observations:
        """Start a new episode in every world.

        Returns:
            Observations, group -> ``(world, agent, size)``.
        """
        ...

    def step(
        self, actions: torch.Tensor
    ) -> tuple[Observations, torch.Tensor, torch.Tensor, torch.Tensor, dict[str, Any]]:
        """Advance every world by one policy step, resetting worlds whose episode ended.

        Args:
            actions: ``(world, agent, action_size)``.

        Returns:
            ``(obs, reward, terminated, truncated, extras)``: observations after the step (after the reset for
            ended worlds); reward ``(world, agent)``; terminated ``(world,)`` bool (a terminal state, no
            future reward); truncated ``(world,)`` bool (cut by a time limit, the future would have gone on);
            extras as described in the module docstring.
        """
        ...


@runtime_checkable
class SupportsStateDict(Protocol):
    """An environment whose full state can be saved in and restored from a checkpoint."""

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue stepping exactly as before (tensors are fine)."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned."""
        ...
