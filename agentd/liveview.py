"""The live view's stream: the few series a viewer must draw while the run lasts.

The Rerun viewer ingests at most about 10 ms of messages per frame (``re_viewer``'s
``receive_messages``), and each message is one chunk of one entity.  A viewer that
renders in software (a VM, a remote desktop, a CI screenshot, headless Chromium)
draws a frame of the run's plots in about a second, so it ingests a few chunks per
second: the full recording's 426 entities flushed every second put it minutes
behind (docs/deploy.md, "The live view").  The live stream therefore has one entity
per plot, each a vector with one instance per agent:

    live/output/<k>        component k of every agent's output (leader, followers)
    live/tracking_norm     |y_i - y_0| per follower
    live/observer_error    |xi_i - x_0| per follower

on a grid of ``hz`` rows per scenario second: an agent's first sample in each grid
interval, NaN (a gap in its line) where it sent none.  The default is 5 rows per
second, because what a frame spends is drawing, which goes with the points in the
plots' window.  The stream goes to its own server, which the live viewer reads; the
recording (``recording.rrd``) keeps every series at full rate.  :class:`LiveRows` is
the pure part: samples in, rows out.
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence

#: Rows per scenario second of the live series.
LIVE_HZ = 5.0
#: Grid intervals a row waits for late agents before it is sent.
SETTLE = 2


def live_entities(q: int) -> list[str]:
    """The live stream's entities for outputs of ``q`` components."""
    return [*(f"live/output/{k}" for k in range(q)), "live/tracking_norm", "live/observer_error"]


class LiveRows:
    """Per-agent samples bucketed on a grid of ``hz`` rows per scenario second.

    Parameters
    ----------
    agents : sequence of int
        Every agent, leader first (the instances of ``live/output/<k>``).
    followers : sequence of int
        The followers (the instances of the error norms).
    q : int
        Output components.
    hz : float
        Grid rows per scenario second.
    """

    def __init__(self, agents: Sequence[int], followers: Sequence[int], q: int,
                 hz: float = LIVE_HZ) -> None:
        if not hz > 0:
            raise ValueError(f"hz: must be > 0, got {hz}")
        self.agents = tuple(agents)
        self.followers = tuple(followers)
        self.q = q
        self.hz = hz
        self._ai = {a: k for k, a in enumerate(self.agents)}
        self._fi = {f: k for k, f in enumerate(self.followers)}
        self._rows: dict[int, dict] = {}      # grid index -> {"y": [[...]], "e": [...], "o": [...]}
        self._newest = -1
        self._sent = -1                        # grid rows up to this one are out

    def _row(self, t: float) -> dict | None:
        g = math.floor(t * self.hz + 1e-9)
        if g <= self._sent:
            return None                        # too late: its row is out already
        r = self._rows.get(g)
        if r is None:
            nan = math.nan
            r = self._rows[g] = {"y": [[nan] * len(self.agents) for _ in range(self.q)],
                                 "e": [nan] * len(self.followers),
                                 "o": [nan] * len(self.followers)}
            self._newest = max(self._newest, g)
        return r

    def output(self, agent: int, t: float, y: Iterable[float]) -> None:
        r = self._row(t)
        k = self._ai.get(agent)
        if r is None or k is None:
            return
        for c, v in enumerate(list(y)[:self.q]):
            if math.isnan(r["y"][c][k]):
                r["y"][c][k] = float(v)

    def errors(self, follower: int, t: float, tracking: float, observer: float) -> None:
        r = self._row(t)
        k = self._fi.get(follower)
        if r is None or k is None:
            return
        if math.isnan(r["e"][k]):
            r["e"][k] = float(tracking)
            r["o"][k] = float(observer)

    def take(self, force: bool = False) -> dict[str, tuple[list[float], list[list[float]]]]:
        """The rows ready to send, per entity ``(times, rows)``: those ``SETTLE`` grid
        intervals older than the newest (all with ``force``)."""
        last = self._newest if force else self._newest - SETTLE
        ready = sorted(g for g in self._rows if g <= last)
        out: dict[str, tuple[list[float], list[list[float]]]] = {}
        if not ready:
            return out
        ts = [g / self.hz for g in ready]
        for c in range(self.q):
            out[f"live/output/{c}"] = (ts, [self._rows[g]["y"][c] for g in ready])
        if self.followers:
            out["live/tracking_norm"] = (ts, [self._rows[g]["e"] for g in ready])
            out["live/observer_error"] = (ts, [self._rows[g]["o"] for g in ready])
        for g in ready:
            del self._rows[g]
        self._sent = max(self._sent, ready[-1])
        return out
