"""Scenario time: ``t = scale * (wall - epoch)``, with the wall clock injected."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable


@dataclass(frozen=True)
class ScenarioClock:
    """Maps wall-clock nanoseconds to scenario time and back.

    Parameters
    ----------
    epoch_ns : int
        Wall-clock time (``time.time_ns()`` of the run's start) that is
        scenario time 0, shared by every process of a run.
    scale : float
        Time scale ``s >= 1``: scenario seconds per wall second.
    wall_ns : callable
        The wall clock; injected so tests can drive it.
    """

    epoch_ns: int
    scale: float = 1.0
    wall_ns: Callable[[], int] = time.time_ns

    def __post_init__(self) -> None:
        if not (self.scale >= 1.0):
            raise ValueError(f"time scale must be >= 1, got {self.scale}")

    def now_ns(self) -> int:
        """Scenario time now, in integer nanoseconds."""
        return int((self.wall_ns() - self.epoch_ns) * self.scale)

    def now(self) -> float:
        return self.now_ns() * 1e-9

    def wall_of(self, t_ns: int) -> int:
        """Wall-clock ns at which scenario time ``t_ns`` occurs."""
        return self.epoch_ns + int(t_ns / self.scale)
