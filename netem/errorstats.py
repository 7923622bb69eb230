"""Release-error statistics of the live proxy (actual minus target release time, ns).

:class:`ErrorStats` keeps a count, mean, min and max over the run and recent
percentiles; :func:`finish_stats` turns the scheduler's cheap snapshots (taken
under the proxy's lock) into the stats maps (the percentiles' sorting outside it).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ErrorStats", "finish_stats"]


class ErrorStats:
    """Release error (actual minus target, ns): count, mean, max, and recent percentiles.

    Percentiles are over the last ``window`` releases (a ring buffer of int64),
    so they follow the current load; count, mean, min and max are over the
    whole run.  A copy (:meth:`copy`) is one array copy, and both percentiles
    of :meth:`as_dict` come from one ``numpy.partition`` (O(window)): the
    proxy's stats thread once sorted each ring twice per publication in
    Python (1 ms a sort of 8192, the GIL held throughout), which showed in the
    release error every stats period.
    """

    __slots__ = ("count", "total", "min", "max", "_ring", "_n", "_i", "window")

    def __init__(self, window: int = 8192) -> None:
        self.window = window
        self.count = 0
        self.total = 0
        self.min = 0
        self.max = 0
        self._ring = np.zeros(window, dtype=np.int64)
        self._n = 0          # filled slots
        self._i = 0          # the next slot to write

    def add(self, err_ns: int) -> None:
        if self.count == 0:
            self.min = self.max = err_ns
        elif err_ns > self.max:
            self.max = err_ns
        elif err_ns < self.min:
            self.min = err_ns
        self.count += 1
        self.total += err_ns
        i = self._i
        self._ring[i] = err_ns
        self._i = i + 1 if i + 1 < self.window else 0
        if self._n < self.window:
            self._n += 1

    def percentiles(self, qs: tuple[float, ...]) -> tuple[float, ...]:
        """The ``qs``-th percentiles (0..100) of the recent errors, ns (nan if none).

        The nearest-rank percentile: the ``ceil(q / 100 * n)``-th smallest.
        """
        n = self._n
        if not n:
            return tuple(math.nan for _ in qs)
        ks = [min(n - 1, max(0, int(math.ceil(q / 100.0 * n)) - 1)) for q in qs]
        part = np.partition(self._ring[:n], sorted(set(ks)))
        return tuple(float(part[k]) for k in ks)

    def percentile(self, q: float) -> float:
        """The ``q``-th percentile (0..100) of the recent errors, ns (nan if none)."""
        return self.percentiles((q,))[0]

    def copy(self) -> "ErrorStats":
        """A snapshot (one array copy; the partition is left to the reader)."""
        c = ErrorStats.__new__(ErrorStats)
        c.window, c.count, c.total, c.min, c.max = (self.window, self.count, self.total,
                                                    self.min, self.max)
        c._ring = self._ring.copy()
        c._n, c._i = self._n, self._i
        return c

    def as_dict(self) -> dict:
        n = self.count
        p50, p99 = self.percentiles((50, 99))
        return {
            "count": n,
            "mean_ns": (self.total / n) if n else math.nan,
            "min_ns": self.min if n else math.nan,
            "max_ns": self.max if n else math.nan,
            "p50_ns": p50,
            "p99_ns": p99,
        }


def finish_stats(snap: dict[str, tuple[dict, ErrorStats]]) -> dict[str, dict]:
    """Turn :meth:`Scheduler.stats_snapshot` into the same dicts as :meth:`Scheduler.stats`."""
    out = {}
    for name, (counters, err) in snap.items():
        d = dict(counters)
        d["error"] = err.as_dict()
        out[name] = d
    return out
