"""Outage durations and re-convergence times of a run's faults (pure).

The summary (:mod:`agentd.summary`) bins every follower's squared errors by
scenario time (:data:`BIN` seconds); for one fault window ``[start, stop)``
(an outage, a partition, a loss burst, a killed process from its kill to its
return) this module reads, for the tracking error ``|y_i - y_0|`` and the
observer error ``|xi_i - x_0|``:

- the *network error* ``e(b)``: per bin, the largest over the followers of
  their RMS error in that bin;
- the *pre-fault level* ``L``: the RMS of ``e`` over ``[start - PRE, start)``;
- the *peak*: the largest ``e`` from ``start`` to the re-convergence (to the
  end of the data when it never re-converges);
- the *re-convergence time*: from ``stop`` to the first bin from which ``e``
  stays within ``2 L`` for :data:`HOLD` seconds (or to the end of the data,
  when less is left); ``None`` (``reconverged = false``) when that never
  happens, or when there is no data before the fault to set ``L``.

A live run and its simulation are measured by this same code, from the same
kind of samples (a killed agent's missing telemetry is missing in both).
"""

from __future__ import annotations

import math
from typing import Iterable, Mapping

import numpy as np

__all__ = ["BIN", "PRE", "HOLD", "ErrorBins", "fault_records", "fault_windows"]

#: Scenario seconds per bin of the error series.
BIN = 0.5
#: Scenario seconds before a fault over which its pre-fault level is taken.
PRE = 10.0
#: Scenario seconds the error must stay within twice that level to count as re-converged.
HOLD = 5.0


class ErrorBins:
    """Sums of squared tracking and observer error norms per :data:`BIN` of scenario time."""

    __slots__ = ("n", "tr", "ob")

    def __init__(self) -> None:
        self.n: dict[int, int] = {}
        self.tr: dict[int, float] = {}
        self.ob: dict[int, float] = {}

    def add(self, t: np.ndarray, tr2: np.ndarray, ob2: np.ndarray) -> None:
        """Samples at times ``t`` with squared norms ``tr2``, ``ob2`` (finite ones only)."""
        ok = np.isfinite(tr2) & np.isfinite(ob2)
        if not np.any(ok):
            return
        b = np.floor(np.asarray(t, float)[ok] / BIN).astype(np.int64)
        keys, inv = np.unique(b, return_inverse=True)
        cnt = np.bincount(inv)
        s_tr = np.bincount(inv, weights=tr2[ok])
        s_ob = np.bincount(inv, weights=ob2[ok])
        for k, key in enumerate(keys.tolist()):
            self.n[key] = self.n.get(key, 0) + int(cnt[k])
            self.tr[key] = self.tr.get(key, 0.0) + float(s_tr[k])
            self.ob[key] = self.ob.get(key, 0.0) + float(s_ob[k])

    def add_one(self, t: float, tr2: float, ob2: float) -> None:
        """One finite sample (the monitor's path), in scalar arithmetic."""
        key = math.floor(t / BIN)
        self.n[key] = self.n.get(key, 0) + 1
        self.tr[key] = self.tr.get(key, 0.0) + tr2
        self.ob[key] = self.ob.get(key, 0.0) + ob2

    def rms(self, which: str) -> dict[int, float]:
        s = self.tr if which == "tracking" else self.ob
        return {k: math.sqrt(s[k] / n) for k, n in self.n.items() if n}


def _network(bins: Iterable[ErrorBins], which: str) -> tuple[np.ndarray, np.ndarray]:
    """(bin start times, largest per-agent RMS per bin), sorted by time."""
    best: dict[int, float] = {}
    for ab in bins:
        for k, v in ab.rms(which).items():
            if v > best.get(k, -1.0):
                best[k] = v
    if not best:
        return np.zeros(0), np.zeros(0)
    keys = np.array(sorted(best))
    return keys * BIN, np.array([best[k] for k in keys.tolist()])


def _one(t: np.ndarray, e: np.ndarray, start: float, stop: float) -> dict:
    pre = e[(t >= start - PRE) & (t + BIN <= start + 1e-9)]
    after = e[t >= start]
    out = {"pre_level": None, "peak": float(np.max(after)) if after.size else None,
           "reconverged": False, "reconverged_at": None, "reconvergence_time": None}
    if pre.size == 0 or after.size == 0:
        return out
    level = float(np.sqrt(np.mean(pre * pre)))
    out["pre_level"] = level
    limit = 2.0 * level
    tail_t, tail_e = t[t >= stop - 1e-9], e[t >= stop - 1e-9]
    if tail_t.size == 0:
        return out
    ok = tail_e <= limit
    # the first bin from which every bin for HOLD seconds (or to the end) is within the limit
    bad_after = np.full(ok.size, np.inf)
    nxt = np.inf
    for k in range(ok.size - 1, -1, -1):
        if not ok[k]:
            nxt = tail_t[k]
        bad_after[k] = nxt
    for k in range(ok.size):
        if ok[k] and bad_after[k] >= tail_t[k] + HOLD - 1e-9:
            at = float(tail_t[k])
            out.update(reconverged=True, reconverged_at=at,
                       reconvergence_time=max(0.0, at - stop),
                       peak=float(np.max(e[(t >= start) & (t <= max(at, stop))])))
            break
    return out


def fault_records(agent_bins: Mapping[int, ErrorBins], windows: Iterable[Mapping]) -> list[dict]:
    """One record per fault window.

    Parameters
    ----------
    agent_bins : mapping
        ``{follower id: ErrorBins}``.
    windows : iterable of mapping
        ``{"index", "label", "kind", "start", "stop"}`` (scenario seconds;
        ``stop`` may be ``inf`` for a profile change, then measured from
        ``start``; ``None`` for a process that never came back).

    Returns
    -------
    list of dict
        The window's fields, ``duration`` (``stop - start``, None when open)
        and ``tracking`` / ``observer`` records (see the module docstring).
    """
    series = {w: _network(agent_bins.values(), w) for w in ("tracking", "observer")}
    out = []
    for w in windows:
        start = float(w["start"])
        stop = w.get("stop")
        open_ = stop is None or not math.isfinite(float(stop))
        end = start if open_ else float(stop)
        rec = {"index": w.get("index"), "label": w.get("label"), "kind": w.get("kind"),
               "start": start, "stop": None if open_ else end,
               "duration": None if open_ else end - start}
        for which, (t, e) in series.items():
            rec[which] = _one(t, e, start, end)
        out.append(rec)
    return out


def fault_windows(faults) -> list[dict]:
    """The windows of a scenario's faults (:class:`scenario.faults.Fault` records), for
    :func:`fault_records`; a kill's window is from the kill to the process's return
    (the measured one once :func:`agentd.recovery.read_executed` applied a live run's)."""
    from scenario.faults import fault_label

    return [{"index": f.index, "label": fault_label(f), "kind": f.kind, "start": f.start,
             "stop": None if f.kind == "kill" and math.isinf(f.stop) else f.stop}
            for f in faults]
