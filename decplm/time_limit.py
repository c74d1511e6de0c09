"""A wall-clock limit on a training run: stop, with a resumable checkpoint, before a machine's time runs out.

A job on a time-limited machine (a cluster queue's wall time, a rented GPU's session) runs
``decplm train ... --time-limit SECONDS``; the trainer checks before every iteration whether one more iteration and
the checkpoint after it still fit, and if not it saves ``last.pt`` (as on SIGTERM) and returns. The next job
continues with ``--resume RUN`` at the next iteration. The estimate is :data:`SAFETY_FACTOR` times the longest of
the last :data:`RECENT_ITERATIONS` iterations plus the longest checkpoint save so far, plus :data:`SLACK`
for the way out (closing the event writer, the interpreter's exit).

Where the limit counts from: ``decplm train`` counts it from the start of the command (``decplm.cli.COMMAND_START``,
read first thing in ``main()``, so the config reading, env build, kernel compiles and graph capture all count; the
Python interpreter's own start-up and imports before ``main()``, about a second, do not). Under torchrun each
process counts from its own start. :func:`decplm.train.train` and :func:`decplm.train.plm.train_plm` count from
their call unless given ``time_limit_start``.

Times come from :func:`clock` (``time.monotonic``), read through this module so that a test can replace it.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

SAFETY_FACTOR = 1.5
"""How much longer than the longest recent iteration (and save) the next one is allowed to take."""
SLACK = 5.0
"""Seconds kept back beyond the estimate for the way out after the last checkpoint [s]."""
RECENT_ITERATIONS = 5
"""Iterations the estimate looks back over (the first, with its kernel compiles, drops out after these)."""


def clock() -> float:
    """Seconds on the monotonic clock every time limit reads [s]."""
    return time.monotonic()


@dataclass
class TimeLimit:
    """A budget of ``seconds`` from ``start`` and the timings that say whether another iteration fits in it."""

    seconds: float
    """The limit [s], counted from :attr:`start`."""
    start: float = field(default_factory=lambda: clock())
    """The :func:`clock` reading the limit counts from [s] (default: when the limit is made)."""
    iteration_times: deque[float] = field(default_factory=lambda: deque(maxlen=RECENT_ITERATIONS))
    """Wall times of this process's last iterations [s], logging and periodic saves excluded."""
    save_time: float = 0.0
    """The longest checkpoint save of this process so far [s]."""

    def __post_init__(self) -> None:
        if not self.seconds > 0:
            raise ValueError(f"a time limit must be a positive number of seconds, got {self.seconds}")

    def elapsed(self) -> float:
        """Seconds since :attr:`start` [s]."""
        return clock() - self.start

    def remaining(self) -> float:
        """Seconds left before the limit [s] (negative once past it)."""
        return self.seconds - self.elapsed()

    def reserve(self) -> float:
        """What the next iteration and the checkpoint after it are expected to take, with the margins [s]."""
        longest = max(self.iteration_times, default=0.0)
        return SAFETY_FACTOR * (longest + self.save_time) + SLACK

    def record_iteration(self, seconds: float) -> None:
        """Count one finished iteration's wall time [s]."""
        self.iteration_times.append(seconds)

    def record_save(self, seconds: float) -> None:
        """Count one checkpoint save's wall time [s]."""
        self.save_time = max(self.save_time, seconds)

    def next_iteration_fits(self) -> bool:
        """Whether one more iteration and its checkpoint end before the limit. Before this process's first
        iteration there is nothing to estimate from: it runs when more than :data:`SLACK` is left."""
        return self.remaining() > self.reserve()
