"""Make a run directory that ``decplm train plm --resume`` continues, from one resumable PLM checkpoint (a run's
``last.pt``, or the copy ``decplm export --checkpoint`` writes without ``--weights-only``): the checkpoint as
``RUN/checkpoints/last.pt`` and the training config it holds as ``RUN/plm_config.json``.

``python scripts/gpu/seed_run.py CHECKPOINT RUN`` does nothing when ``RUN`` already has a ``last.pt`` (a run going
on on a warm machine is never overwritten); ``--worlds N`` gives the run N worlds. Used by ``scripts/gpu/phase2_ab.sh`` (``CONTINUE=CHECKPOINT``), so a
later session carries on a run from that one file, without the run's tarball."""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path


def seed_run(checkpoint: str | Path, run_dir: str | Path, world_count: int | None = None) -> bool:
    """Returns True if it wrote the run directory, False if ``run_dir`` had a checkpoint already.

    ``world_count`` replaces the run's world count (e.g. to go on from a GPU run on a CPU): the run keeps its weights,
    optimizer, normalizers, iteration and curriculum, and starts fresh (staggered) episodes, as the runner does for any
    run resumed with another world count."""
    from decplm.errors import CheckpointMismatchError
    from decplm.train.checkpoint import load_checkpoint

    run_dir = Path(run_dir)
    last = run_dir / "checkpoints" / "last.pt"
    if last.exists():
        return False
    saved = load_checkpoint(checkpoint)
    if not isinstance(saved.get("plm"), dict):
        raise CheckpointMismatchError(f"{checkpoint} is not a PLM training checkpoint (it holds no 'plm' config)")
    if saved.get("algorithm") is None:
        raise CheckpointMismatchError(f"{checkpoint} holds weights only (no optimizer state): start a run from it with --init")
    last.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(checkpoint, last)
    config = dict(saved["plm"])
    if world_count is not None:
        if world_count < 1:
            raise ValueError(f"world_count must be >= 1, got {world_count}")
        config["world_count"] = world_count
    (run_dir / "plm_config.json").write_text(json.dumps(config, indent=2) + "\n")
    return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("run_dir")
    parser.add_argument("--worlds", type=int, default=None, help="world count of the run (default: the checkpoint's)")
    args = parser.parse_args()
    wrote = seed_run(args.checkpoint, args.run_dir, args.worlds)
    print(f"{args.run_dir}: {'seeded from ' + args.checkpoint if wrote else 'has a checkpoint already, left as it is'}")


if __name__ == "__main__":
    main()
