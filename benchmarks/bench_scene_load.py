"""Time authoring, loading and finalizing a 2-robot box scene for several world counts (``python benchmarks/bench_scene_load.py``).

Writes ``benchmarks/results/scene_load_<device>.json`` and a Markdown table beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--worlds", default="1,64")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = parser.parse_args()
    if args.device == "cpu":
        os.environ.setdefault("CUDA_VISIBLE_DEVICES", "")
    import warp as wp

    wp.config.quiet = True
    from decplm.sim.devices import device_name
    from decplm.sim.scene import load_scene
    from decplm.usd.scene import SceneConfig, write_scene_usd

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for world_count in [int(w) for w in args.worlds.split(",")]:
            start = time.perf_counter()
            path = write_scene_usd(Path(tmp) / "scene.usda", SceneConfig(payload="box", robot_count=2))
            author_s = time.perf_counter() - start
            start = time.perf_counter()
            scene = load_scene(path, world_count=world_count, device=args.device)
            total_s = time.perf_counter() - start
            rows.append(
                {
                    "device": device_name(args.device),
                    "world_count": world_count,
                    "robot_count": 2,
                    "author_s": round(author_s, 3),
                    "import_and_replicate_s": round(scene.timings["build_s"], 3),
                    "finalize_s": round(scene.timings["finalize_s"], 3),
                    "solver_init_s": round(scene.timings["solver_s"], 3),
                    "load_total_s": round(total_s, 3),
                    "bodies": scene.model.body_count,
                }
            )
            print(rows[-1])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tag = "cpu" if args.device == "cpu" else "gpu"
    (out / f"scene_load_{tag}.json").write_text(json.dumps(rows, indent=2))
    keys = list(rows[0])
    table = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    table += ["| " + " | ".join(str(r[k]) for k in keys) + " |" for r in rows]
    (out / f"scene_load_{tag}.md").write_text("\n".join(table) + "\n")


if __name__ == "__main__":
    main()
