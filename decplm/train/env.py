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
:class:`SupportsStateDict`) gets its state stored beside training checkpoints, so that a resumed run continues
exactly where the interrupted one stopped; without them, a resumed run starts from ``reset()``. One that also has
``observe() -> obs`` (the observations of its current state, as the last ``reset`` or ``step`` returned them) gets
them from there after a restore instead of from the file.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import torch

from decplm.errors import DecplmError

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


GROUP_EPISODES = "episodes"
"""The episode statistic ``"<group>/episodes"`` (1 in the group's rows) that makes the trainer average every
``"<group>/<stat>"`` over the group's own ended episodes (:class:`ConcatVecEnv` with names)."""


def simulated_world_count(env: VecEnv) -> int:
    """The worlds an env simulates per step: its ``simulated_world_count`` where it has one (an env whose rows are
    not worlds, :class:`FlattenAgentsEnv`), else its ``world_count``. The runner's ``global_step`` and
    ``perf/steps_per_second`` count these."""
    return int(getattr(env, "simulated_world_count", env.world_count))


@runtime_checkable
class SupportsStateDict(Protocol):
    """An environment whose full state can be saved in and restored from a checkpoint."""

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue stepping exactly as before (tensors are fine)."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned; raise :class:`~decplm.errors.DecplmError` naming what differs for
        a state saved from another environment (world count, team, payload)."""
        ...


class ConcatVecEnv:
    """Several :class:`VecEnv` stepped as one, their worlds side by side (the first's worlds first).

    The parts must agree on what the trainer sees: agents per world, action size, observation layout, reward terms
    and their weights. Each step splits the actions by world, steps every part and concatenates what they return
    along the world axis (copies: the parts' own tensors are views that the next step overwrites anyway). What makes
    the parts differ (a payload, a scene) is theirs: e.g. a team trained on a box and a log at once
    (:attr:`decplm.train.plm.PLMTrainingConfig.training_payload`).

    Args:
        parts: the environments, at least one, on one device.
        names: one name per part, or None. Named parts' episode statistics are also reported per name, as
            ``"<name>/<stat>"`` with ``"<name>/episodes"`` marking its rows (see :data:`GROUP_EPISODES`): the trainer
            averages each over that name's ended episodes only, where the pooled mean weighs the parts by their rows.
            Parts may share a name (one payload's worlds stepped as several environments): their rows are one group.

    Raises:
        ValueError: the parts disagree on agents, action size, observation layout or device, or the names are not
            one a part.
    """

    def __init__(self, parts: list[VecEnv], names: list[str] | None = None):
        if not parts:
            raise ValueError("ConcatVecEnv needs at least one environment")
        if names is not None and len(names) != len(parts):
            raise ValueError(f"{len(parts)} environments need as many names, got {list(names)}")
        self.names = None if names is None else tuple(names)
        self._part_masks: list[torch.Tensor] | None = None
        first = parts[0]
        for index, part in enumerate(parts[1:], start=1):
            mismatch = [name for name in ("agent_count", "action_size", "device") if getattr(part, name) != getattr(first, name)]
            if part.observation_layout != first.observation_layout:
                mismatch.append("observation_layout")
            if mismatch:
                raise ValueError(f"environment {index} differs from environment 0 in {', '.join(mismatch)}: "
                                 "the parts of a ConcatVecEnv must look alike to the trainer")
        self.parts = list(parts)
        self.world_counts = tuple(part.world_count for part in parts)
        self.world_count = sum(self.world_counts)
        self.simulated_world_count = sum(simulated_world_count(part) for part in parts)
        """Worlds simulated per step (a part that lays robots out as rows counts its worlds, not its rows)."""
        self.agent_count = first.agent_count
        self.action_size = first.action_size
        self.device = first.device
        self.observation_layout = first.observation_layout

    @staticmethod
    def _cat_groups(groups: list[Observations]) -> Observations:
        return {name: torch.cat([group[name] for group in groups]) for name in groups[0]}

    def reset(self) -> Observations:
        return self._cat_groups([part.reset() for part in self.parts])

    def step(self, actions: torch.Tensor):
        results = self._step_parts(torch.split(actions, self.world_counts))
        observations = self._cat_groups([result[0] for result in results])
        reward, terminated, truncated = (torch.cat([result[k] for result in results]) for k in (1, 2, 3))
        return observations, reward, terminated, truncated, self._cat_extras([result[4] for result in results])

    def _step_parts(self, chunks: tuple[torch.Tensor, ...]) -> list[tuple]:
        """Each part's ``step`` result for its share of the actions, one part after the other (a subclass may
        overlap them)."""
        return [part.step(chunk) for part, chunk in zip(self.parts, chunks)]

    def _cat_extras(self, extras: list[dict[str, Any]]) -> dict[str, Any]:
        """The parts' extras side by side: per-world tensors concatenated, per-run facts (term names, term
        weights) taken from the first part, which must share them."""
        out: dict[str, Any] = {}
        for key, value in extras[0].items():
            values = [extra.get(key) for extra in extras]
            if any(other is None for other in values):
                continue  # only what every part reports
            if key in ("reward_term_names", "reward_term_weights"):
                out[key] = value
            elif isinstance(value, torch.Tensor):
                out[key] = torch.cat(values)
            elif isinstance(value, dict):
                out[key] = {name: torch.cat([v[name] for v in values]) for name in value if all(name in v for v in values)}
        if self.names is not None and "episode_stats" in out:
            out["episode_stats"].update(self._part_episode_stats(out["episode_stats"]))
        names = [extra.get("reward_term_names") for extra in extras]
        if any(tuple(other or ()) != tuple(names[0] or ()) for other in names):
            raise ValueError(f"the parts of a ConcatVecEnv report different reward terms: {names}")
        return out

    def _part_episode_stats(self, pooled: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Each name's episode statistics over the whole batch (zero outside its parts' rows) and its row marker."""
        names = tuple(dict.fromkeys(self.names))
        if self._part_masks is None:
            self._part_masks = [
                torch.cat([torch.full((count,), float(part_name == name), device=self.device)
                           for part_name, count in zip(self.names, self.world_counts)])
                for name in names
            ]
        values = {stat: value.float() for stat, value in pooled.items()}
        stats: dict[str, torch.Tensor] = {}
        for name, mask in zip(names, self._part_masks):
            stats.update({f"{name}/{stat}": value * mask for stat, value in values.items()})
            stats[f"{name}/{GROUP_EPISODES}"] = mask
        return stats

    def state_dict(self) -> dict[str, Any]:
        states = [part.state_dict() if isinstance(part, SupportsStateDict) else {} for part in self.parts]
        return {"parts": states} if any(states) else {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        states = state.get("parts") if state else None
        if not states:
            return
        if len(states) != len(self.parts):
            raise DecplmError(f"a state of {len(states)} environments cannot be loaded into {len(self.parts)}")
        for index, (part, part_state) in enumerate(zip(self.parts, states)):
            if isinstance(part, SupportsStateDict):
                try:
                    part.load_state_dict(part_state)
                except DecplmError as error:
                    name = self.names[index] if self.names is not None else str(index)
                    raise DecplmError(f"part {name}: {error}") from error

    def observe(self) -> Observations:
        """The parts' observations of their current state, side by side (as :meth:`step` returns them)."""
        return self._cat_groups([part.observe() for part in self.parts])


class FlattenAgentsEnv:
    """A multi-agent :class:`VecEnv` seen one agent a row: ``(world, agent)`` becomes ``(world·agent, 1)``, with a
    critic observation padded to a fixed number of other agents, so teams of several sizes can train side by side
    (:class:`ConcatVecEnv`) under one team-size-agnostic critic
    (:class:`decplm.train.models.PooledCritic`, ``critic_kind="pooled"``).

    The inner critic observation of agent ``r`` must be ``[own (robot), others (agents - 1) × robot, rest]`` with
    the own inputs first (MAPPO's layout here: the policy group's terms under ``self/``, then ``other_k/``). Its padded
    form is ``[own, others padded to slots × robot, rest, present (slots)]``. Rewards, reward terms and the policy
    observation are per agent already; a world's done flags, episode statistics and ``episode_counted`` are repeated
    for each of its agents (an episode's statistics then weigh by team size). Curriculum hooks pass through.

    Args:
        env: the multi-agent environment.
        slots: other-agent slots of the padded critic observation (at least ``agent_count - 1``; the largest team
            size trained minus one).
    """

    def __init__(self, env: VecEnv, slots: int):
        from decplm.train.models import OTHERS_TERM, PRESENT_TERM

        agents = env.agent_count
        if slots < agents - 1 or slots < 1:
            raise ValueError(f"{slots} other-agent slots cannot hold the {agents - 1} other agents of this environment")
        policy_terms = env.observation_layout.groups[POLICY]
        critic_terms = env.observation_layout.groups[CRITIC]
        robot = sum(term.size for term in policy_terms)
        own = [term for term in critic_terms if term.name.startswith("self/")]
        if sum(term.size for term in own) != robot or list(critic_terms[: len(own)]) != own:
            raise ValueError("FlattenAgentsEnv needs a critic observation that starts with the agent's own policy inputs ('self/...')")
        other_count = sum(1 for term in critic_terms if term.name.startswith("other_"))
        rest_terms = tuple(critic_terms[len(own) + other_count :])
        self.env = env
        self.team_size = agents
        self.slots = slots
        self.robot_size = robot
        self.rest_size = sum(term.size for term in rest_terms)
        self.world_count = env.world_count * agents
        self.simulated_world_count = simulated_world_count(env)
        """Worlds simulated per step: the inner env's (``world_count`` counts robot rows)."""
        self.agent_count = 1
        self.action_size = env.action_size
        self.device = env.device
        self.observation_layout = ObservationLayout({
            **env.observation_layout.groups,
            CRITIC: (*own, ObservationTerm(OTHERS_TERM, slots * robot), *rest_terms, ObservationTerm(PRESENT_TERM, slots)),
        })
        size = self.observation_layout.size(CRITIC)
        self._critic = torch.zeros((self.world_count, 1, size), device=self.device)
        self._final_critic = torch.zeros_like(self._critic)
        for buffer in (self._critic, self._final_critic):
            buffer[..., size - slots : size - slots + agents - 1] = 1.0

    def __getattr__(self, name: str) -> Any:
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    def _rows(self, tensor: torch.Tensor) -> torch.Tensor:
        """``(world, agent, ...) -> (world·agent, 1, ...)``."""
        return tensor.reshape(self.world_count, 1, *tensor.shape[2:])

    def _per_world(self, tensor: torch.Tensor) -> torch.Tensor:
        """``(world, ...) -> (world·agent, ...)``: a world's value for each of its agents."""
        return tensor.repeat_interleave(self.team_size, dim=0)

    def _observations(self, observations: Observations, critic: torch.Tensor) -> Observations:
        inner = observations[CRITIC]
        r, n = self.robot_size, self.team_size
        flat = inner.reshape(self.world_count, inner.shape[-1])
        critic[:, 0, :r] = flat[:, :r]
        critic[:, 0, r : r * n] = flat[:, r : r * n]
        rest = r + self.slots * r
        critic[:, 0, rest : rest + self.rest_size] = flat[:, r * n : r * n + self.rest_size]
        return {**observations, POLICY: self._rows(observations[POLICY]), CRITIC: critic}

    def reset(self) -> Observations:
        return self._observations(self.env.reset(), self._critic)

    def step(self, actions: torch.Tensor):
        return self._flattened(self.env.step(self._team_actions(actions)))

    # An inner env whose step comes in three parts (decplm.sim.torch_bridge.TorchVecEnv) keeps them here.
    def begin_step(self, actions: torch.Tensor) -> None:
        self.env.begin_step(self._team_actions(actions))

    def simulate(self) -> None:
        self.env.simulate()

    def end_step(self):
        return self._flattened(self.env.end_step())

    def _team_actions(self, actions: torch.Tensor) -> torch.Tensor:
        """``(world·agent, 1, action) -> (world, agent, action)``."""
        return actions.reshape(-1, self.team_size, self.action_size)

    def _flattened(self, result: tuple):
        """The inner env's step result, one agent a row."""
        observations, reward, terminated, truncated, extras = result
        out = dict(extras)
        if "final_observation" in extras:
            out["final_observation"] = self._observations(extras["final_observation"], self._final_critic)
        terms = extras.get("reward_terms")
        if isinstance(terms, torch.Tensor):
            out["reward_terms"] = self._rows(terms)
        elif isinstance(terms, dict):
            out["reward_terms"] = {name: self._rows(term) for name, term in terms.items()}
        if "episode_stats" in extras:
            out["episode_stats"] = {name: self._per_world(value) for name, value in extras["episode_stats"].items()}
        if "episode_counted" in extras:
            out["episode_counted"] = self._per_world(extras["episode_counted"])
        return (self._observations(observations, self._critic), self._rows(reward), self._per_world(terminated),
                self._per_world(truncated), out)

    def state_dict(self) -> dict[str, Any]:
        return self.env.state_dict() if isinstance(self.env, SupportsStateDict) else {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if isinstance(self.env, SupportsStateDict):
            self.env.load_state_dict(state)

    def observe(self) -> Observations:
        """The inner env's observations of its current state, one agent a row (as :meth:`step` returns them)."""
        return self._observations(self.env.observe(), self._critic)
