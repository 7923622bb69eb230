"""When the publisher of a ``netem stress`` run sends on which path (pure).

A run with its floor sends through both paths in turn: the bare transport
(``floor``) and the proxy (``proxy``), in alternating segments, floor first,
so that both meet the same host (a shared machine's load comes and goes in
bursts of tens to hundreds of milliseconds; two runs one after the other met
different bursts, and their p99s moved by several times between repetitions).
Each path gets ``duration`` seconds of traffic in total.  After a floor
segment the publisher pauses ``SETTLE`` seconds; after a proxy segment
``max_delay + SETTLE``, so that the proxy's last releases are out before the
floor's next segment begins.  When the delays are long (``max_delay`` above
twice the segment) there is one segment per path: the floor, then the proxy.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Segment", "segments", "warm_offset", "SETTLE"]

#: Seconds between segments beyond the proxy's largest delay.
SETTLE = 0.05


@dataclass(frozen=True)
class Segment:
    """``path`` sends during ``[start, end)``, seconds after the traffic's start."""

    path: str
    start: float
    end: float

    @property
    def length(self) -> float:
        return self.end - self.start


def segments(paths: tuple[str, ...], duration: float, segment: float,
             max_delay: float) -> tuple[Segment, ...]:
    """The publisher's schedule.

    Parameters
    ----------
    paths : tuple of str
        ``("floor", "proxy")`` for a run with its floor; one path alone is one segment.
    duration : float
        Seconds of traffic per path.
    segment : float
        The segments' target length (seconds).
    max_delay : float
        The proxy's largest delay (seconds), for the pause after its segments.

    Examples
    --------
    >>> [(s.path, s.start, s.end) for s in segments(("floor", "proxy"), 1.0, 0.5, 0.05)]
    [('floor', 0.0, 0.5), ('proxy', 0.55, 1.05), ('floor', 1.15, 1.65), ('proxy', 1.7, 2.2)]
    """
    if len(paths) == 1:
        return (Segment(paths[0], 0.0, duration),)
    pairs = 1 if max_delay > 2 * segment else max(1, round(duration / segment))
    length = duration / pairs
    out: list[Segment] = []
    t = 0.0
    for _ in range(pairs):
        for path in paths:
            out.append(Segment(path, round(t, 9), round(t + length, 9)))
            t += length + SETTLE + (max_delay if path == "proxy" else 0.0)
    return tuple(out)


def warm_offset(schedule: tuple[Segment, ...], path: str, warmup: float) -> float:
    """Seconds after the traffic's start at which ``path`` has sent for ``warmup`` seconds.

    Messages of ``path`` sent before it are left out of its error percentiles.
    """
    left = warmup
    for s in schedule:
        if s.path != path:
            continue
        if left <= s.length:
            return s.start + max(left, 0.0)
        left -= s.length
    return schedule[-1].end
