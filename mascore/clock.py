"""Scenario time: ``t = scale * (wall - epoch)``, with the wall clock injected."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from mascore.errors import ConfigError
from mascore.validators import time_scale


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
        time_scale(self.scale, "scale")

    def now_ns(self) -> int:
        """Scenario time now, in integer nanoseconds."""
        return int((self.wall_ns() - self.epoch_ns) * self.scale)

    def now(self) -> float:
        return self.now_ns() * 1e-9

    def wall_of(self, t_ns: int) -> int:
        """Wall-clock ns at which scenario time ``t_ns`` occurs."""
        return self.epoch_ns + int(t_ns / self.scale)


def check_epoch(epoch_ns: int | None, epoch_file: str | None) -> None:
    """Exactly one of ``--epoch-ns`` and ``--epoch-file``; the first positive."""
    if (epoch_ns is None) == (epoch_file is None):
        raise ConfigError("--epoch-ns, --epoch-file: give exactly one of them")
    if epoch_ns is not None and epoch_ns <= 0:
        raise ConfigError(f"--epoch-ns: must be a positive wall-clock time in ns, got {epoch_ns}")
    if epoch_file is not None and not Path(epoch_file).resolve().parent.is_dir():
        raise ConfigError(f"--epoch-file: directory of {epoch_file} does not exist")


def wait_for_epoch(path: str, stop, poll: float = 0.02,
                   beat: Callable[[], None] | None = None) -> int | None:
    """Wait until ``path`` holds an epoch (integer wall ns); None if ``stop`` is set first.

    ``beat`` (e.g. :meth:`mascore.status.NodeStatus.beat`) is called on every poll.
    """
    p = Path(path)
    while not stop.is_set():
        if beat is not None:
            beat()
        try:
            text = p.read_text().strip()
        except OSError:
            text = ""
        if text:
            try:
                v = int(text)
            except ValueError:
                raise ConfigError(f"--epoch-file: {path}: expected an integer (wall ns), "
                                  f"got {text[:40]!r}") from None
            if v <= 0:
                raise ConfigError(f"--epoch-file: {path}: epoch must be positive, got {v}")
            return v
        stop.wait(poll)
    return None
