"""The benchmarks run: each checks its own figures' sanity (the kernel benchmark compares Warp with torch)."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture
def bench_kernels(monkeypatch):
    from decplm.cli import _load_benchmark

    module = _load_benchmark("bench_kernels")
    monkeypatch.setattr(module, "TIMING_BUDGET_S", 0.02)
    return module


def test_kernel_benchmark_agrees_with_torch_for_every_family(bench_kernels):
    # A torch reference that falls out of step with a kernel (a new reward term, say) fails here, not on the GPU.
    rows = bench_kernels.run("cpu", [4])
    families = {row["family"] for row in rows}
    assert {"rewards", "observations", "pipeline"} <= families
    assert len(rows) == len(families) * len(bench_kernels.ROBOT_COUNTS)
    for row in rows:
        assert row["max_relative_error"] <= bench_kernels.TOLERANCE and row["warp_s"] > 0 and row["torch_s"] > 0


def test_env_benchmark_takes_team_sizes_and_solver_settings(tmp_path):
    import json
    from importlib.metadata import version

    from decplm.cli import main
    from decplm.provenance import git_commit

    out = tmp_path / "env.json"
    solver = '{"iterations": 5, "njmax": 600, "nconmax": 150}'  # the old fixed capacities, for an A/B run
    assert main(["bench", "env", "--device", "cpu", "--worlds", "2", "--robots", "2", "--solver", solver,
                 "--action-noise-correlation", "0.9", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    (row,) = data["rows"]
    assert row["robot_count"] == 2 and row["solver"] == json.loads(solver) and row["sane"] and row["physics_ms"] > 0
    assert row["action_noise_correlation"] == 0.9
    assert data["commit"] == git_commit() and data["software"]["warp-lang"] == version("warp-lang")
    assert row["settle_steps"] > 0 and row["full_graph_ms"] > 0
    assert row["training_over_settled"] == pytest.approx(row["full_graph_noisy_ms"] / row["full_graph_ms"])
    for condition in ("settled", "training", "carry", "carry_training"):
        assert row[f"solver_iterations_worst_{condition}"] >= row[f"solver_iterations_{condition}"] >= 1.0
    # The carry columns time a team holding the payload: its pads press it and the solver works harder than for
    # robots standing beside it at rest (on the CPU about 6.7 iterations a substep against 1.0).
    from decplm.checkpoints import file_sha256

    shipped = Path(__file__).resolve().parent.parent / "assets" / "policies" / "locomotion.pt"
    assert row["carry_low_level"] == f"locomotion.pt@{file_sha256(shipped)[:12]}"  # the legs, by name and hash
    assert row["carry_ms"] > 0 and row["carry_pad_force_mean"] > 10.0
    assert row["carry_pad_contact_share"] > 0.5 and row["solver_iterations_carry"] > 2.0 * row["solver_iterations_settled"]
    assert row["carry_training_over_settled"] == pytest.approx(row["carry_noisy_ms"] / row["carry_ms"])
    assert 0.0 <= row["carry_lifted_share"] <= 1.0 and row["carry_episode_time_min_s"] > 0.0
    bad_solvers = ('{"iters": 5}', '{"iterations": "5"}', '{"iterations": true}', '{"impratio": null}',
                   '{"algorithm": "gauss"}')
    for bad in bad_solvers:
        assert main(["bench", "env", "--solver", bad, "--json", str(out)]) != 0
    from decplm.sim.scene import solver_overrides

    parsed = solver_overrides('{"impratio": 10, "iterations": 5, "tolerance": 1e-5}')  # a float field's whole number is a float
    assert parsed == {"impratio": 10.0, "iterations": 5, "tolerance": 1e-5} and [type(v) for v in parsed.values()] == [float, int, float]
    assert main(["bench", "env", "--action-noise-correlation", "1.0", "--json", str(out)]) != 0
    assert main(["bench", "kernels", "--action-noise-correlation", "0.5", "--json", str(out)]) != 0
    assert main(["bench", "env", "--kernels", "shipped", "--json", str(out)]) != 0
    with pytest.raises(SystemExit):  # argparse names the choices
        main(["bench", "cold", "--kernels", "shipped,cached", "--device", "cpu", "--json", str(out)])
    assert main(["bench", "cold", "--tasks", "plm", "--device", "cpu", "--json", str(out)]) != 0
    assert main(["bench", "env", "--tasks", "eval", "--json", str(out)]) != 0


def test_cold_start_benchmark_measures_a_child_in_its_own_kernel_cache(tmp_path, monkeypatch):
    """`decplm bench cold`'s measurement: a child process with the given Warp cache reports at its first eval step,
    and leaves the cache it would otherwise use alone. (A truly cold CPU compile takes ~15 min; the cache is seeded
    here with this process's, which the env benchmark above filled, so the child mostly loads.)"""
    import shutil

    import warp as wp

    from decplm.cli import _load_benchmark, build_parser

    bench_cold = _load_benchmark("bench_cold")
    wp.init()
    default_cache = tmp_path / "default"  # the cache the child would use if it did not set its own
    default_cache.mkdir()
    monkeypatch.setenv("WARP_CACHE_PATH", str(default_cache))
    cache = tmp_path / "cache"
    parent_cache = Path(wp.config.kernel_cache_dir)  # .../<warp version>, as Warp lays out a cache
    shutil.copytree(parent_cache, cache / "warp" / parent_cache.name)
    seeded = sum(1 for _ in (cache / "warp").rglob("*.meta"))
    report = bench_cold.measure("eval", "cpu", 2, 1, cache, timeout_s=1500, kernels="compiled")
    assert not any(default_cache.iterdir())
    assert Path(report["kernel_cache_dir"]).resolve().parent == (cache / "warp").resolve()
    assert sum(1 for _ in (cache / "warp").rglob("*.meta")) >= seeded
    assert report["first_s"] > 0 and report["module_loads"] > 0 and report["module_load_s"] >= 0
    assert report["warp"] == wp.__version__ and report["argv"][:2] == ["eval", "plm"] and "--worlds" in report["argv"]
    assert report["first_env_step_s"] == pytest.approx(report["first_s"], abs=0.05)  # the eval job ends at its first env step
    # the train job ends at its first iteration's end, after its first env step (the split tells the env's start-up
    # from the rest of the iteration: the other steps and the update)
    report = bench_cold.measure("train", "cpu", 2, 2, cache, timeout_s=1500, kernels="compiled")
    assert 0 < report["first_env_step_s"] < report["first_s"] and report["argv"][:2] == ["train", "plm"]
    # Each job's command line is decplm's own: a typo here would only show on the GPU.
    for job in bench_cold.JOBS:
        build_parser().parse_args(bench_cold.job_arguments(job, "cpu", 3, 4, tmp_path))


def test_training_benchmark_reports_what_the_trainer_timed(tmp_path):
    """`decplm bench train` trains both tasks briefly and reports the trainer's own per-iteration timings."""
    import json

    from decplm.cli import main

    out = tmp_path / "train.json"
    solver = '{"impratio": 100}'  # the PLM task's solver changed for an A/B run, recorded in its rows
    # The PLM task on two payloads side by side, their simulations overlapped (each on its own stream on a GPU)
    plm = '{"training_payload": ["box", "log"], "overlap_payload_steps": true}'
    assert main(["bench", "train", "--device", "cpu", "--worlds", "4", "--solver", solver, "--plm", plm, "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [(row["task"], row["world_count"]) for row in rows] == [("locomotion", 4), ("plm", 4)]
    for row in rows:
        assert row["iterations_timed"] >= 1 and row["collection_s"] > 0 and row["update_s"] > 0
        assert abs(row["env_steps_per_s"] * row["iteration_s"] - 4 * row["steps_per_env"]) < 1e-6 * row["env_steps_per_s"] + 1e-6
        # iteration to iteration on the wall clock: the collection and the update, and what runs between them
        assert 0 < row["wall_env_steps_per_s"] <= 1.01 * row["env_steps_per_s"]  # the same iterations, each one paired
    assert rows[1]["robot_steps_per_s"] == 2 * rows[1]["env_steps_per_s"]
    assert rows[0]["phase"] is None and rows[1]["phase"] == 3  # held in phase 3 (the carry) by default
    assert rows[1]["solver_iterations_worst"] >= rows[1]["solver_iterations"] >= 1.0  # counted over its rollouts
    assert rows[1]["solver"] == {"impratio": 100.0} and "solver" not in rows[0]
    assert rows[1]["plm"] == {"training_payload": ["box", "log"], "overlap_payload_steps": True} and "plm" not in rows[0]
    assert rows[0]["low_level"] is None and rows[1]["low_level"].startswith("locomotion.pt@")  # the legs, by hash
    assert all(row["update_share"] == pytest.approx(row["update_s"] / row["iteration_s"]) for row in rows)
    for row in rows:  # one more rollout timed part by part, and the simulation's step alone
        parts = [row[f"collection_{part}_ms"] for part in ("policy", "env", "bookkeeping", "returns")]
        assert min(parts) > 0 and row["collection_env_share"] == pytest.approx(row["collection_env_ms"] / sum(parts))
        assert row["sim_step_ms"] > 0
    # The two payloads' simulations, each stepped alone: a run in parts pays each one's step
    assert "sim_step_part_ms" not in rows[0] and len(rows[1]["sim_step_part_ms"]) == 2
    assert all(part > 0 for part in rows[1]["sim_step_part_ms"])
    assert main(["bench", "train", "--device", "cpu", "--tasks", "plm,walk", "--json", str(out)]) != 0
    assert main(["bench", "train", "--device", "cpu", "--plm", '{"training_payloads": ["box"]}', "--json", str(out)]) != 0
    table = (tmp_path / "train.md").read_text()
    assert "| collection_env_share |" in table.splitlines()[0]
    header, _, walk, carry = ([cell.strip() for cell in line.split("|")] for line in table.splitlines())
    column = header.index("sim_step_part_ms")  # the PLM row's two part times, comma-separated
    assert walk[column] == "" and [float(x) for x in carry[column].split(", ")] == pytest.approx(rows[1]["sim_step_part_ms"], abs=1e-3)
    assert table.count("\n") == 4 and table.count('| {"impratio":100.0} |') == 1  # the changed solver, in the PLM row only


def test_update_benchmark_times_every_variant_the_device_has(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    out = tmp_path / "update.json"
    result = subprocess.run([sys.executable, str(root / "benchmarks" / "bench_update.py"), "--device", "cpu", "--worlds", "8",
                             "--repeats", "1", "--json", str(out)], capture_output=True, text=True, timeout=300, cwd=root)
    assert result.returncode == 0, result.stderr
    data = json.loads(out.read_text())
    assert data["device"] == "cpu" and data["samples_per_minibatch"] == 8 * 24 // 4
    assert [row["variant"] for row in data["rows"]] == ["eager", "eager_fixed_lr"]  # CUDA graphs are CUDA-only
    assert all(row["update_ms"] > 0 and row["per_minibatch_ms"] * 20 == pytest.approx(row["update_ms"], rel=1e-3, abs=0.05) for row in data["rows"])
