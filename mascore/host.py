"""What the host did to a run: CPU stolen by the hypervisor (Linux ``/proc/stat``).

On a virtual machine, *steal* is time a vCPU was runnable but not running
because the hypervisor gave the physical CPU to someone else.  Every
millisecond of it lands on some message's latency or some tick's lateness, and
nothing inside the guest (priorities, SCHED_FIFO) can win it back, so the
latency figures of ``netem stress`` and ``agentd run`` print it next to them.
"""

from __future__ import annotations

import math

__all__ = ["host_steal", "steal_fraction"]


def host_steal(path: str = "/proc/stat") -> tuple[int, int] | None:
    """``(steal, total)`` jiffies of the whole host so far; None where unavailable.

    Parameters
    ----------
    path : str
        The ``/proc/stat`` file (its first line, ``cpu user nice system idle
        iowait irq softirq steal ...``).
    """
    try:
        with open(path) as f:
            fields = f.readline().split()
        if not fields or fields[0] != "cpu" or len(fields) < 9:
            return None
        v = [int(x) for x in fields[1:9]]
    except (OSError, ValueError):
        return None
    return v[7], sum(v)


def steal_fraction(a: tuple[int, int] | None, b: tuple[int, int] | None) -> float:
    """Fraction of the host's CPU time stolen between two :func:`host_steal` readings.

    NaN when either reading is missing or no time passed.
    """
    if a is None or b is None or b[1] <= a[1]:
        return math.nan
    return (b[0] - a[0]) / (b[1] - a[1])
