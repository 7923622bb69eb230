"""Rerun logging of the delay proxy: per-link delay samples and counters, batched.

Per link ``netem/link/<kind>_<src>_<dst>/target_delay`` and ``.../achieved_delay``
(scenario seconds, on timeline ``scenario_time``), the counters of ``RERUN_COUNTERS`` as
one vector entity ``netem/link/<kind>_<src>_<dst>/counters`` (an instance per counter,
in that order: one entity rather than eleven, since the live viewer's cost goes with the
number of entities) and, once a message was released, ``.../release_error_p99_ms``; each
fault's begin and end as a text-log event at ``events/faults`` (:data:`FAULT_EVENTS`),
at the fault's own scenario time.
"""

from __future__ import annotations

import pathlib
import threading
import time

from mascore import rerun_api

__all__ = ["RerunSink", "RERUN_COUNTERS", "FAULT_EVENTS", "entity_name"]

#: Counters logged to Rerun, by stats key.
RERUN_COUNTERS = ("in", "out", "dropped_loss", "dropped_overflow", "malformed", "duplicated",
                  "reordered", "held", "fault_dropped", "burst_lost", "late_in")
#: Wall seconds between two sends to the recording.
FLUSH_S = 5.0
#: The entity of the faults' begin and end events.
FAULT_EVENTS = "events/faults"


def entity_name(link: str) -> str:
    """``obs/2/4`` -> ``obs_2_4`` (one Rerun path chunk per link)."""
    return link.replace("/", "_")


class RerunSink:
    """Batches per-link delay samples and counters into a Rerun recording.

    Parameters
    ----------
    app_id, recording_id : str
        The recording to join (all processes of a run share them).
    url : str, optional
        gRPC URL of a viewer/server (``rerun+http://127.0.0.1:9876/proxy``).
    save : path, optional
        Write an ``.rrd`` file instead.
    max_rate_hz : float
        Delay samples kept per link per scenario second (decimation).
    """

    def __init__(self, app_id: str, recording_id: str | None, *, url: str | None = None,
                 save: str | pathlib.Path | None = None, max_rate_hz: float = 10.0) -> None:
        self.rec = rerun_api.recording(recording_id, url=url,
                                       save=None if save is None else str(save),
                                       application_id=app_id)
        self.min_gap_ns = int(1e9 / max_rate_hz) if max_rate_hz > 0 else 0
        self._last: dict[str, int] = {}
        self._buf: dict[str, tuple[list[float], list[float], list[float]]] = {}
        self._lock = threading.Lock()
        self._flushed = time.monotonic()

    def sample(self, link: str, t_ns: int, target_s: float, achieved_s: float) -> None:
        last = self._last.get(link)
        if last is not None and t_ns - last < self.min_gap_ns:
            return
        self._last[link] = t_ns
        with self._lock:
            b = self._buf.setdefault(link, ([], [], []))
            b[0].append(t_ns * 1e-9)
            b[1].append(target_s)
            b[2].append(achieved_s)

    def flush(self, t_s: float, stats: dict[str, dict], force: bool = False) -> None:
        """Send the buffered delay samples and the counters at ``t_s``: at most every
        ``FLUSH_S`` wall seconds (each send is one chunk per entity on disk, whose schema
        costs more than its rows), or now with ``force``."""
        now = time.monotonic()
        if not force and now - self._flushed < FLUSH_S:
            return
        self._flushed = now
        with self._lock:
            buf, self._buf = self._buf, {}
        for link, (ts, tg, ac) in buf.items():
            base = f"netem/link/{entity_name(link)}"
            rerun_api.send_scalars(self.rec, f"{base}/target_delay", ts, tg)
            rerun_api.send_scalars(self.rec, f"{base}/achieved_delay", ts, ac)
        values: dict[str, float] = {}
        for link, st in stats.items():
            base = f"netem/link/{entity_name(link)}"
            rerun_api.send_scalars(self.rec, f"{base}/counters", [t_s],
                                   [[float(st[c]) for c in RERUN_COUNTERS]])
            e = st["error"]
            if e["count"]:
                values[f"{base}/release_error_p99_ms"] = e["p99_ns"] * 1e-6
        if values:
            rerun_api.log_scalars(self.rec, t_s, values)

    def event(self, t_s: float, text: str, level: str = "WARN") -> None:
        """A fault's begin or end (``text``) at scenario time ``t_s``."""
        try:
            rerun_api.log_text(self.rec, t_s, FAULT_EVENTS, text, level=level)
        except Exception:  # the viewer may have gone away; the netem log has it too
            pass

    def close(self, timeout: float = 3.0) -> None:
        """Flush for at most ``timeout`` s (a viewer that is gone must not hold the exit)."""
        try:
            self.rec.flush(timeout_sec=timeout)
        except Exception:  # the viewer may have gone away
            pass
        try:
            self.rec.disconnect()
        except Exception:
            pass
