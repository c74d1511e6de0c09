"""Learning curves of a run: its TensorBoard scalars as a CSV and a matplotlib figure.

``decplm plot curves RUN_DIR --png curve.png`` reads every event file of the run (a resumed run writes several;
TensorBoard's reader merges them and, with ``purge_step``, drops the steps a resume rewound), then draws one
panel per chosen tag against environment steps. The CSV beside the PNG holds the same numbers, one row per
logged step. ``decplm plot table RUN_DIR --every 25`` prints the same tags as a Markdown table of means over windows
of iterations (what a report quotes).
"""

from __future__ import annotations

import csv
from pathlib import Path

DEFAULT_TAGS = (
    "charts/episode_return",
    "charts/episode_length",
    "charts/action_std",
    "perf/steps_per_second",
)
"""Panels drawn when no tags are asked for (those the run logged; any ``episode/*`` tags are added)."""


def read_scalars(run_dir: str | Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar tag of the run as ``tag -> [(step, value), ...]`` sorted by step.

    Raises:
        FileNotFoundError: the folder holds no TensorBoard event file.
    """
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run_dir = Path(run_dir)
    if not any(run_dir.glob("events.out.tfevents.*")):
        raise FileNotFoundError(f"{run_dir}: no TensorBoard event files (is this a decplm run directory?)")
    accumulator = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    accumulator.Reload()
    return {
        tag: sorted((event.step, event.value) for event in accumulator.Scalars(tag))
        for tag in accumulator.Tags()["scalars"]
    }


def chosen_tags(scalars: dict[str, list[tuple[int, float]]], tags: list[str] | None) -> list[str]:
    """``tags`` if the run logged them all (else a KeyError naming the missing ones and what there is), or by default
    the :data:`DEFAULT_TAGS` it logged and every ``episode/*`` and ``curriculum/*`` tag (a KeyError if none)."""
    if tags:
        missing = [tag for tag in tags if tag not in scalars]
        if missing:
            raise KeyError(f"the run logged no {', '.join(missing)}; it has: {', '.join(sorted(scalars))}")
        return list(tags)
    chosen = [tag for tag in DEFAULT_TAGS if tag in scalars]
    chosen += sorted(tag for tag in scalars if tag.startswith(("episode/", "curriculum/")))
    if not chosen:
        raise KeyError(f"none of {', '.join(DEFAULT_TAGS)} was logged; pass tags explicitly")
    return chosen


def write_csv(scalars: dict[str, list[tuple[int, float]]], tags: list[str], path: str | Path) -> Path:
    """One row per step that any tag logged; an empty cell where a tag has no value at that step."""
    path = Path(path)
    by_step: dict[int, dict[str, float]] = {}
    for tag in tags:
        for step, value in scalars[tag]:
            by_step.setdefault(step, {})[tag] = value
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["step", *tags])
        for step in sorted(by_step):
            writer.writerow([step, *(by_step[step].get(tag, "") for tag in tags)])
    return path


def plot_curves(run_dir: str | Path, png_path: str | Path, tags: list[str] | None = None,
                title: str | None = None) -> tuple[Path, Path]:
    """Draw the run's curves into ``png_path`` and write their numbers beside it (same name, ``.csv``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scalars = read_scalars(run_dir)
    chosen = chosen_tags(scalars, tags)
    columns = min(3, len(chosen))
    rows = -(-len(chosen) // columns)
    figure, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 2.8 * rows), squeeze=False,
                               layout="constrained")  # constrained: the suptitle gets its own room
    for axis, tag in zip(axes.flat, chosen):
        steps, values = zip(*scalars[tag])
        axis.plot(steps, values, linewidth=1.2)
        axis.set_title(tag, fontsize=9)
        axis.set_xlabel("environment steps", fontsize=8)
        axis.tick_params(labelsize=7)
        axis.grid(alpha=0.3)
    for axis in list(axes.flat)[len(chosen):]:
        axis.set_visible(False)
    figure.suptitle(title or Path(run_dir).name, fontsize=10)
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(png_path, dpi=110)
    plt.close(figure)
    return png_path, write_csv(scalars, chosen, png_path.with_suffix(".csv"))


def window_table(scalars: dict[str, list[tuple[int, float]]], tags: list[str], every: int) -> str:
    """A Markdown table with one row per window of ``every`` iterations and one column per tag: the mean of the values
    the tag logged in that window, ``–`` where it logged none (tags measured only at some iterations, such as the
    curriculum's success shares, are averaged over the iterations that measured them).

    Iteration ``k`` is the ``k``-th distinct step any tag logged (each iteration logs at one step, its environment
    step count). The last window may be shorter than ``every``; the first column says which iterations it holds.
    """
    if every < 1:
        raise ValueError(f"every must be at least 1, got {every}")
    steps = sorted({step for tag in scalars for step, _ in scalars[tag]})
    iteration = {step: k + 1 for k, step in enumerate(steps)}
    windows = -(-len(steps) // every)
    sums = [[0.0] * len(tags) for _ in range(windows)]
    counts = [[0] * len(tags) for _ in range(windows)]
    for column, tag in enumerate(tags):
        for step, value in scalars[tag]:
            window = (iteration[step] - 1) // every
            sums[window][column] += value
            counts[window][column] += 1
    lines = ["| iterations | " + " | ".join(tags) + " |", "|---" * (len(tags) + 1) + "|"]
    for window in range(windows):
        first, last = window * every + 1, min((window + 1) * every, len(steps))
        cells = [f"{sums[window][c] / counts[window][c]:.4g}" if counts[window][c] else "–" for c in range(len(tags))]
        lines.append(f"| {first}-{last} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
