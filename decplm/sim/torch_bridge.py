"""The zero-copy bridge: the one module that knows both the Warp/Newton environments and torch.

A Warp environment (:class:`WarpEnv`) keeps every buffer as a preallocated ``wp.array`` and steps with no
host synchronisation. :class:`TorchVecEnv` wraps it in the trainer's :class:`decplm.train.env.VecEnv` contract:
the torch tensors it returns are views (``wp.to_torch``) of the environment's own arrays, made once; actions are
written in place into the environment's action buffer. Nothing is copied through the host.

Because the tensors are views, their contents change at the next ``step``; the trainer copies what it keeps
(its rollout storage does).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import replace
from typing import Any, Protocol

import numpy as np
import torch
import warp as wp

from decplm.errors import DecplmError
from decplm.train.env import CRITIC, POLICY, ConcatVecEnv, ObservationLayout, ObservationTerm
from decplm.train.plm import pool_success_metrics


class WarpEnv(Protocol):
    """What a Warp-side environment exposes (all arrays preallocated, shapes fixed).

    Attributes:
        world_count: worlds simulated in parallel.
        agent_count: robots per world.
        action_size: numbers per robot action.
        device: the Warp device.
        actions: ``(world, agent, action_size)`` float32, written by the caller before :meth:`step`.
        observations: group name (``"policy"``, ``"critic"``) -> ``(world, agent, size)`` float32.
        final_observations: same groups, the last observation of worlds that ended in the last step.
        reward: ``(world, agent)`` float32.
        reward_terms: ``(world, agent, term)`` float32, per-term contributions to the reward, or raw terms
            when the env also has ``reward_term_weights`` (optional, ``(term,)`` float32, updated in place).
        reward_term_names: names of the terms, in order.
        terminated, truncated: ``(world,)`` int32 (1 = ended); the bridge hands the trainer bools.
        episode_stats: name -> ``(world,)`` float32, meaningful where an episode ended.
        episode_counted: optional ``(world,)`` int32, meaningful where an episode ended: 0 where the env cut it short
            on purpose and it should stay out of the episode statistics (``PLMEnvConfig.stagger_episodes``).
        observation_fields: group -> ((name, size), ...) in concatenation order.
    """

    world_count: int
    agent_count: int
    action_size: int
    device: Any
    actions: wp.array
    observations: dict[str, wp.array]
    final_observations: dict[str, wp.array]
    reward: wp.array
    reward_terms: wp.array
    reward_term_names: tuple[str, ...]
    terminated: wp.array
    truncated: wp.array
    episode_stats: dict[str, wp.array]
    observation_fields: dict[str, tuple[tuple[str, int], ...]]

    def reset(self) -> None: ...

    def step(self) -> None: ...


class TorchVecEnv:
    """A :class:`WarpEnv` seen through torch views, implementing the trainer's ``VecEnv`` contract."""

    def __init__(self, env: WarpEnv):
        self.env = env
        self.world_count = env.world_count
        self.agent_count = env.agent_count
        self.action_size = env.action_size
        self.observation_layout = ObservationLayout(
            {group: tuple(ObservationTerm(name, size) for name, size in fields) for group, fields in env.observation_fields.items()}
        )
        self._actions = wp.to_torch(env.actions)
        self._observations = {group: wp.to_torch(array) for group, array in env.observations.items()}
        self._final = {group: wp.to_torch(array) for group, array in env.final_observations.items()}
        self._reward = wp.to_torch(env.reward)
        self._terms = wp.to_torch(env.reward_terms)
        self._terminated = wp.to_torch(env.terminated)
        self._truncated = wp.to_torch(env.truncated)
        self._stats = {name: wp.to_torch(array) for name, array in env.episode_stats.items()}
        counted = getattr(env, "episode_counted", None)
        self._counted = None if counted is None else wp.to_torch(counted)
        weights = getattr(env, "reward_term_weights", None)
        self._term_weights = None if weights is None else wp.to_torch(weights)
        self.device = self._reward.device
        if POLICY not in self._observations or CRITIC not in self._observations:
            raise ValueError("a WarpEnv must expose 'policy' and 'critic' observation groups")

    def reset(self) -> dict[str, torch.Tensor]:
        self.env.reset()
        return self._observations

    def step(self, actions: torch.Tensor):
        self.begin_step(actions)
        self.simulate()
        return self.end_step()

    # A step in three parts, so that several envs' simulations can run side by side (MixedPLMTrainingEnv).
    def begin_step(self, actions: torch.Tensor) -> None:
        """The torch side before the simulation: ``actions`` into the env's action buffer."""
        self._actions.copy_(actions)

    def simulate(self) -> None:
        """The env's own step (Warp work on the device's current stream)."""
        self.env.step()

    def end_step(self):
        """The torch side after the simulation: what :meth:`step` returns."""
        extras = {
            "reward_terms": self._terms,
            "reward_term_names": self.env.reward_term_names,
            "final_observation": self._final,
            "episode_stats": self._stats,
        }
        if self._term_weights is not None:
            extras["reward_term_weights"] = self._term_weights
        if self._counted is not None:
            extras["episode_counted"] = self._counted.bool()
        return self._observations, self._reward, self._terminated.bool(), self._truncated.bool(), extras

    def state_dict(self) -> dict[str, Any]:
        """The wrapped env's ``state_dict()`` (``{}`` where it has none), its arrays as CPU tensors (what a checkpoint
        file loads with ``weights_only``)."""
        state = getattr(self.env, "state_dict", None)
        return _tensors(state()) if state else {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Hand :meth:`state_dict`'s state back to the wrapped env (its tensors as NumPy arrays again); an empty one
        too, where the env keeps a state: it refuses that one (a checkpoint from before it kept one), and the runner
        starts fresh episodes instead of continuing from the saved observations alone."""
        load = getattr(self.env, "load_state_dict", None)
        if load:
            load(_arrays(state))

    def observe(self) -> dict[str, torch.Tensor]:
        """The env's observations of its current state (the views :meth:`step` returns)."""
        return self._observations


def _tensors(value: Any) -> Any:
    """``value`` with every NumPy array in its dicts and lists as a CPU tensor."""
    if isinstance(value, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(value))
    if isinstance(value, dict):
        return {key: _tensors(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_tensors(item) for item in value)
    return value


def _arrays(value: Any) -> Any:
    """The inverse of :func:`_tensors`: every tensor as a NumPy array."""
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().numpy()
    if isinstance(value, dict):
        return {key: _arrays(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_arrays(item) for item in value)
    return value


class PLMTrainingEnv(TorchVecEnv):
    """A :class:`PLMEnv` seen through torch views, with the curriculum hooks.

    Its curriculum hooks are those of :class:`decplm.train.plm.CurriculumEnv`: phase switches, the ``cf_init``
    contact-frame mode, the per-rollout model randomization, and the success measures, tallied on the device
    inside the step (torch ops on views of the env's arrays, no host sync) and read once per iteration.

    Args:
        env: the :class:`~decplm.sim.plm_env.PLMEnv`.
        success: when and how success is measured (a :class:`decplm.train.plm.SuccessConfig`:
            ``contact_check_time`` [s], ``lift_check_time`` [s], ``lift_tolerance`` [m]).
    """

    def __init__(self, env, success):
        super().__init__(env)
        self.plm_env = env
        self.success = success
        self._in_contact = wp.to_torch(env.in_contact)
        self._episode_time = wp.to_torch(env.episode_time)
        self._payload_height = wp.to_torch(env.payload_poses)[:, 2]
        self._rest_height = wp.to_torch(env.payload_rest_height)
        self._height_command = wp.to_torch(env.payload_commands)[:, 3]
        zero = lambda: torch.zeros((), device=self.device)
        self._tallies = {name: zero() for name in ("pinch_sum", "pinch_count", "lift_sum", "lift_count", "raised_sum", "commanded_sum")}

    def state_dict(self) -> dict[str, Any]:
        """The :class:`PLMEnv`'s state (:meth:`~decplm.sim.plm_env.PLMEnv.state_dict`) and the success tallies since
        the last :meth:`success_metrics`."""
        state = super().state_dict()
        return {**state, "success_tallies": {name: value.detach().cpu().clone() for name, value in self._tallies.items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if not state:  # an env without a state saved it (a checkpoint from before a PLMEnv had one): nothing to restore
            return
        tallies = state.get("success_tallies")
        if tallies is None or set(tallies) != set(self._tallies):
            raise DecplmError(f"the env state's success tallies are {sorted(tallies or {})}, this env keeps {sorted(self._tallies)}")
        super().load_state_dict({key: value for key, value in state.items() if key != "success_tallies"})
        for name, value in self._tallies.items():
            value.copy_(tallies[name])

    def begin_step(self, actions: torch.Tensor) -> None:
        # What each episode looked like before this step: one that ends inside it is reset before the tally.
        self._before = (self._episode_time.clone(), self._height_command.clone(), self._payload_height - self._rest_height)
        super().begin_step(actions)

    def end_step(self):
        result = super().end_step()
        self._tally(*self._before)
        self._before = None
        return result

    @torch.no_grad()
    def _tally(self, time_before: torch.Tensor, command_before: torch.Tensor, raised_before: torch.Tensor) -> None:
        """Add this step's checks to the success tallies. An episode counts once per check: when its clock crosses
        the check time, or, if it ends before that or on that step (a drop, a fall, the lift-lag end at 6 s), as a
        failure at its end, so a policy cannot raise its success by ending the episodes it would fail. A time-out
        before a check (only a first episode cut short by ``stagger_episodes`` has one) is not counted at all. Worlds
        that ended this step were reset inside it (time 0), so they never count as crossing."""
        dt = self.plm_env.config.control_dt
        time = self._episode_time
        eps = 0.25 * dt
        failed = self._terminated != 0

        def before_check(check: float) -> torch.Tensor:  # ended for a reason this step, its clock not past the check
            return (failed & (time_before < check - eps)).float()

        at_contact_check = ((time >= self.success.contact_check_time - eps) & (time - dt < self.success.contact_check_time - eps)).float()
        touching = self._in_contact.float().mean(dim=1)
        self._tallies["pinch_sum"] += (touching * at_contact_check).sum()
        self._tallies["pinch_count"] += at_contact_check.sum() + before_check(self.success.contact_check_time).sum()
        at_lift_check = (time >= self.success.lift_check_time - eps) & (time - dt < self.success.lift_check_time - eps)
        lifting = (at_lift_check & (self._height_command > 0.0)).float()
        raised = self._payload_height - self._rest_height
        reached = ((raised - self._height_command).abs() < self.success.lift_tolerance).float()
        failed_early = before_check(self.success.lift_check_time) * (command_before > 0.0).float()
        self._tallies["lift_sum"] += (reached * lifting).sum()
        self._tallies["lift_count"] += lifting.sum() + failed_early.sum()
        self._tallies["raised_sum"] += (raised * lifting).sum() + (raised_before * failed_early).sum()
        self._tallies["commanded_sum"] += (self._height_command * lifting).sum() + (command_before * failed_early).sum()

    # -- decplm.train.plm.CurriculumEnv --------------------------------------------------------------------

    def set_phase(self, phase: int) -> None:
        self.plm_env.set_phase(phase)
        self.plm_env.randomize_model()

    def set_contact_frame_observation(self, update_rate: float, masked: bool, masked_share: float = 1.0) -> None:
        env = self.plm_env
        env.set_observation(replace(env.config.observation, contact_frame_update_rate=float(update_rate), cf_init=bool(masked),
                                    cf_init_world_share=float(masked_share)))

    def prepare_rollout(self) -> None:
        self.plm_env.randomize_model()

    def set_lift_mass_warmup(self, start_range: tuple[float, float] | None, fraction: float) -> None:
        final = self.plm_env.config.randomization.payload_mass_range
        if start_range is None or fraction >= 1.0:
            self.plm_env.set_payload_mass_range(None)
            return
        f = max(float(fraction), 0.0)
        self.plm_env.set_payload_mass_range(tuple(a + f * (b - a) for a, b in zip(start_range, final)))

    def success_metrics(self) -> dict[str, float]:
        host = {name: value.item() for name, value in self._tallies.items()}
        for value in self._tallies.values():
            value.zero_()
        share = lambda total, count: total / count if count > 0 else math.nan
        return {
            "pinch_contact_share": share(host["pinch_sum"], host["pinch_count"]),
            "pinch_contact_count": host["pinch_count"],
            "lift_success_share": share(host["lift_sum"], host["lift_count"]),
            "lift_success_count": host["lift_count"],
            # The lift's progress before it succeeds: how high the payload is at the check against how high it
            # was commanded [m] (this process's worlds).
            "lift_raised_height": share(host["raised_sum"], host["lift_count"]),
            "lift_commanded_height": share(host["commanded_sum"], host["lift_count"]),
        }


def _recorded_sim(part):
    """The :class:`~decplm.sim.plm_env.PLMEnv` under a :class:`PLMTrainingEnv` part (itself, or one agent a row of
    one: :class:`~decplm.train.env.FlattenAgentsEnv` forwards it), whose step it records as a graph; else None."""
    sim = getattr(part, "plm_env", None)
    return sim if hasattr(sim, "step_uncaptured") else None


class MixedPLMTrainingEnv(ConcatVecEnv):
    """Several :class:`PLMTrainingEnv` (one payload each) trained as one batch, with the curriculum hooks.

    Every hook goes to every part; the success measures are pooled over the parts, each share weighed by how many
    checks it stands on, and each name's also reported under it (``"<name>/lift_success_share"``, ...; parts that share
    a name, one payload's worlds in several parts, pooled as one), as are its episode statistics
    (``episode/<name>/payload_dropped``, ...).

    Args:
        parts: the environments, side by side (:class:`~decplm.train.env.ConcatVecEnv`).
        names: one name per part, e.g. its payload.
    """

    def __init__(self, parts: list[PLMTrainingEnv], names: list[str], overlap_steps: bool = False):
        """``overlap_steps``: step the parts' simulations as one recorded graph (see :meth:`_step_parts`;
        :attr:`decplm.train.plm.PLMTrainingConfig.overlap_payload_steps`)."""
        super().__init__(parts, names)
        self.overlap_steps = bool(overlap_steps)
        self._sims = [_recorded_sim(part) for part in self.parts]
        self._overlapped = self.overlap_steps and all(sim is not None for sim in self._sims)  # the parts are fixed: once
        self._joint_graph = None
        self._joint_from: list | None = None  # the parts' own graphs the joint one was recorded beside
        self._joint_failed = False
        self._streams: list[wp.Stream] | None = None

    def _step_parts(self, chunks: tuple[torch.Tensor, ...]) -> list[tuple]:
        """With :attr:`overlap_steps` and parts that are :class:`PLMTrainingEnv` (or one agent a row of one, under the
        pooled critic: :class:`~decplm.train.env.FlattenAgentsEnv`): every part's torch side first, then every
        simulation as one graph, then every part's torch side after it.

        The joint graph records every part's step once each part has recorded its own (its second step), and
        replays while those stay the ones it was recorded beside (a part records anew when its kernels' scalar
        arguments change, a phase switch say; the joint graph then follows at the next step). On CUDA each part is
        a branch of its own in that graph (a stream forked from the graph's start and joined back), so that parts
        whose worlds leave the card mostly idle run side by side; on the CPU they follow one another. The same
        arithmetic as one part after the other: the parts share no buffer."""
        if not self._overlapped:
            return super()._step_parts(chunks)
        for part, chunk in zip(self.parts, chunks):
            part.begin_step(chunk)
        self.simulate()
        return [part.end_step() for part in self.parts]

    def simulate(self) -> None:
        """Every part's simulation, as :meth:`step` runs them (the joint graph with :attr:`overlap_steps`, else one
        part after the other), without the torch side: what ``decplm bench train`` times as the simulation's step."""
        if not self._overlapped:
            for part in self.parts:
                part.simulate()
            return
        graphs = [sim.graph for sim in self._sims]
        if self._joint_graph is not None and all(g is not None and g is j for g, j in zip(graphs, self._joint_from)):
            wp.capture_launch(self._joint_graph)
            return
        for part in self.parts:  # eager, or each part's own graph (recorded from its second step)
            part.simulate()
        graphs = [sim.graph for sim in self._sims]
        if not self._joint_failed and all(g is not None for g in graphs):
            self._joint_graph, self._joint_from = self._record_joint_step(), graphs

    def _record_joint_step(self):
        """Every part's step recorded as one graph (not run): on CUDA each part a branch forked from the start and
        joined back before the next part's is recorded, so no branch is open while another records its solver's
        loop. A failed recording is warned of once and the parts step one after the other from then on."""
        device = self._sims[0].device
        try:
            with wp.ScopedCapture(device=device) as capture:
                if device.is_cuda:
                    main = wp.get_stream(device)
                    if self._streams is None:
                        self._streams = [wp.Stream(device) for _ in self.parts]
                    start = main.record_event()
                    for sim, stream in zip(self._sims, self._streams):
                        stream.wait_event(start)
                        with wp.ScopedStream(stream, sync_enter=False):
                            sim.step_uncaptured()
                        main.wait_stream(stream)
                else:
                    for sim in self._sims:
                        sim.step_uncaptured()
        except Exception as error:  # noqa: BLE001 (any failure to record; the parts' own graphs still step them)
            warnings.warn(f"the training payloads' steps could not be recorded as one graph ({error}); they step one after "
                          "the other", RuntimeWarning, stacklevel=3)
            self._joint_failed = True
            return None
        return capture.graph

    def set_phase(self, phase: int) -> None:
        for part in self.parts:
            part.set_phase(phase)

    def set_contact_frame_observation(self, update_rate: float, masked: bool, masked_share: float = 1.0) -> None:
        for part in self.parts:
            part.set_contact_frame_observation(update_rate, masked, masked_share)

    def prepare_rollout(self) -> None:
        for part in self.parts:
            part.prepare_rollout()

    def set_lift_mass_warmup(self, start_range: tuple[float, float] | None, fraction: float) -> None:
        for part in self.parts:
            part.set_lift_mass_warmup(start_range, fraction)

    def success_metrics(self) -> dict[str, float]:
        each = [part.success_metrics() for part in self.parts]
        pooled = pool_success_metrics(each)
        for group in dict.fromkeys(self.names):  # parts that share a name (one payload's) pooled as one
            metrics = pool_success_metrics([m for m, name in zip(each, self.names) if name == group])
            pooled.update({f"{group}/{name}": value for name, value in metrics.items()})
        return pooled
