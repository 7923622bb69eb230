"""Release-error statistics of the live proxy (actual minus target release time, ns).

:class:`ErrorStats` keeps a count, mean, min and max over the run and recent
percentiles; :func:`finish_stats` turns the scheduler's cheap snapshots (taken
under the proxy's lock) into the stats maps (the percentiles' sorting outside it).
"""

from __future__ import annotations

import math

__all__ = ["ErrorStats", "finish_stats"]


class ErrorStats:
    """Release error (actual minus target, ns): count, mean, max, and recent percentiles.

    Percentiles are over the last ``window`` releases (a ring buffer), so they
    follow the current load; count, mean, min and max are over the whole run.
    """

    __slots__ = ("count", "total", "min", "max", "_ring", "_i", "window")

    def __init__(self, window: int = 8192) -> None:
        self.window = window
        self.count = 0
        self.total = 0
        self.min = 0
        self.max = 0
        self._ring: list[int] = []
        self._i = 0

    def add(self, err_ns: int) -> None:
        if self.count == 0:
            self.min = self.max = err_ns
        elif err_ns > self.max:
            self.max = err_ns
        elif err_ns < self.min:
            self.min = err_ns
        self.count += 1
        self.total += err_ns
        ring = self._ring
        if len(ring) < self.window:
            ring.append(err_ns)
        else:
            ring[self._i] = err_ns
            self._i = (self._i + 1) % self.window

    def percentile(self, q: float) -> float:
        """The ``q``-th percentile (0..100) of the recent errors, ns (nan if none)."""
        if not self._ring:
            return math.nan
        s = sorted(self._ring)
        k = min(len(s) - 1, max(0, int(math.ceil(q / 100.0 * len(s))) - 1))
        return float(s[k])

    def copy(self) -> "ErrorStats":
        """A snapshot (the ring is copied, which is cheap; sorting it is not)."""
        c = ErrorStats(self.window)
        c.count, c.total, c.min, c.max = self.count, self.total, self.min, self.max
        c._ring = list(self._ring)
        c._i = self._i
        return c

    def as_dict(self) -> dict:
        n = self.count
        return {
            "count": n,
            "mean_ns": (self.total / n) if n else math.nan,
            "min_ns": self.min if n else math.nan,
            "max_ns": self.max if n else math.nan,
            "p50_ns": self.percentile(50),
            "p99_ns": self.percentile(99),
        }


def finish_stats(snap: dict[str, tuple[dict, ErrorStats]]) -> dict[str, dict]:
    """Turn :meth:`Scheduler.stats_snapshot` into the same dicts as :meth:`Scheduler.stats`."""
    out = {}
    for name, (counters, err) in snap.items():
        d = dict(counters)
        d["error"] = err.as_dict()
        out[name] = d
    return out
