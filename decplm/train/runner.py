"""The training loop: collect ``steps_per_env`` steps in every world, update, log, checkpoint.

Entry point: :func:`train`. Layout of a run directory::

    run_dir/config.json                      the RunnerConfig (rewritten at every start)
    run_dir/events.out.tfevents.*            TensorBoard scalars (x axis: global world steps)
    run_dir/checkpoints/iteration_000050.pt  every save_interval iterations
    run_dir/checkpoints/last.pt              the newest checkpoint (also written on a clean exit)
    run_dir/checkpoints/last_env.pt          the episodes in progress at that save (an env with a state of its own)

A run stopped by Ctrl-C or SIGTERM finishes its current iteration, saves and returns; so does a run given a
time limit (``train(..., time_limit_s=...)``, ``decplm train ... --time-limit``) when the next iteration and its
checkpoint would not end before it (:mod:`decplm.time_limit`). A run killed
outright resumes from its newest checkpoint (``train(..., resume=True)``) with the same iteration counter,
optimizer, normalizers, RNG and (for an env with ``state_dict``) the episodes in progress, and continues its
TensorBoard curves from that step. Those episodes (the env's state, the runner's per-world return and length
counters) are kept beside ``last.pt`` in ``last_env.pt``, matched to it by a token that both hold
(:meth:`Runner.save`): a checkpoint stays the size of what was learned, and a copy of it (``decplm export``, a
numbered checkpoint resumed after a later save) starts fresh episodes.

Several processes (torchrun, one per GPU; see :mod:`decplm.train.distributed`) train one policy when a
``torch.distributed`` process group is up before :func:`train`: each steps its own env, gradients and
normalizer statistics are merged, ``global_step`` counts the worlds of all processes, and rank 0 alone
writes config, events, the progress bar and checkpoints. Every process resumes from the same checkpoint,
on any number of processes. The RNG, env state and pending episodes are per process, so they are restored
only when a single-process checkpoint is resumed by a single process; otherwise every process reseeds
(:func:`~decplm.train.distributed.process_seed`) and starts fresh episodes from ``env.reset()``.
"""

from __future__ import annotations

import json
import random
import signal
import threading
import time
import uuid
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Self

import numpy as np
import torch
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from decplm import time_limit as time_limits
from decplm.errors import CheckpointMismatchError, DecplmError
from decplm.provenance import software_versions
from decplm.train.checkpoint import (
    FORMAT_VERSION,
    check_compatible,
    git_commit,
    load_checkpoint,
    model_config_from_dict,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from decplm.train.distributed import (
    all_reduce_sum_,
    broadcast_module_,
    current_context,
    max_over_processes,
    process_seed,
)
from decplm.train.env import (
    CRITIC,
    GROUP_EPISODES,
    POLICY,
    Observations,
    SupportsStateDict,
    VecEnv,
    simulated_world_count,
)
from decplm.train.models import ActorCritic, ModelConfig, RunningMeanStd
from decplm.train.ppo import PPO, PPOConfig
from decplm.train.storage import RolloutStorage

PENDING_EPISODES_FILE = "last_env.pt"
"""The file beside ``last.pt`` that holds the episodes in progress at its save (see :meth:`Runner.save`)."""


@dataclass(frozen=True)
class RunnerConfig:
    """Everything a training run needs besides the env (rsl_rl's Go2 flat defaults)."""

    steps_per_env: int = 24
    """Policy steps collected per world per iteration (rsl_rl ``num_steps_per_env``)."""
    max_iterations: int = 300
    """Total updates of the run, counted from the first iteration (a resumed run stops at the same number)."""
    save_interval: int = 50
    """Iterations between checkpoints (another is written on a clean exit)."""
    seed: int = 0
    """Seed of torch, NumPy and Python's global random generators (the env seeds its own)."""
    log_interval: int = 1
    """Iterations between TensorBoard writes."""
    progress_bar: bool = True
    """Show a tqdm bar with steps per second."""
    critic_warmup_iterations: int = 0
    """The run's first iterations in which only the critics learn (:meth:`decplm.train.ppo.PPO.update`); the actor's
    first update after them is Adam's first (:meth:`~decplm.train.ppo.PPO.restart_actor_moments`). For a run that
    starts a trained actor beside fresh critics (``decplm train plm --init`` on another team size): without it, the
    first updates follow the advantages of critics that know nothing yet."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """Algorithm hyper-parameters."""
    model: ModelConfig = field(default_factory=ModelConfig)
    """Network shapes and normalization."""

    def __post_init__(self) -> None:
        if not (isinstance(self.critic_warmup_iterations, int) and self.critic_warmup_iterations >= 0):
            raise DecplmError("runner.critic_warmup_iterations must be a whole number >= 0, "
                              f"got {self.critic_warmup_iterations!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly nested dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunnerConfig:
        """Inverse of :meth:`to_dict`."""
        data = dict(data)
        ppo = PPOConfig(**data.pop("ppo"))
        model = model_config_from_dict(data.pop("model"))
        return cls(ppo=ppo, model=model, **data)


class _StopRequest:
    """Turns the first SIGINT/SIGTERM into a request to stop at the end of the iteration; the second is fatal."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: Any) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self) -> Self:
        # Signal handlers can only be installed from the main thread (not e.g. under a notebook worker).
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)


def _synchronize(device: torch.device) -> None:
    # Timings must include queued GPU work.
    if device.type == "cuda":
        torch.cuda.synchronize(device)


class CollectionTimer:
    """Where one rollout's time goes (:meth:`Runner.collect` with :attr:`Runner.collection_timer` set): the policy
    (normalizers, sampling, values, the final observations' values, storage), the env's step (the torch views, every
    wrapper and the simulation), the runner's episode bookkeeping, and the returns (GAE).

    Each mark waits for the device, so a timed rollout runs slower than an untimed one (a few hundred
    synchronizations); the split is what to read, not the sum. ``decplm bench train`` times one such rollout after
    its timed iterations.
    """

    PARTS = ("policy", "env", "bookkeeping", "returns")

    def __init__(self, device: torch.device):
        self.device = device
        self.seconds = dict.fromkeys(self.PARTS, 0.0)
        """Part → seconds [s] summed over the rollout."""
        self._last = 0.0

    def start(self) -> None:
        _synchronize(self.device)
        self._last = time.perf_counter()

    def mark(self, part: str) -> None:
        """Charge the time since the last mark (or :meth:`start`) to ``part``."""
        _synchronize(self.device)
        now = time.perf_counter()
        self.seconds[part] += now - self._last
        self._last = now


class _NoTimer:
    """What :meth:`Runner.collect` marks without a :class:`CollectionTimer`: nothing (no synchronization)."""

    def start(self) -> None:
        pass

    def mark(self, part: str) -> None:
        pass


_NO_TIMER = _NoTimer()


def episode_means(sums: dict[str, float], ended: float) -> dict[str, float]:
    """``episode/*`` sums as means over ended episodes: a grouped ``episode/<group>/<stat>`` over its group's own
    (``episode/<group>/episodes``, which is not itself logged; left out, as the pooled means are, while the group
    has none ended), the rest over all."""
    means = {}
    for name, value in sums.items():
        if not name.startswith("episode/") or name.endswith(f"/{GROUP_EPISODES}"):
            continue
        group = name.rpartition("/")[0]
        count = sums.get(f"{group}/{GROUP_EPISODES}", ended)
        if count > 0:
            means[name] = value / count
    return means


class Runner:
    """PPO/MAPPO on a :class:`~decplm.train.env.VecEnv`.

    Args:
        env: the environment.
        config: the run's configuration.
        run_dir: where config, TensorBoard events and checkpoints go.
    """

    def __init__(self, env: VecEnv, config: RunnerConfig, run_dir: Path | str):
        self.env = env
        self.config = config
        self.run_dir = Path(run_dir)
        self.device = torch.device(env.device)
        layout = env.observation_layout
        self.policy_observation_size = layout.size(POLICY)
        self.critic_observation_size = layout.size(CRITIC)
        self.actor_critic = ActorCritic(
            self.policy_observation_size, self.critic_observation_size, env.action_size, env.agent_count, config.model,
            critic_terms=layout.groups[CRITIC],
        ).to(self.device)
        self.distributed = current_context(self.device)
        """The training processes (a single one unless a ``torch.distributed`` group is up)."""
        self.algorithm = PPO(self.actor_critic, config.ppo, self.distributed)
        self.simulated_world_count = simulated_world_count(env)
        """Worlds this process simulates per policy step: ``env.world_count``, unless the env lays a world's robots
        out as rows of their own (:class:`~decplm.train.env.FlattenAgentsEnv`), whose rows are robots."""
        self.total_world_count = self.simulated_world_count
        """Worlds stepped per policy step by all processes together."""
        if self.distributed.enabled:
            for module in self.actor_critic.modules():
                if isinstance(module, RunningMeanStd):
                    module.distributed = True
            world_count = torch.tensor(self.simulated_world_count, device=self.device)
            self.total_world_count = int(all_reduce_sum_(world_count).item())
        self.storage = RolloutStorage(
            config.steps_per_env,
            env.world_count,
            env.agent_count,
            self.policy_observation_size,
            self.critic_observation_size,
            env.action_size,
            self.device,
        )
        self.iteration = 0
        """Completed updates."""
        self.global_step = 0
        """World steps collected by all processes (``total_world_count * steps_per_env`` per iteration)."""
        self.observations: Observations | None = None
        """Observations the next step starts from (None until the env is reset)."""
        self.episode_return = torch.zeros(env.world_count, env.agent_count, device=self.device)
        """``(world, agent)`` reward summed over the running episode."""
        self.episode_length = torch.zeros(env.world_count, device=self.device)
        """``(world,)`` steps of the running episode."""
        self.time_limit: time_limits.TimeLimit | None = None
        """The wall-clock limit :meth:`learn` stops before (None: none)."""
        self.stop_reason: str | None = None
        """Why the last :meth:`learn` stopped before ``max_iterations``: ``"signal"`` (SIGINT/SIGTERM),
        ``"time_limit"``, or None (it reached ``max_iterations``)."""
        self._last_saved_iteration = -1
        # The code this process runs is the checkout's at start: later commits to the working tree do not change it.
        self._commit = git_commit()
        self._software = software_versions()
        self._writer: SummaryWriter | None = None
        self.collection_timer: CollectionTimer | None = None
        """Set, the next :meth:`collect` charges its time to the timer's parts (it synchronizes at every mark)."""

    # -- checkpoints ------------------------------------------------------------------------------------

    @property
    def checkpoint_dir(self) -> Path:
        """``run_dir/checkpoints``."""
        return self.run_dir / "checkpoints"

    def state_dict(self) -> dict[str, Any]:
        """The checkpoint dict (see :mod:`decplm.train.checkpoint`) without the episodes in progress (``runner`` and
        ``env`` None): :meth:`save` adds those, or writes them beside it."""
        return {
            "format_version": FORMAT_VERSION,
            "git_commit": self._commit,
            "software": self._software,
            "iteration": self.iteration,
            "global_step": self.global_step,
            "process_count": self.distributed.process_count,
            "config": self.config.to_dict(),
            "observation_layout": self.env.observation_layout.to_dict(),
            "action_size": self.env.action_size,
            "agent_count": self.env.agent_count,
            "model": self.actor_critic.state_dict(),
            "algorithm": self.algorithm.state_dict(),
            "rng": rng_state(),
            "runner": None,
            "env": None,
        }

    def pending_episodes(self) -> dict[str, Any] | None:
        """The episodes in progress: the env's state (``env``: its ``state_dict()``, None for an env without one), the
        per-world ``episode_return`` and ``episode_length`` counters, and ``observations``, the ones the next step starts
        from, unless the env gives them again after a restore (``observe()``). None under several processes: each has
        its own episodes, and a resume restores none."""
        if self.distributed.enabled:
            return None
        env_state = self.env.state_dict() if isinstance(self.env, SupportsStateDict) else None
        pending: dict[str, Any] = {"env": env_state, "episode_return": self.episode_return, "episode_length": self.episode_length}
        if not (env_state and callable(getattr(self.env, "observe", None))):
            pending["observations"] = self.observations
        return pending

    def save(self) -> Path:
        """Write ``iteration_<n>.pt`` and ``last.pt`` atomically (rank 0 only); returns the numbered file.

        The episodes in progress of an env with a state of its own go to ``last_env.pt`` beside them (written first,
        atomically as well), with a fresh token that the checkpoints record (``pending_episodes``: file and token), so
        that a resume takes them only with the checkpoint of the same save: a checkpoint file keeps the size of what
        was learned (a few MB; the episodes of 4,096 worlds of 2 robots are 9 MB more), and a copy of it carries no
        episodes. For an env without such a state, the counters and observations stay inside the checkpoint
        (``runner``)."""
        path = self.checkpoint_dir / f"iteration_{self.iteration:06d}.pt"
        self._last_saved_iteration = self.iteration
        if not self.distributed.is_main:
            return path
        if self._writer is not None:
            # The writer buffers events; a run killed later must still have every curve up to its checkpoint.
            self._writer.flush()
        started = time_limits.clock()
        checkpoint = self.state_dict()
        pending = self.pending_episodes()
        if pending is not None and pending["env"]:
            token = uuid.uuid4().hex
            save_checkpoint(self.checkpoint_dir / PENDING_EPISODES_FILE,
                            {"format_version": FORMAT_VERSION, "token": token, "iteration": self.iteration, **pending})
            checkpoint["pending_episodes"] = {"file": PENDING_EPISODES_FILE, "token": token}
        elif pending is not None:
            checkpoint["env"] = pending.pop("env")
            checkpoint["runner"] = pending
        save_checkpoint(path, checkpoint)
        save_checkpoint(self.checkpoint_dir / "last.pt", checkpoint)
        if self.time_limit is not None:
            self.time_limit.record_save(time_limits.clock() - started)
        return path

    def load(self, path: Path | str) -> None:
        """Continue from a checkpoint; raises CheckpointMismatchError if it was made for another env or model.

        The episodes in progress at its save continue where they can: the same process count (one), world count and
        env (its ``load_state_dict`` accepts the state), and for a checkpoint that keeps them beside it, that file
        from the same save. Otherwise, and for a checkpoint without them (a shipped copy, a run from before they were
        kept), the run starts fresh episodes, saying why in one printed line where it had episodes to continue."""
        checkpoint = load_checkpoint(path, map_location=self.device)
        check_compatible(
            checkpoint, self.env.observation_layout, self.env.action_size, self.env.agent_count, self.config.model
        )
        if checkpoint.get("algorithm") is None:
            raise CheckpointMismatchError(
                f"{path} holds a policy's weights only (decplm export --weights-only), not the optimizer state a "
                "resumed run continues with: start a new run from it with --init"
            )
        self.actor_critic.load_state_dict(checkpoint["model"])
        self.algorithm.load_state_dict(checkpoint["algorithm"])
        self.iteration = checkpoint["iteration"]
        self.global_step = checkpoint["global_step"]
        # The RNG, env and episode state of a multi-process run are rank 0's alone (and fit no other layout).
        restore_process_state = checkpoint.get("process_count", 1) == 1 and not self.distributed.enabled
        if restore_process_state:
            set_rng_state(checkpoint["rng"])
        else:
            _seed_all(process_seed(self.config.seed, self.distributed.rank, self.iteration))
        pending = self._saved_pending_episodes(Path(path), checkpoint)
        # A run resumed with another world count (e.g. a CPU-trained stage continued on the GPU) keeps the learned
        # state (weights, optimizer, normalizers, iteration) but cannot continue the pending episodes; nor can one
        # resumed from a shipped copy, which has none (checkpoint.shipping_copy).
        same_worlds = pending is not None and tuple(pending["episode_return"].shape) == tuple(self.episode_return.shape)
        if pending is not None and not same_worlds:
            print(
                f"decplm: {path} was saved with {pending['episode_return'].shape[0]} worlds, this run has "
                f"{self.env.world_count}: starting fresh episodes"
            )
        if not (restore_process_state and same_worlds and self._restore_pending_episodes(Path(path), pending)):
            # Without the env's state the pending episode cannot be continued: start fresh ones.
            self.observations = None
        self._last_saved_iteration = self.iteration

    def _saved_pending_episodes(self, path: Path, checkpoint: dict[str, Any]) -> dict[str, Any] | None:
        """The episodes in progress that ``checkpoint`` was saved with (:meth:`pending_episodes`), from the file beside
        it where it keeps them there; None where it has none, or that file is missing or from another save."""
        record = checkpoint.get("pending_episodes")
        if record is None:
            runner_state = checkpoint.get("runner")
            return None if runner_state is None else {**runner_state, "env": checkpoint.get("env")}
        file = path.parent / record["file"]
        try:
            pending = load_checkpoint(file, map_location=self.device)
        except CheckpointMismatchError as error:
            print(f"decplm: the episodes {path} was saved with are not readable ({error}): starting fresh episodes")
            return None
        if pending.get("token") != record["token"]:
            print(f"decplm: {file} holds the episodes of iteration {pending.get('iteration')}'s save, not of {path}'s: "
                  "starting fresh episodes")
            return None
        return pending

    def _restore_pending_episodes(self, path: Path, pending: dict[str, Any]) -> bool:
        """Put the env and the episode counters where ``pending`` has them; False (nothing restored) where the env has
        no state to restore or refuses this one (another payload, team, world split: said in one printed line)."""
        env_state = pending.get("env")
        observations = pending.get("observations")
        observe = getattr(self.env, "observe", None)
        if env_state is None or not isinstance(self.env, SupportsStateDict) or (observations is None and not callable(observe)):
            return False
        try:
            self.env.load_state_dict(env_state)
        except DecplmError as error:
            print(f"decplm: {path}'s episodes in progress do not fit this env ({error}): starting fresh episodes")
            return False
        self.observations = self._checked_observations(observe()) if observations is None else observations
        self.episode_return.copy_(pending["episode_return"])
        self.episode_length.copy_(pending["episode_length"])
        return True

    # -- the loop ---------------------------------------------------------------------------------------

    def reset_env(self) -> None:
        """Start fresh episodes everywhere (checking the observation shapes against the layout)."""
        self.observations = self._checked_observations(self.env.reset())
        self.episode_return.zero_()
        self.episode_length.zero_()

    def _checked_observations(self, observations: Observations) -> Observations:
        """``observations`` from the env, their shapes checked against its observation layout."""
        expected = {
            POLICY: (self.env.world_count, self.env.agent_count, self.policy_observation_size),
            CRITIC: (self.env.world_count, self.env.agent_count, self.critic_observation_size),
        }
        for group, shape in expected.items():
            if tuple(observations[group].shape) != shape:
                raise ValueError(
                    f"env observation group '{group}' has shape {tuple(observations[group].shape)}, "
                    f"its observation_layout says {shape} (world, agent, size)"
                )
        return observations

    @torch.no_grad()
    def collect(self) -> dict[str, torch.Tensor]:
        """Fill the storage with ``steps_per_env`` steps and compute advantages and returns.

        Returns:
            Device-side sums for logging (read once per iteration, so collection never waits on the host).
        """
        env, actor_critic, storage = self.env, self.actor_critic, self.storage
        zero = lambda: torch.zeros((), device=self.device)
        sums: dict[str, torch.Tensor] = {"return": zero(), "length": zero(), "ended": zero()}
        reward_sums: dict[str, torch.Tensor] = {}
        term_sum: torch.Tensor | None = None
        term_names: tuple[str, ...] = ()
        term_weights: torch.Tensor | None = None
        episode_stat_sums: dict[str, torch.Tensor] = {}
        storage.clear()
        observations = self.observations
        assert observations is not None
        timer = self.collection_timer or _NO_TIMER
        timer.start()
        for _ in range(self.config.steps_per_env):
            actor_critic.update_normalizers(observations[POLICY], observations[CRITIC])
            policy_observations = actor_critic.policy_normalizer(observations[POLICY])
            critic_observations = actor_critic.critic_normalizer(observations[CRITIC])
            actions, log_probs, means, stds = self.algorithm.act(policy_observations)
            values = actor_critic.value(critic_observations)
            storage.add_observations(policy_observations, critic_observations, actions, log_probs, means, stds, values)
            timer.mark("policy")

            observations, reward, terminated, truncated, extras = env.step(actions)
            timer.mark("env")

            final = extras.get("final_observation")
            # A time-out's future is worth the value of the state reached; without it, of the state left.
            if final is None:
                bootstrap_values = values
            else:
                bootstrap_values = actor_critic.value(actor_critic.critic_normalizer(final[CRITIC]))
            storage.add_outcome(reward, terminated, truncated, bootstrap_values)
            timer.mark("policy")  # the final observations' values and the storage, as above

            ended = (terminated | truncated).float()  # (world,)
            # Episodes the env cut short on purpose (staggered starts) end, but stay out of the statistics.
            counted = ended * extras["episode_counted"].float() if "episode_counted" in extras else ended
            self.episode_return += reward
            self.episode_length += 1.0
            sums["return"] += (self.episode_return.mean(-1) * counted).sum()
            sums["length"] += (self.episode_length * counted).sum()
            sums["ended"] += counted.sum()
            self.episode_return *= (1.0 - ended)[:, None]
            self.episode_length *= 1.0 - ended
            terms = extras.get("reward_terms")
            if isinstance(terms, torch.Tensor):  # (world, agent, term): one reduction for all terms
                term_sum = terms.mean(dim=(0, 1)) if term_sum is None else term_sum + terms.mean(dim=(0, 1))
                term_names, term_weights = extras["reward_term_names"], extras.get("reward_term_weights")
            else:
                for name, term in (terms or {}).items():
                    reward_sums[name] = reward_sums.get(name, 0.0) + term.mean()
            for name, stat in extras.get("episode_stats", {}).items():
                episode_stat_sums[name] = episode_stat_sums.get(name, 0.0) + (stat.float() * counted).sum()
            timer.mark("bookkeeping")

        self.observations = observations
        critic_observations = actor_critic.critic_normalizer(observations[CRITIC])
        last_values = actor_critic.value(critic_observations)
        storage.compute_returns(last_values, self.config.ppo.gamma, self.config.ppo.gae_lambda)
        timer.mark("returns")
        if term_sum is not None:
            # Logged as contributions to the reward (weight × term) where the env gives raw terms and weights.
            term_sum = term_sum * term_weights if term_weights is not None else term_sum
            reward_sums.update({name: term_sum[k] for k, name in enumerate(term_names)})
        sums.update({f"reward/{name}": total / self.config.steps_per_env for name, total in reward_sums.items()})
        sums.update({f"episode/{name}": total for name, total in episode_stat_sums.items()})
        return sums

    def learn(self) -> dict[str, float]:
        """Run iterations until ``max_iterations``, until asked to stop, or until the next iteration would not end
        before :attr:`time_limit`; save on the way out (:attr:`stop_reason` says why it stopped).

        Returns:
            The scalars of the last logged iteration.

        Raises:
            DecplmError: the time limit was used up before the first iteration (nothing trained or saved).
        """
        config = self.config
        is_main = self.distributed.is_main
        self.stop_reason = None
        if self.distributed.enabled:
            # Same start everywhere, whatever each process initialized or loaded.
            broadcast_module_(self.actor_critic)
        if self.observations is None:
            self.reset_env()
        if self.iteration < config.max_iterations and self._out_of_time():
            limit = self.time_limit
            raise DecplmError(
                f"the time limit of {limit.seconds:g} s was used up before the first iteration ({limit.elapsed():.0f} s "
                f"went to starting up: building the env, compiling kernels; {time_limits.SLACK:g} s are kept for the "
                "way out): nothing was trained or saved; give a longer limit"
            )
        self.run_dir.mkdir(parents=True, exist_ok=True)
        # purge_step drops the events a killed run wrote after its last checkpoint (those at steps >= it),
        # so that the curves continue cleanly from the checkpoint's own last point.
        writer = None
        if is_main:
            purge_step = self.global_step + 1 if self.iteration > 0 else None
            writer = SummaryWriter(str(self.run_dir), purge_step=purge_step)
        self._writer = writer
        progress = tqdm(
            total=config.max_iterations,
            initial=self.iteration,
            unit="it",
            disable=not (config.progress_bar and is_main),
            dynamic_ncols=True,
        )
        scalars: dict[str, float] = {}
        shown_return = float("nan")
        at_iteration_boundary = True
        try:
            with _StopRequest() as stop:
                while self.iteration < config.max_iterations and not self._stop_requested(stop):
                    at_iteration_boundary = False
                    iteration_start = time_limits.clock()
                    start = time.perf_counter()
                    sums = self.collect()
                    _synchronize(self.device)
                    collected = time.perf_counter()
                    actor_learns = self.iteration >= config.critic_warmup_iterations
                    if config.critic_warmup_iterations and self.iteration == config.critic_warmup_iterations:
                        self.algorithm.restart_actor_moments()  # also where a resume lands on it
                    stats = self.algorithm.update(self.storage, update_actor=actor_learns)
                    _synchronize(self.device)
                    updated = time.perf_counter()
                    self.iteration += 1
                    self.global_step += self.total_world_count * config.steps_per_env
                    at_iteration_boundary = True

                    scalars = self._scalars(sums, stats, collected - start, updated - collected)
                    if writer is not None and self.iteration % config.log_interval == 0:
                        for name, value in scalars.items():
                            writer.add_scalar(name, value, self.global_step)
                    progress.update(1)
                    # Long episodes end in few iterations: show the latest finished ones' return, not a NaN between.
                    shown_return = scalars.get("charts/episode_return", shown_return)
                    progress.set_postfix(sps=f"{scalars['perf/steps_per_second']:.0f}", ret=f"{shown_return:.3f}")
                    if self.time_limit is not None:
                        self.time_limit.record_iteration(time_limits.clock() - iteration_start)
                    if self.iteration % config.save_interval == 0:
                        self.save()
        finally:
            # Only a state between iterations is consistent (a half-collected rollout is not resumable).
            if at_iteration_boundary and self._last_saved_iteration != self.iteration:
                self.save()
            progress.close()
            if writer is not None:
                writer.close()
            self._writer = None
        if self.stop_reason == "time_limit" and is_main:
            limit = self.time_limit
            print(
                f"decplm: stopped for the time limit after iteration {self.iteration} of {config.max_iterations}: "
                f"{limit.remaining():.0f} s of {limit.seconds:g} s left, the next iteration and its checkpoint would "
                f"need about {limit.reserve():.0f} s; {self.checkpoint_dir / 'last.pt'} holds it, resume the run to go on"
            )
        return scalars

    def _out_of_time(self) -> bool:
        """Whether the next iteration would not end before the time limit (on any process, so on all alike)."""
        if self.time_limit is None:
            return False
        late = not self.time_limit.next_iteration_fits()
        return max_over_processes(late, self.device) if self.distributed.enabled else late

    def _stop_requested(self, stop: _StopRequest) -> bool:
        # A signal may reach the processes at different iterations; they must all stop at the same one.
        signalled = max_over_processes(stop.requested, self.device) if self.distributed.enabled else stop.requested
        if signalled:
            self.stop_reason = "signal"
        elif self.iteration < self.config.max_iterations and self._out_of_time():
            self.stop_reason = "time_limit"
        return self.stop_reason is not None

    def _sum_over_processes(
        self, sums: dict[str, torch.Tensor], steps_per_second: float
    ) -> tuple[dict[str, torch.Tensor], float]:
        """Collection sums of all processes (reward terms averaged, being per-process means) and summed speed."""
        names = sorted(sums)  # the same order on every process
        speed = torch.tensor(steps_per_second, dtype=torch.float64, device=self.device)
        flat = all_reduce_sum_(torch.stack([*(sums[name].double() for name in names), speed])).cpu()
        process_count = self.distributed.process_count
        total = {
            name: value / process_count if name.startswith("reward/") else value
            for name, value in zip(names, flat[:-1])
        }
        return total, flat[-1].item()

    def _scalars(
        self, sums: dict[str, torch.Tensor], stats: dict[str, float], collection_time: float, update_time: float
    ) -> dict[str, float]:
        step_count = self.simulated_world_count * self.config.steps_per_env
        steps_per_second = step_count / (collection_time + update_time)
        if self.distributed.enabled:
            sums, steps_per_second = self._sum_over_processes(sums, steps_per_second)
        host = {name: value.item() for name, value in sums.items()}
        ended = host.pop("ended")
        scalars: dict[str, float] = {}
        if ended > 0:
            scalars["charts/episode_return"] = host["return"] / ended
            scalars["charts/episode_length"] = host["length"] / ended
            scalars.update(episode_means(host, ended))
        scalars["charts/learning_rate"] = stats["learning_rate"]
        if self.config.critic_warmup_iterations:
            scalars["charts/actor_learning"] = float(self.iteration > self.config.critic_warmup_iterations)
        scalars["charts/action_std"] = self.actor_critic.actor.log_std.exp().mean().item()
        scalars["charts/iteration"] = float(self.iteration)
        for name in ("policy_loss", "value_loss", "entropy", "approx_kl", "clipfrac", "kl", "explained_var"):
            scalars[f"losses/{name}"] = stats[name]
        scalars.update({name: value for name, value in host.items() if name.startswith("reward/")})
        scalars["perf/steps_per_second"] = steps_per_second
        scalars["perf/collection_time"] = collection_time
        scalars["perf/update_time"] = update_time
        return scalars


def train(
    env: VecEnv,
    config: RunnerConfig,
    run_dir: Path | str,
    resume: bool | Path | str = False,
    time_limit_s: float | None = None,
    time_limit_start: float | None = None,
) -> Runner:
    """Train a policy on ``env``; the library entry point behind ``decplm train``.

    Args:
        env: the environment (its device is the training device).
        config: the run's configuration.
        run_dir: output folder (config.json, TensorBoard events, checkpoints/).
        resume: False to start fresh; True to continue from ``run_dir/checkpoints/last.pt`` if it exists;
            a path to continue from that checkpoint. The checkpoint must fit the env and ``config.model``
            (else :class:`~decplm.errors.CheckpointMismatchError`); the other config fields may change,
            e.g. a larger ``max_iterations`` to train on.
        time_limit_s: stop before this many seconds [s] have passed since ``time_limit_start``: when the next
            iteration and its checkpoint would not end before it, save ``last.pt`` and return (``resume=True``
            continues at the next iteration). None: no limit.
        time_limit_start: the :func:`decplm.time_limit.clock` reading the limit counts from (``decplm
            train`` passes the command's start); default: this call.

    Under torchrun, with the process group up (:func:`decplm.train.distributed.init_distributed`), every
    process calls this with its own env (seeded with :func:`~decplm.train.distributed.process_seed`, on its
    own device) and the same ``config``, ``run_dir`` and ``resume``; ``run_dir`` must be one shared folder.

    Returns:
        The runner after training (its ``actor_critic`` holds the trained networks).
    """
    started = time_limits.clock()
    run_dir = Path(run_dir)
    checkpoint_path = resume_checkpoint(run_dir, resume)
    # Seed before the networks are built so that their initialization is reproducible too.
    _seed_all(config.seed)
    runner = Runner(env, config, run_dir)
    runner.time_limit = make_time_limit(time_limit_s, time_limit_start, started)
    if runner.distributed.enabled:
        # The networks above are alike on every process; the rollouts and minibatches drawn from here differ.
        _seed_all(process_seed(config.seed, runner.distributed.rank))
    if checkpoint_path is not None:
        runner.load(checkpoint_path)
    run_dir.mkdir(parents=True, exist_ok=True)
    if runner.distributed.is_main:
        (run_dir / "config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")
    runner.learn()
    return runner


def resume_checkpoint(run_dir: Path, resume: bool | Path | str) -> Path | None:
    """The checkpoint ``train(..., resume=resume)`` goes on from: with ``resume`` True ``run_dir/checkpoints/last.pt``
    if it exists (None: a fresh start), with a path that file, with False None."""
    if resume is True:
        candidate = run_dir / "checkpoints" / "last.pt"
        return candidate if candidate.exists() else None
    return Path(resume) if resume else None


def resume_run_dir(path: Path | str) -> Path:
    """The run directory ``--resume`` names, checked: it holds ``checkpoints/last.pt``.

    Raises:
        DecplmError: ``path`` is a file (a checkpoint: the message points to ``--init``), or has no
            ``checkpoints/last.pt``.
    """
    run_dir = Path(path)
    if run_dir.is_file():
        raise DecplmError(
            f"--resume takes a run directory (a run's --out; it continues from RUN/checkpoints/last.pt), and {run_dir} "
            "is a file: to start a new run from a checkpoint's networks, give it to --init"
        )
    if not (run_dir / "checkpoints" / "last.pt").exists():
        raise DecplmError(f"nothing to resume: {run_dir / 'checkpoints' / 'last.pt'} does not exist")
    return run_dir


def make_time_limit(seconds: float | None, start: float | None, default_start: float) -> time_limits.TimeLimit | None:
    """The :class:`~decplm.time_limit.TimeLimit` of ``train(..., time_limit_s=seconds, time_limit_start=start)``.

    Raises:
        DecplmError: ``seconds`` is not a positive number.
    """
    if seconds is None:
        return None
    if not (isinstance(seconds, (int, float)) and seconds > 0 and seconds != float("inf")):
        raise DecplmError(f"a time limit must be a positive number of seconds, got {seconds!r}")
    return time_limits.TimeLimit(float(seconds), default_start if start is None else start)


def _seed_all(seed: int) -> None:
    """Seed torch's, NumPy's and Python's global generators (the env seeds its own)."""
    torch.manual_seed(seed)
    random.seed(seed)
    np.random.seed(seed)
