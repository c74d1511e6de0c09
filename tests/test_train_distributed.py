"""Data-parallel training: 2 gloo processes under torchrun on the CPU stay in lockstep, and resume on 1."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from decplm.train.checkpoint import load_checkpoint
from decplm.train.distributed import backend_for_device, device_for_local_rank, init_distributed, process_seed
from decplm.train.models import ModelConfig, RunningMeanStd
from decplm.train.ppo import PPOConfig
from decplm.train.runner import Runner, RunnerConfig, train
from decplm.train.toy import TargetReachingEnv

PROCESSES, ITERATIONS = 2, 3
WORLDS, AGENTS, STEPS = 16, 2, 8
SEED, ENV_SEED = 11, 5


def _config(max_iterations: int = ITERATIONS) -> RunnerConfig:
    # Normalizers on and an adaptive learning rate: their state must stay in lockstep too.
    return RunnerConfig(
        steps_per_env=STEPS,
        max_iterations=max_iterations,
        save_interval=2,
        seed=SEED,
        progress_bar=False,
        ppo=PPOConfig(minibatch_count=2, epoch_count=2),
        model=ModelConfig(actor_hidden_sizes=(16,), critic_hidden_sizes=(16,), normalize_observations=True,
                          normalize_values=True),
    )


def _normalizer_batch(rank: int) -> torch.Tensor:
    """A different number of samples per rank, from different distributions (a mean of means would be wrong)."""
    generator = torch.Generator().manual_seed(100 + rank)
    return torch.randn(3 + 5 * rank, 4, generator=generator) * (rank + 1) + 2.0 * rank


_WORKER = """
import sys
from pathlib import Path

import torch

from decplm.train.distributed import distributed_process_group, global_mean_std, process_seed
from decplm.train.models import RunningMeanStd
from decplm.train.runner import train
from decplm.train.toy import TargetReachingEnv
from tests.test_train_distributed import AGENTS, ENV_SEED, WORLDS, _config, _normalizer_batch

torch.set_num_threads(1)
out = Path(sys.argv[1])
with distributed_process_group("cpu") as context:
    assert context.enabled and context.backend == "gloo", context
    rank = context.rank
    normalizer = RunningMeanStd(4)
    normalizer.distributed = True
    normalizer.update(_normalizer_batch(rank))
    advantage_mean, advantage_std = global_mean_std(_normalizer_batch(rank))
    env = TargetReachingEnv(WORLDS, agent_count=AGENTS, episode_length=10, seed=process_seed(ENV_SEED, rank))
    runner = train(env, _config(), out / "run")
    torch.save({
        "model": runner.actor_critic.state_dict(),
        "learning_rate": runner.algorithm.learning_rate,
        "global_step": runner.global_step,
        "position": env.position,
        "normalizer": normalizer.state_dict(),
        "advantage_mean_std": torch.stack([advantage_mean, advantage_std]),
    }, out / f"rank{rank}.pt")
"""


@pytest.fixture(scope="module")
def two_process_run(tmp_path_factory) -> Path:
    """``torchrun --standalone`` (a free localhost port) of 2 CPU processes; returns their output folder."""
    out = tmp_path_factory.mktemp("distributed")
    script = out / "worker.py"
    script.write_text(_WORKER)
    repository = Path(__file__).resolve().parents[1]
    environment = {**os.environ, "CUDA_VISIBLE_DEVICES": "", "OMP_NUM_THREADS": "1",
                   "PYTHONPATH": os.pathsep.join([str(repository), os.environ.get("PYTHONPATH", "")])}
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={PROCESSES}",
               str(script), str(out)]
    result = subprocess.run(command, cwd=repository, env=environment, capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-4000:]
    return out


def _initial_model() -> dict[str, torch.Tensor]:
    torch.manual_seed(SEED)  # as train() seeds before building the networks
    return Runner(TargetReachingEnv(WORLDS, agent_count=AGENTS), _config(), "unused").actor_critic.state_dict()


def test_both_ranks_end_with_identical_parameters_and_statistics(two_process_run):
    ranks = [torch.load(two_process_run / f"rank{rank}.pt", weights_only=True) for rank in range(PROCESSES)]
    # Different seeds: the processes simulated different worlds.
    assert not torch.equal(ranks[0]["position"], ranks[1]["position"])
    initial = _initial_model()
    for name, value in ranks[0]["model"].items():
        assert torch.equal(value, ranks[1]["model"][name]), f"{name} differs between the ranks"
        if name.endswith(("weight", "bias", "log_std")):
            assert not torch.equal(value, initial[name]), f"{name} was not trained"
    assert ranks[0]["learning_rate"] == ranks[1]["learning_rate"]

    # Observation statistics count the samples of both processes.
    samples_per_process = ITERATIONS * STEPS * WORLDS * AGENTS
    assert ranks[0]["model"]["policy_normalizer.count"].item() == PROCESSES * samples_per_process
    assert ranks[0]["global_step"] == PROCESSES * ITERATIONS * STEPS * WORLDS

    # The merged statistics are those of the union of the two ranks' batches.
    batches = torch.cat([_normalizer_batch(rank) for rank in range(PROCESSES)])
    union = RunningMeanStd(4)
    union.update(batches)
    for rank in range(PROCESSES):
        merged = ranks[rank]["normalizer"]
        assert merged["count"].item() == union.count.item()
        torch.testing.assert_close(merged["mean"], union.mean, rtol=1e-6, atol=1e-6)
        torch.testing.assert_close(merged["var"], union.var, rtol=1e-5, atol=1e-6)
        # Advantages are standardized with the mean and std of every process's samples.
        torch.testing.assert_close(ranks[rank]["advantage_mean_std"], torch.stack([batches.mean(), batches.std()]))


def test_process_seeds_devices_and_backends(monkeypatch):
    seeds = {process_seed(seed, rank, iteration) for seed in range(3) for rank in range(3) for iteration in (0, 7)}
    assert len(seeds) == 18 and all(0 <= seed < 2**31 for seed in seeds)
    assert process_seed(4, 1) == process_seed(4, 1)
    assert device_for_local_rank(3, "cuda") == torch.device("cuda", 3)
    assert device_for_local_rank(3, "cpu") == torch.device("cpu")
    assert backend_for_device(torch.device("cuda", 1)) == "nccl" and backend_for_device(torch.device("cpu")) == "gloo"
    for name in ("RANK", "LOCAL_RANK", "WORLD_SIZE"):
        monkeypatch.delenv(name, raising=False)
    single = init_distributed("cpu")  # without torchrun's variables: a single process, no group
    assert not single.enabled and single.is_main and single.backend is None


def test_rank_zero_alone_writes(two_process_run):
    run_dir = two_process_run / "run"
    assert len(list(run_dir.glob("events.out.tfevents.*"))) == 1
    checkpoint = load_checkpoint(run_dir / "checkpoints" / "last.pt")
    assert checkpoint["process_count"] == PROCESSES and checkpoint["iteration"] == ITERATIONS
    rank0 = torch.load(two_process_run / "rank0.pt", weights_only=True)
    for name, value in checkpoint["model"].items():
        assert torch.equal(value, rank0["model"][name]), name


def test_two_process_checkpoint_resumes_on_one_process(two_process_run, tmp_path):
    path = two_process_run / "run" / "checkpoints" / "last.pt"
    checkpoint = load_checkpoint(path)

    loaded = Runner(TargetReachingEnv(WORLDS, agent_count=AGENTS, seed=ENV_SEED), _config(), tmp_path)
    loaded.load(path)
    assert loaded.distributed.process_count == 1
    for name, value in loaded.actor_critic.state_dict().items():
        assert torch.equal(value, checkpoint["model"][name]), name
    assert loaded.algorithm.learning_rate == checkpoint["algorithm"]["learning_rate"]
    # Rank 0's env and episodes belong to a 2-process layout: a 1-process resume starts fresh episodes.
    assert loaded.observations is None

    extra = 2
    resumed = train(TargetReachingEnv(WORLDS, agent_count=AGENTS, seed=ENV_SEED), _config(ITERATIONS + extra),
                    tmp_path, resume=path)
    assert resumed.iteration == ITERATIONS + extra
    assert resumed.global_step == checkpoint["global_step"] + extra * STEPS * WORLDS
    assert resumed.actor_critic.policy_normalizer.count.item() == (
        checkpoint["model"]["policy_normalizer.count"].item() + extra * STEPS * WORLDS * AGENTS
    )
    assert not torch.equal(resumed.actor_critic.actor.log_std, checkpoint["model"]["actor.log_std"])
    assert load_checkpoint(tmp_path / "checkpoints" / "last.pt")["process_count"] == 1
