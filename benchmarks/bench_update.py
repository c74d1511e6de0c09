"""Where the PPO update's time goes, on synthetic rollouts of the locomotion task's sizes.

On an H200 the update was half of every locomotion iteration (0.150 of 0.311 s at 4,096 worlds: 20 minibatches of
~24,600 samples through 3x128 MLPs, ~7.5 ms each, for far less arithmetic than that): launch- and sync-bound. The
update now keeps its learning rate and statistics on the device, uses Adam's fused kernel, and on CUDA replays each
minibatch's step from a CUDA graph (:mod:`decplm.train.ppo`). This times :meth:`decplm.train.ppo.PPO.update` as the
trainer runs it against the same update launched eagerly:

* ``captured`` — the trainer's default on CUDA (one process): each minibatch's step replayed from a CUDA graph;
* ``eager`` — the same arithmetic launched op by op (the CPU's and the multi-process path);
* ``eager_fixed_lr`` — eager, with a fixed learning rate (the adaptive rule's few kernels removed).

``python benchmarks/bench_update.py --device cuda [--worlds 4096] [--json OUT.json]``; a few seconds. The data are
random (the timings do not depend on them); every variant updates the same networks from the same start.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import time

import torch

from decplm.kernels import locomotion as L
from decplm.train.models import ActorCritic
from decplm.train.ppo import PPO
from decplm.train.runner import RunnerConfig
from decplm.train.storage import RolloutStorage

VARIANTS = {
    "captured": {"schedule": "adaptive", "capture": True},
    "eager": {"schedule": "adaptive", "capture": False},
    "eager_fixed_lr": {"schedule": "fixed", "capture": False},
}


def filled_storage(worlds: int, steps: int, device: torch.device, generator: torch.Generator) -> RolloutStorage:
    storage = RolloutStorage(steps, worlds, 1, L.OBSERVATION_SIZE, L.CRITIC_SIZE, L.ACTION_SIZE, device)
    for name in ("policy_observations", "critic_observations", "actions", "action_means", "values", "returns"):
        buffer = getattr(storage, name)
        buffer.copy_(torch.randn(buffer.shape, generator=generator).to(device))
    storage.action_stds.fill_(0.5)
    storage.log_probs.copy_(torch.randn(storage.log_probs.shape, generator=generator).to(device) - 10.0)
    storage.advantages.copy_(torch.randn(storage.advantages.shape, generator=generator).to(device))
    storage.step = steps
    return storage


def time_update(variant: dict, model: ActorCritic, storage: RolloutStorage, config: RunnerConfig, repeats: int) -> dict:
    model = copy.deepcopy(model)
    ppo = PPO(model, dataclasses.replace(config.ppo, schedule=variant["schedule"]), capture_update=variant["capture"])
    advantages = storage.advantages.clone()
    device = storage.values.device
    times = []
    for i in range(repeats + 1):  # the first is warm-up
        storage.advantages.copy_(advantages)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        start = time.perf_counter()
        ppo.update(storage)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        if i:
            times.append(time.perf_counter() - start)
    minibatches = config.ppo.epoch_count * config.ppo.minibatch_count
    best = min(times)
    return {"update_ms": round(1e3 * best, 3), "per_minibatch_ms": round(1e3 * best / minibatches, 3),
            "median_update_ms": round(1e3 * sorted(times)[len(times) // 2], 3)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--worlds", type=int, default=4096)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json")
    args = parser.parse_args()
    device = torch.device(args.device)
    config = RunnerConfig()  # the locomotion trainer's: 24 steps, 5 epochs x 4 minibatches, 3x128 ELU
    generator = torch.Generator().manual_seed(0)
    storage = filled_storage(args.worlds, config.steps_per_env, device, generator)
    torch.manual_seed(0)
    model = ActorCritic(L.OBSERVATION_SIZE, L.CRITIC_SIZE, L.ACTION_SIZE, 1, config.model).to(device)
    rows = []
    for name, variant in VARIANTS.items():
        if variant["capture"] and device.type != "cuda":
            continue
        row = {"variant": name, "worlds": args.worlds, **time_update(variant, model, storage, config, args.repeats)}
        print(row)
        rows.append(row)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    result = {"device": name, "torch": torch.__version__, "samples_per_minibatch": args.worlds * config.steps_per_env
              // config.ppo.minibatch_count, "rows": rows}
    if args.json:
        with open(args.json, "w") as file:
            json.dump(result, file, indent=2)
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
