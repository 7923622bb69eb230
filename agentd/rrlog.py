"""Rerun logging shared by the daemon, the monitor and the offline simulation.

Every process of a run writes into one recording: it opens a
:class:`rerun.RecordingStream` with application id ``"mas"`` and the run's
recording id, then streams to a viewer or sink (``--rerun-url``, gRPC) or
saves a file (``--rerun-save``).  Time is the ``scenario_time`` timeline
(scenario seconds).  Entity paths (see ``docs/agentd.md``)::

    agent/<i>/output/<k>   agent/<i>/state   agent/<i>/observer
    agent/<i>/input    agent/<i>/applied_input
    agent/<i>/link_age/<src>   agent/<i>/link_stale   agent/<i>/tick_lateness_ms
    monitor/tracking_error/<i>   monitor/tracking_norm/<i>   monitor/observer_error/<i>

A vector (a state, an input, a tracking error) is one entity with one
instance per component, not an entity per component: the live viewer's cost
goes with the number of entities it ingests (one chunk per entity and flush)
far more than with their rows (docs/deploy.md, "The live view").  An output
keeps an entity per component, ``output/<k>``, because the consensus plots put
component ``k`` of every agent together.

Samples are batched: :class:`ScalarBatch` collects ``(path, t, value)`` (a
float, or a tuple for a vector entity) and sends one column per entity path
(``send_columns``), which costs far less per sample than ``log``.  :class:`BackgroundLogger` does that on its own
thread so that a control loop only appends to a list.

:func:`write_rrd` writes a finished offline run (:mod:`agentd.simulate`) as
one recording, with the same entity paths.

Importing this module does not import Rerun; :func:`open_recording` and
:func:`write_rrd` do.
"""

from __future__ import annotations

import os
import threading
import time
from typing import Iterable, Mapping, Sequence

import numpy as np

from mascore import rerun_api

TIMELINE = rerun_api.TIMELINE
APPLICATION_ID = rerun_api.APPLICATION_ID


def open_recording(recording_id: str | None, url: str | None = None, save: str | None = None,
                   application_id: str = APPLICATION_ID):
    """A Rerun recording stream connected to ``url`` or saving to ``save``.

    Returns ``None`` when neither is given (logging off).
    """
    if url is None and save is None:
        return None
    return rerun_api.recording(recording_id, url=url, save=save, application_id=application_id)


def vector_entries(prefix: str, values) -> list[tuple[str, float]]:
    """``[(prefix/0, v0), (prefix/1, v1), ...]``."""
    return [(f"{prefix}/{k}", float(v)) for k, v in enumerate(np.ravel(values))]


class ScalarBatch:
    """Scalar samples per entity path, sent as columns by :meth:`flush`.

    A path's values are floats (one series) or tuples of one length (a vector entity,
    a series per component); a row whose length differs from the path's first is
    dropped and counted in :attr:`dropped`.
    """

    def __init__(self) -> None:
        self._data: dict[str, tuple[list[float], list]] = {}
        self.samples = 0
        self.dropped = 0

    def add(self, path: str, t: float, value) -> None:
        ts, vs = self._data.setdefault(path, ([], []))
        width = len(value) if isinstance(value, tuple) else None
        if vs and width != (len(vs[0]) if isinstance(vs[0], tuple) else None):
            self.dropped += 1
            return
        ts.append(t)
        vs.append(value)
        self.samples += 1 if width is None else width

    def add_entries(self, t: float, entries: Iterable[tuple[str, object]]) -> None:
        for path, v in entries:
            self.add(path, t, v)

    def add_vector(self, path: str, t: float, values) -> None:
        """One row of the vector entity ``path``."""
        self.add(path, t, tuple(float(v) for v in np.ravel(values)))

    def __len__(self) -> int:
        return self.samples

    def flush(self, rec, progress=None) -> int:
        """Send everything collected to ``rec`` (a RecordingStream); returns the count.
        ``progress()`` is called after each entity (the caller's heartbeat)."""
        if not self._data:
            return 0
        n = self.samples
        for path, (ts, vs) in self._data.items():
            rerun_api.send_scalars(rec, path, ts, vs)
            if progress is not None:
                progress()
        self._data = {}
        self.samples = 0
        return n


class BackgroundLogger:
    """Sends records to Rerun from its own thread; :meth:`submit` never blocks.

    Parameters
    ----------
    rec : rerun.RecordingStream
        Where to send.
    interval : float
        Wall seconds between flushes.
    max_pending : int
        Records held at most; beyond that :meth:`submit` drops (and counts).
    """

    def __init__(self, rec, interval: float = 1.0, max_pending: int = 100000) -> None:
        self.rec = rec
        self.interval = interval
        self.max_pending = max_pending
        self._lock = threading.Lock()
        self._pending: list[tuple[float, Sequence[tuple[str, float]]]] = []
        self._stop = threading.Event()
        self.submitted = 0
        self.dropped = 0
        self.sent_samples = 0
        self.thread_seconds = 0.0        # CPU-thread time spent converting and sending
        self.flushes = 0
        self._thread = threading.Thread(target=self._run, name="rerun-log", daemon=True)
        self._thread.start()

    def submit(self, t: float, entries) -> bool:
        """Queue one record: ``entries`` is a sequence of ``(path, value)`` or a
        callable returning one (called on the logging thread, so the caller pays
        only for the append)."""
        with self._lock:
            if len(self._pending) >= self.max_pending:
                self.dropped += 1
                return False
            self._pending.append((t, entries))
            self.submitted += 1
        return True

    def _drain(self) -> None:
        with self._lock:
            batch, self._pending = self._pending, []
        if not batch:
            return
        c0 = time.thread_time()
        sb = ScalarBatch()
        for t, entries in batch:
            sb.add_entries(t, entries() if callable(entries) else entries)
        self.sent_samples += sb.flush(self.rec)
        self.flushes += 1
        self.thread_seconds += time.thread_time() - c0

    def _run(self) -> None:
        try:      # never compete with a real-time control loop that started this thread
            if os.sched_getscheduler(0) != os.SCHED_OTHER:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except (AttributeError, OSError):
            pass
        while not self._stop.wait(self.interval):
            try:
                self._drain()
            except Exception:          # a logging failure must never stop the agent
                self.dropped += 1

    def close(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._thread.join(timeout)
        try:
            self._drain()
            self.rec.flush(timeout_sec=timeout)
        except Exception:
            pass

    def stats(self) -> dict:
        return {
            "records": self.submitted, "dropped": self.dropped, "samples": self.sent_samples,
            "flushes": self.flushes, "thread_seconds": self.thread_seconds,
            "thread_us_per_record": (1e6 * self.thread_seconds / self.submitted
                                     if self.submitted else 0.0),
        }


def agent_entries(i: int, aux: Mapping[str, np.ndarray], lateness_ms: float | None = None
                  ) -> list[tuple[str, object]]:
    """Entity-path entries of one agent telemetry sample (``tel`` aux): the output one
    entity per component, the other vectors one entity each (tuples), each in-link's
    age its own entity (the Delays tab plots it beside its link), the stale flags one
    vector in the order of their sources."""
    out: list[tuple[str, object]] = []
    base = f"agent/{i}"
    y = aux.get("y")
    if y is not None:
        out.extend(vector_entries(f"{base}/output", y))
    for key, name in VECTORS:
        v = aux.get(key)
        if v is not None:
            out.append((f"{base}/{name}", tuple(float(x) for x in np.ravel(v))))
    stale = []
    for key, v in aux.items():
        if key.startswith("age_"):
            out.append((f"{base}/link_age/{key[4:]}", float(np.ravel(v)[0])))
        elif key.startswith("stale_"):
            stale.append((key[6:], float(np.ravel(v)[0])))
    if stale:
        out.append((f"{base}/link_stale", tuple(v for _, v in sorted(stale, key=_src_order))))
    if lateness_ms is not None:
        out.append((f"{base}/tick_lateness_ms", float(lateness_ms)))
    return out


#: ``(telemetry key, entity)`` of the vectors logged as one entity each.
VECTORS = (("x", "state"), ("xi", "observer"), ("u", "input"), ("u_applied", "applied_input"))


def _src_order(item: tuple[str, float]):
    src = item[0]
    return (0, int(src), "") if src.isdigit() else (1, 0, src)


def stale_sources(srcs: Iterable[str]) -> list[str]:
    """The order of the instances of ``agent/<i>/link_stale``: numeric sources first."""
    return [s for s, _ in sorted(((s, 0.0) for s in srcs), key=_src_order)]


# --------------------------------------------------------------------------
# A finished offline run as a recording


def _stride(t: np.ndarray, hz: float | None) -> np.ndarray:
    """Indices that keep at most ``hz`` samples per scenario second (all if None)."""
    if hz is None or t.size < 2:
        return np.arange(t.size)
    step = float(np.median(np.diff(t)))
    k = max(1, int(round(1.0 / (hz * step)))) if step > 0 else 1
    return np.arange(0, t.size, k)


def write_rrd(result, path, *, rrd_hz: float | None = 20.0,
              recording_id: str | None = None) -> str:
    """Write ``result`` as a Rerun recording (timeline ``scenario_time``, seconds).

    Entity paths as the live processes log them: ``agent/<i>/output/<k>``,
    ``agent/<i>/{state,observer,input,applied_input}`` (vectors),
    ``agent/<i>/link_age/<src>`` (``act`` for the input link),
    ``agent/<i>/link_stale`` (per in-link 1 while its sample is stale),
    ``monitor/tracking_error/<i>`` (a vector), ``monitor/tracking_norm/<i>``,
    ``monitor/observer_error/<i>`` and, with recorded links,
    ``netem/link/<kind>_<src>_<dst>/{target_delay,achieved_delay}``.
    ``rrd_hz`` thins the series to that many samples per scenario second
    (``None``: every published sample).

    Parameters
    ----------
    result : agentd.simulate.SimResult
        The run.
    path : str or path-like
        The ``.rrd`` file to write.
    rrd_hz : float or None
        Samples per scenario second kept (``None``: all).
    recording_id : str, optional
        Default ``sim-<scenario name>-<seed>``.

    Returns
    -------
    str
        The recording id.
    """
    rid = recording_id or f"sim-{result.scenario.name}-{result.scenario.seed}"
    rec = rerun_api.recording(rid, save=str(path))

    def send(entity: str, t: np.ndarray, v: np.ndarray) -> None:
        ok = np.isfinite(v)
        if not np.any(ok):
            return
        rerun_api.send_scalars(rec, entity, t[ok], v[ok])

    def send_vector(entity: str, t: np.ndarray, v: np.ndarray) -> None:
        ok = np.all(np.isfinite(v), axis=1)
        if np.any(ok):
            rerun_api.send_scalars(rec, entity, t[ok], v[ok])

    for i, tr in result.agents.items():
        sel = _stride(tr.t, rrd_hz)
        t = tr.t[sel]
        if "y" in tr.series:
            arr = tr.series["y"][sel]
            for k in range(arr.shape[1]):
                send(f"agent/{i}/output/{k}", t, arr[:, k])
        for key, ent in VECTORS:
            if key in tr.series:
                send_vector(f"agent/{i}/{ent}", t, tr.series[key][sel])
        stale = []
        for key, arr in tr.series.items():
            if key.startswith("age_"):
                send(f"agent/{i}/link_age/{key[4:]}", t, arr[sel, 0])
            elif key.startswith("stale_"):
                stale.append((key[6:], arr[sel, 0]))
        if stale:
            stale.sort(key=lambda kv: _src_order((kv[0], 0.0)))
            send_vector(f"agent/{i}/link_stale", t, np.stack([v for _, v in stale], axis=1))
        if i in result.tracking:
            e = result.tracking[i][sel]
            send_vector(f"monitor/tracking_error/{i}", t, e)
            with np.errstate(all="ignore"):
                send(f"monitor/tracking_norm/{i}", t, np.linalg.norm(e, axis=1))
                send(f"monitor/observer_error/{i}", t, np.linalg.norm(result.observer[i][sel], axis=1))
    for name, lt in result.links.items():
        ent = "netem/link/" + name.replace("/", "_")
        sel = _stride(lt.t, rrd_hz) if lt.t.size else np.arange(0)
        send(f"{ent}/target_delay", lt.t[sel], lt.target[sel])
        send(f"{ent}/achieved_delay", lt.t[sel], lt.achieved[sel])
    rec.flush()
    return rid
