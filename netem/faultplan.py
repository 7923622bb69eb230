"""The scheduler's view of a fault schedule: windows in scenario ns, burst draws (pure).

:mod:`scenario.faults` defines the faults in scenario seconds and the rule of what
they do to a message (:func:`scenario.faults.dropped`); this module holds what
:class:`netem.scheduler.Scheduler` needs to apply them on its hot path: windows
in integer scenario ns (the scheduler's time), the seeded stream of a link's
burst draws, and the instants where a fault begins and ends (what the live
proxy logs).

The burst stream of a link is the fourth child of the link's seed
(``SeedSequence(seed, spawn_key=(3,))``): :class:`netem.impair.Impairment` uses
the first three for loss, jitter and duplication, so a burst never shifts the
link's own loss, jitter or duplication draws.
"""

from __future__ import annotations

import math
from typing import Iterable, NamedTuple

import numpy as np

from scenario.faults import Fault, fault_label
from netem.impair import _Block

__all__ = ["NEVER_NS", "to_ns", "inside", "burst_stream", "Boundary", "boundaries",
           "Announcements"]

#: A time no run reaches (scenario ns): the end of a window that never ends.
NEVER_NS = 2**62


def to_ns(t: float) -> int:
    """Scenario seconds -> scenario ns (``inf`` -> :data:`NEVER_NS`)."""
    return NEVER_NS if math.isinf(t) else int(round(t * 1e9))


def inside(windows: Iterable[tuple], t_ns: int) -> bool:
    """Does a window ``(a, b, ...)`` of ``windows`` hold ``a <= t_ns < b``?"""
    for w in windows:
        if w[0] <= t_ns < w[1]:
            return True
    return False


def burst_stream(seed: int) -> _Block:
    """The uniform draws of a link's loss bursts (one per message sent inside a burst)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(3,)))
    return _Block(rng.random)


class Boundary(NamedTuple):
    """Where a fault begins or ends (scenario seconds)."""

    t: float
    edge: str          # "begins" or "ends"
    fault: Fault

    @property
    def text(self) -> str:
        return f"fault {self.fault.index} {self.edge}: {fault_label(self.fault)}"


def boundaries(faults: Iterable[Fault]) -> list[Boundary]:
    """Every begin and end of ``faults`` in time order (a profile change only begins)."""
    out = []
    for f in faults:
        out.append(Boundary(f.start, "begins", f))
        if not math.isinf(f.stop):
            out.append(Boundary(f.stop, "ends", f))
    out.sort(key=_order)
    return out


class Announcements:
    """The fault boundaries still to announce, in time order (the live proxy's; pure).

    Parameters
    ----------
    faults : iterable of Fault
        The faults whose begins and ends are to be told.
    """

    def __init__(self, faults: Iterable[Fault] = ()) -> None:
        self._todo: list[Boundary] = boundaries(faults)

    def __len__(self) -> int:
        return len(self._todo)

    def add(self, fault: Fault, now: float) -> None:
        """Add a fault's boundaries at or after scenario time ``now``."""
        self._todo = sorted(self._todo + [b for b in boundaries((fault,)) if b.t >= now],
                            key=_order)

    def skip_past(self, now: float) -> list[str]:
        """Drop what is before ``now`` (a netem starting late, or restarted); returns a
        line for each fault then in effect (begun, not ended)."""
        past = [b for b in self._todo if b.t < now]
        self._todo = [b for b in self._todo if b.t >= now]
        ended = {b.fault.index for b in past if b.edge == "ends"}
        return [f"fault {b.fault.index} in effect since t = {b.t:g} s: {fault_label(b.fault)}"
                for b in past if b.edge == "begins" and b.fault.index not in ended]

    def due(self, now_ns: int) -> list[Boundary]:
        """Pop the boundaries at or before ``now_ns`` (scenario ns)."""
        k = 0
        while k < len(self._todo) and to_ns(self._todo[k].t) <= now_ns:
            k += 1
        out, self._todo = self._todo[:k], self._todo[k:]
        return out

    def next_t(self) -> float | None:
        """The scenario time of the next boundary (None: nothing left)."""
        return self._todo[0].t if self._todo else None


def _order(b: Boundary):
    return (b.t, b.edge != "ends", b.fault.index)
