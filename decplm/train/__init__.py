"""PyTorch trainers (PPO, MAPPO). Sees torch tensors only, through one env interface.

Modules, in reading order:

* :mod:`~decplm.train.env`: the env contract (:class:`VecEnv`), observation groups and layouts;
* :mod:`~decplm.train.models`: Gaussian MLP actor, shared or batched per-agent critics, running normalizers;
* :mod:`~decplm.train.storage`: the preallocated rollout buffer and GAE;
* :mod:`~decplm.train.ppo`: the PPO update (:class:`PPOConfig`);
* :mod:`~decplm.train.runner`: the loop, logging and resume (:class:`RunnerConfig`, :func:`train`);
* :mod:`~decplm.train.checkpoint`: atomic, layout-checked checkpoints;
* :mod:`~decplm.train.export`: actor + normalizer to ONNX;
* :mod:`~decplm.train.toy`: a pure-torch target-reaching task for tests.

This package never imports Warp or Newton; the simulation reaches it through :class:`VecEnv`.
"""

from decplm.train.env import CRITIC, POLICY, ObservationLayout, ObservationTerm, SupportsStateDict, VecEnv
from decplm.train.models import ModelConfig
from decplm.train.ppo import PPOConfig
from decplm.train.runner import Runner, RunnerConfig, train

__all__ = [
    "CRITIC",
    "POLICY",
    "ModelConfig",
    "ObservationLayout",
    "ObservationTerm",
    "PPOConfig",
    "Runner",
    "RunnerConfig",
    "SupportsStateDict",
    "VecEnv",
    "train",
]
