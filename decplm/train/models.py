"""Networks for PPO and MAPPO: a Gaussian MLP actor, shared or per-agent critics, running normalizers.

Every module acts on the last axis (or, for the per-agent critic, on the last two: ``(..., agent, size)``),
so the same module serves a rollout step ``(world, agent, size)`` and a minibatch ``(sample, agent, size)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn

from decplm.errors import DecplmError

ACTIVATIONS: dict[str, type[nn.Module]] = {"elu": nn.ELU, "relu": nn.ReLU, "tanh": nn.Tanh, "silu": nn.SiLU}
"""Activation names a :class:`ModelConfig` may use."""


@dataclass(frozen=True)
class ModelConfig:
    """Network shapes and normalization (rsl_rl's Go2 flat defaults)."""

    actor_hidden_sizes: tuple[int, ...] = (128, 128, 128)
    """Widths of the actor MLP's hidden layers."""
    critic_hidden_sizes: tuple[int, ...] = (128, 128, 128)
    """Widths of each critic MLP's hidden layers."""
    activation: str = "elu"
    """Hidden-layer activation, a key of :data:`ACTIVATIONS`."""
    init_noise_std: float | tuple[float, ...] = 1.0
    """Initial standard deviation of the Gaussian policy, in action units (learned, state-independent): one for
    every action, or one per action (e.g. less exploration on a high-level policy's base-velocity commands than on
    its arm targets)."""
    max_noise_std: float | tuple[float, ...] | None = None
    """Ceiling on that standard deviation (one value, or one per action; None: none). After every optimizer step
    the log std is projected back under it, so neither the entropy bonus nor a policy gradient without signal can
    widen the noise past it. Adam moves a parameter by about the learning rate per step whatever the size of its
    gradient, so where the surrogate loss says nothing about the spread, the entropy bonus alone widens it steadily:
    without a ceiling, the high level's mean std goes 0.05 → 0.48 in 300 phase-2 iterations while its pinch is lost
    (evidence: git show 54c4be5:docs/results/plm_gpu_run1.md)."""
    actor_output_gain: float = 1.0
    """Scale of the actor's output layer at initialization (its bias starts at 0). Below 1 the untrained policy's
    mean action starts near the zero action (0.01 is CleanRL's policy-head gain): where the zero action is a
    designed prior, e.g. the high level's arm press and still base, PyTorch's default initialization instead
    starts each robot with a random bias of about ±0.1 per action (0.1 m/s of base command walks 40 cm by 4 s)."""
    critic_per_agent: bool = True
    """One critic network per agent index (MAPPO), run as one batched module; False: one shared critic."""
    critic_kind: str = "mlp"
    """``mlp``: an MLP on the whole critic observation (:class:`Critic`). ``pooled``: a team-size-agnostic critic
    (:class:`PooledCritic`) on the padded observation of :class:`decplm.train.env.FlattenAgentsEnv`: the robot's own
    inputs, the other robots' each through one shared encoder and pooled (mean and max over those present), and the
    rest (the payload state); one set of weights for every team size, so teams of several sizes train together."""
    pooled_encoder_sizes: tuple[int, ...] = (64, 64)
    """With ``critic_kind="pooled"``: widths of the shared encoder each other robot's inputs go through."""
    normalize_observations: bool = False
    """Normalize each observation group by running mean and std (rsl_rl's ``empirical_normalization``)."""
    normalize_values: bool = False
    """Train the critic on returns normalized by their running mean and std (MAPPO's value normalization)."""


class RunningMeanStd(nn.Module):
    """Running mean and variance of a stream of vectors, merged batch by batch (Chan et al.).

    The statistics are buffers, so they live in ``state_dict`` and therefore in checkpoints and ONNX files.

    Args:
        size: length of the vectors (the last axis).
        epsilon: added to the variance before the square root, so constant inputs do not divide by zero.
        clip: normalized values are clipped to ``[-clip, clip]``.
    """

    def __init__(self, size: int, epsilon: float = 1e-8, clip: float = 10.0):
        super().__init__()
        self.epsilon = epsilon
        self.clip = clip
        self.register_buffer("mean", torch.zeros(size))
        self.register_buffer("var", torch.ones(size))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.distributed = False
        """Merge the batches of every training process (``torch.distributed``) so that all keep the same
        statistics; the runner turns it on when several processes train (not saved in ``state_dict``)."""

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Merge a batch into the statistics (with :attr:`distributed`, the union of every process's batch).

        Args:
            x: ``(..., size)``; every leading index is one sample.
        """
        x = x.reshape(-1, x.shape[-1])
        if self.distributed:
            batch_count, batch_mean, batch_var = self._all_processes_moments(x)
        else:
            batch_count = x.shape[0]
            batch_mean = x.mean(dim=0)
            batch_var = x.var(dim=0, unbiased=False)
        total = self.count + batch_count
        # Weights in float64 so that the count can grow to billions of samples without rounding.
        batch_weight = (batch_count / total).to(x.dtype)
        delta = batch_mean - self.mean
        self.mean += delta * batch_weight
        self.var.copy_(
            self.var * (1 - batch_weight)
            + batch_var * batch_weight
            + delta.square() * batch_weight * (1 - batch_weight)
        )
        self.count.copy_(total)

    def _all_processes_moments(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Count, mean and (biased) variance of the union of every process's ``x`` ``(sample, size)``.

        Each process sums its samples' deviations from the running mean, which is the same everywhere; the
        sums of count, deviations and squared deviations add up over processes of any batch size (a mean of
        means would weigh a small batch like a large one), and the shift keeps float64 sums accurate.
        """
        shifted = x.double() - self.mean.double()
        moments = torch.cat([shifted.new_full((1,), float(x.shape[0])), shifted.sum(0), shifted.square().sum(0)])
        dist.all_reduce(moments, op=dist.ReduceOp.SUM)
        size = x.shape[-1]
        count, deviation_sum, square_sum = moments[0], moments[1 : 1 + size], moments[1 + size :]
        deviation_mean = deviation_sum / count
        variance = (square_sum / count - deviation_mean.square()).clamp_min(0.0)
        return count, (self.mean.double() + deviation_mean).to(x.dtype), variance.to(x.dtype)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalize ``x`` ``(..., size)`` with the current statistics."""
        return ((x - self.mean) / torch.sqrt(self.var + self.epsilon)).clamp(-self.clip, self.clip)

    def denormalize(self, y: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`forward` (without the clip)."""
        return y * torch.sqrt(self.var + self.epsilon) + self.mean


def make_mlp(input_size: int, hidden_sizes: tuple[int, ...], output_size: int, activation: str) -> nn.Sequential:
    """A plain MLP: ``Linear, act, ..., Linear`` with PyTorch's default initialization (as rsl_rl)."""
    sizes = (input_size, *hidden_sizes)
    layers: list[nn.Module] = []
    for size_in, size_out in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(size_in, size_out), ACTIVATIONS[activation]()]
    layers.append(nn.Linear(sizes[-1], output_size))
    return nn.Sequential(*layers)


class GaussianActor(nn.Module):
    """Diagonal Gaussian policy: an MLP gives the mean, a learned state-independent log std the spread.

    Args:
        observation_size: policy observation length.
        action_size: action length.
        hidden_sizes: MLP hidden widths.
        activation: a key of :data:`ACTIVATIONS`.
        init_noise_std: initial standard deviation, in action units: one value, or one per action.
        output_gain: scale of the output layer's initial weights (its bias starts at 0 when not 1).
        max_noise_std: ceiling on the standard deviation that :meth:`clamp_noise_` enforces (None: none).
    """

    def __init__(
        self,
        observation_size: int,
        action_size: int,
        hidden_sizes: tuple[int, ...],
        activation: str,
        init_noise_std: float | tuple[float, ...],
        output_gain: float = 1.0,
        max_noise_std: float | tuple[float, ...] | None = None,
    ):
        super().__init__()
        self.mean_net = make_mlp(observation_size, hidden_sizes, action_size, activation)
        if output_gain != 1.0:
            output = self.mean_net[-1]
            with torch.no_grad():
                output.weight.mul_(output_gain)
                output.bias.zero_()
        std = torch.as_tensor(init_noise_std, dtype=torch.float32)
        if std.ndim > 1 or (std.ndim == 1 and std.numel() != action_size):
            raise DecplmError(f"init_noise_std has {std.numel()} values for {action_size} actions: give one, or one per action")
        if not bool(torch.all(std > 0)):
            raise DecplmError(f"init_noise_std must be positive, got {init_noise_std}")
        self.log_std = nn.Parameter(torch.log(std).expand(action_size).clone())
        max_log_std = None
        if max_noise_std is not None:
            ceiling = torch.as_tensor(max_noise_std, dtype=torch.float32)
            if ceiling.ndim > 1 or (ceiling.ndim == 1 and ceiling.numel() != action_size):
                raise DecplmError(f"max_noise_std has {ceiling.numel()} values for {action_size} actions: give one, or one per action")
            if not bool(torch.all(ceiling >= std)):
                raise DecplmError(f"max_noise_std {max_noise_std} is below init_noise_std {init_noise_std}")
            max_log_std = torch.log(ceiling).expand(action_size).clone()
        # ``log(max_noise_std)`` per action: moves with the module, but is not in ``state_dict`` (a training setting,
        # from the config).
        self.register_buffer("max_log_std", max_log_std, persistent=False)

    @torch.no_grad()
    def clamp_noise_(self) -> None:
        """Project the log std under its ceiling (no-op without one); the optimizer calls it after each step."""
        if self.max_log_std is not None:
            torch.minimum(self.log_std, self.max_log_std, out=self.log_std)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """Deterministic action (the mean), ``(..., action_size)``; what runs on the robot."""
        return self.mean_net(observation)

    def distribution(self, observation: torch.Tensor) -> torch.distributions.Normal:
        """The action distribution for ``observation`` ``(..., observation_size)``.

        Unvalidated: checking that the std is positive (it is an exponential) and each sample finite costs a host
        sync per check, several per rollout step and per minibatch."""
        mean = self.mean_net(observation)
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean), validate_args=False)


class BatchedLinear(nn.Module):
    """``agent_count`` independent linear layers applied in one batched matmul, one per agent index.

    Weights are stored like :class:`torch.nn.Linear`'s, stacked: ``weight (agent, out, in)``,
    ``bias (agent, out)``, and initialized exactly as ``agent_count`` separate ``nn.Linear`` layers would be.
    """

    def __init__(self, agent_count: int, input_size: int, output_size: int):
        super().__init__()
        layers = [nn.Linear(input_size, output_size) for _ in range(agent_count)]
        self.weight = nn.Parameter(torch.stack([layer.weight.detach() for layer in layers]))
        self.bias = nn.Parameter(torch.stack([layer.bias.detach() for layer in layers]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Apply agent ``a``'s layer to ``x[..., a, :]``.

        Args:
            x: ``(..., agent, in)``.

        Returns:
            ``(..., agent, out)``.
        """
        # einsum lowers to one bmm over the agent axis: (agent, batch, in) @ (agent, in, out).
        return torch.einsum("...ai,aoi->...ao", x, self.weight) + self.bias


class BatchedMLP(nn.Module):
    """One MLP per agent index, all evaluated together (a stack of :class:`BatchedLinear`).

    Args:
        agent_count: number of separate networks.
        input_size: input length of each network.
        hidden_sizes: hidden widths (the same for every network).
        output_size: output length of each network.
        activation: a key of :data:`ACTIVATIONS`.
    """

    def __init__(
        self, agent_count: int, input_size: int, hidden_sizes: tuple[int, ...], output_size: int, activation: str
    ):
        super().__init__()
        sizes = (input_size, *hidden_sizes)
        layers: list[nn.Module] = []
        for size_in, size_out in zip(sizes[:-1], sizes[1:]):
            layers += [BatchedLinear(agent_count, size_in, size_out), ACTIVATIONS[activation]()]
        layers.append(BatchedLinear(agent_count, sizes[-1], output_size))
        self.layers = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., agent, input_size) -> (..., agent, output_size)``."""
        return self.layers(x)

    @torch.no_grad()
    def load_from_mlps(self, mlps: list[nn.Sequential]) -> None:
        """Copy the weights of ``agent_count`` separate :func:`make_mlp` networks (same shapes) into the stack."""
        linears = [m for m in self.layers if isinstance(m, BatchedLinear)]
        for agent, mlp in enumerate(mlps):
            for batched, linear in zip(linears, [m for m in mlp if isinstance(m, nn.Linear)]):
                batched.weight[agent].copy_(linear.weight)
                batched.bias[agent].copy_(linear.bias)


class Critic(nn.Module):
    """State-value function: one network per agent index (batched) or one shared by all agents.

    Args:
        observation_size: critic observation length.
        agent_count: agents per world.
        hidden_sizes: MLP hidden widths.
        activation: a key of :data:`ACTIVATIONS`.
        per_agent: one network per agent index if True, else one shared network.
    """

    def __init__(
        self, observation_size: int, agent_count: int, hidden_sizes: tuple[int, ...], activation: str, per_agent: bool
    ):
        super().__init__()
        self.per_agent = per_agent
        if per_agent:
            self.net: nn.Module = BatchedMLP(agent_count, observation_size, hidden_sizes, 1, activation)
        else:
            self.net = make_mlp(observation_size, hidden_sizes, 1, activation)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """Values (in the critic's own, possibly normalized, scale).

        Args:
            observation: ``(..., agent, observation_size)``.

        Returns:
            ``(..., agent)``.
        """
        return self.net(observation).squeeze(-1)


CRITIC_KINDS = ("mlp", "pooled")
"""Values :attr:`ModelConfig.critic_kind` may take."""

OTHERS_TERM = "others"
"""The padded critic observation's block of the other robots' inputs (``slots × robot size``)."""
PRESENT_TERM = "others_present"
"""The padded critic observation's last term: 1 for each slot of :data:`OTHERS_TERM` that holds a robot, else 0."""


class PooledCritic(nn.Module):
    """A state-value function that reads any team size: ``[self, others (slots × robot), rest, present (slots)]``.

    The robot's own inputs and each present other robot's are normalized by one running normalizer (fed with the
    own inputs of every row, so each robot of every team once), each other robot goes through one shared encoder
    MLP, their codes are pooled (the mean and the maximum over the robots present, zeros without any), and the
    value MLP reads ``[self, mean, max, rest, present share]``. Padded slots change nothing: their codes are masked
    out of both pools.

    Args:
        robot_size: one robot's inputs (the actor observation's length).
        slots: other-robot slots (the largest team size minus one).
        rest_size: what follows the others (the payload state; 0 for none).
        encoder_sizes: widths of the shared encoder (its last is the code's size).
        hidden_sizes: widths of the value MLP's hidden layers.
        activation: a key of :data:`ACTIVATIONS`.
        normalize: keep running normalizers of the robot inputs and the rest.
    """

    def __init__(self, robot_size: int, slots: int, rest_size: int, encoder_sizes: tuple[int, ...],
                 hidden_sizes: tuple[int, ...], activation: str, normalize: bool):
        super().__init__()
        if slots < 1 or not encoder_sizes:
            raise DecplmError(f"a pooled critic needs at least one other-robot slot and an encoder, got {slots} slots, encoder {encoder_sizes}")
        self.robot_size, self.slots, self.rest_size = robot_size, slots, rest_size
        self.encoder = nn.Sequential(make_mlp(robot_size, encoder_sizes[:-1], encoder_sizes[-1], activation), ACTIVATIONS[activation]())
        code = encoder_sizes[-1]
        self.value_net = make_mlp(robot_size + 2 * code + rest_size + 1, hidden_sizes, 1, activation)
        self.robot_normalizer: nn.Module = RunningMeanStd(robot_size) if normalize else nn.Identity()
        self.rest_normalizer: nn.Module = RunningMeanStd(rest_size) if normalize and rest_size else nn.Identity()

    @classmethod
    def from_terms(cls, terms, config: ModelConfig) -> PooledCritic:
        """Sized from the critic group's terms (:class:`~decplm.train.env.ObservationTerm`: ``self/...`` terms, then
        :data:`OTHERS_TERM`, the rest, :data:`PRESENT_TERM` last)."""
        names = [term.name for term in terms]
        if OTHERS_TERM not in names or not names or names[-1] != PRESENT_TERM:
            raise DecplmError(f"critic_kind 'pooled' needs the padded critic observation of FlattenAgentsEnv "
                              f"(terms '{OTHERS_TERM}' and '{PRESENT_TERM}'); this critic group has {len(names)} other terms")
        robot = sum(term.size for term in terms if term.name.startswith("self/"))
        slots = terms[-1].size
        others = terms[names.index(OTHERS_TERM)].size
        if robot == 0 or others != slots * robot:
            raise DecplmError(f"padded critic observation: {others} numbers of others do not make {slots} robots of {robot}")
        rest = sum(term.size for term in terms) - robot - others - slots
        return cls(robot, slots, rest, config.pooled_encoder_sizes, config.critic_hidden_sizes, config.activation,
                   config.normalize_observations)

    def _split(self, observation: torch.Tensor):
        r, k = self.robot_size, self.slots
        own = observation[..., :r]
        others = observation[..., r : r + k * r].unflatten(-1, (k, r))
        rest = observation[..., r + k * r : r + k * r + self.rest_size]
        present = observation[..., -k:]
        return own, others, rest, present

    @torch.no_grad()
    def update_normalizers(self, observation: torch.Tensor) -> None:
        """Merge raw observations into the robot and rest normalizers (each row's own inputs, its rest)."""
        own, _, rest, _ = self._split(observation)
        if isinstance(self.robot_normalizer, RunningMeanStd):
            self.robot_normalizer.update(own)
        if isinstance(self.rest_normalizer, RunningMeanStd):
            self.rest_normalizer.update(rest)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """Values of raw padded observations ``(..., size) -> (...)``."""
        own, others, rest, present = self._split(observation)
        codes = self.encoder(self.robot_normalizer(others))  # (..., slots, code)
        mask = (present > 0.5).unsqueeze(-1)
        count = mask.sum(dim=-2)
        mean = (codes * mask).sum(dim=-2) / count.clamp_min(1)
        largest = codes.masked_fill(~mask, -torch.inf).amax(dim=-2)
        largest = torch.where(count > 0, largest, torch.zeros_like(largest))
        features = [self.robot_normalizer(own), mean, largest, self.rest_normalizer(rest), count.to(own.dtype) / self.slots]
        return self.value_net(torch.cat(features, dim=-1)).squeeze(-1)


class ActorCritic(nn.Module):
    """Everything PPO learns or tracks: actor, critic(s) and the running normalizers.

    Args:
        policy_observation_size: length of the ``"policy"`` group.
        critic_observation_size: length of the ``"critic"`` group.
        action_size: action length.
        agent_count: agents per world (sets the number of per-agent critics).
        config: shapes and switches.
        critic_terms: the critic group's terms, which a ``pooled`` critic is sized from (unused by ``mlp``).
    """

    def __init__(
        self,
        policy_observation_size: int,
        critic_observation_size: int,
        action_size: int,
        agent_count: int,
        config: ModelConfig,
        critic_terms=None,
    ):
        super().__init__()
        if config.critic_kind not in CRITIC_KINDS:
            raise DecplmError(f"model.critic_kind must be one of {', '.join(CRITIC_KINDS)}, got {config.critic_kind!r}")
        self.config = config
        self.actor = GaussianActor(
            policy_observation_size, action_size, config.actor_hidden_sizes, config.activation, config.init_noise_std,
            config.actor_output_gain, config.max_noise_std,
        )
        pooled = config.critic_kind == "pooled"
        if pooled:
            if critic_terms is None:
                raise DecplmError("critic_kind 'pooled' needs the critic group's terms to size its parts")
            self.critic: nn.Module = PooledCritic.from_terms(critic_terms, config)
        else:
            self.critic = Critic(
                critic_observation_size, agent_count, config.critic_hidden_sizes, config.activation, config.critic_per_agent
            )
        # Identity when disabled, so callers normalize unconditionally (a pooled critic normalizes its own parts).
        self.policy_normalizer: nn.Module = nn.Identity()
        self.critic_normalizer: nn.Module = nn.Identity()
        if config.normalize_observations:
            self.policy_normalizer = RunningMeanStd(policy_observation_size)
            if not pooled:
                self.critic_normalizer = RunningMeanStd(critic_observation_size)
        # Return targets are never clipped: a large return must still pull the value up.
        self.value_normalizer = RunningMeanStd(1, clip=math.inf) if config.normalize_values else None

    def update_normalizers(self, policy_observation: torch.Tensor, critic_observation: torch.Tensor) -> None:
        """Merge raw observations ``(..., size)`` into the running statistics (no-op when disabled)."""
        if self.config.normalize_observations:
            self.policy_normalizer.update(policy_observation)
            if isinstance(self.critic, PooledCritic):
                self.critic.update_normalizers(critic_observation)
            else:
                self.critic_normalizer.update(critic_observation)

    def value(self, critic_observation: torch.Tensor) -> torch.Tensor:
        """Value in return units of a normalized critic observation: ``(..., agent, size) -> (..., agent)``."""
        raw = self.critic(critic_observation)
        if self.value_normalizer is None:
            return raw
        return self.value_normalizer.denormalize(raw.unsqueeze(-1)).squeeze(-1)
