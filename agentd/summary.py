"""Run summaries: tracking and observer errors per agent and phase (pure).

One schema for a live run (the monitor) and an offline simulation, so that
the two can be compared by :mod:`agentd.compare`.

The errors are the paper's output consensus error ``y_i - y_0`` and observer
error ``xi_i - x_0``, evaluated at the follower's sample time ``t`` with the
leader's state propagated exactly from the nearest leader sample ``t_k``::

    x_0(t) = expm(A_0 (t - t_k)) x_0(t_k)

which is exact for the autonomous leader, so the monitor does not need the
leader's and the followers' samples to be simultaneous.

Schema (``format = "mas-summary"``, ``version = 1``)::

    {"format", "version", "scenario", "scenario_hash", "source",
     "duration",            # latest sample time seen (scenario seconds)
     "planned_duration",    # scenario.runtime.duration
     "phases": [[start, stop], ...],
     "leader": {"samples"},
     "agents": {"<i>": {
         "samples", "unreferenced",     # follower samples with / without a leader sample
         "finite",                      # False once a non-finite or > 1e12 error was seen
         "phases": [{"start", "stop", "samples", "rms_tracking", "max_tracking",
                     "rms_observer", "max_observer"}, ...],
         "final_time", "final_tracking", "final_observer",
         "final_tracking_vector", "final_observer_vector",
         "tracking_bins": {"width", "start", "rms": [...]},   # RMS per bin of scenario time
         "delays": {"<src>": {"samples", "mean", "max",     # measured age per in-link
                              "bins": {"width", "start", "mean": [...], "max": [...]}}}}},
     "faults": [{"index", "label", "kind", "start", "stop", "duration",
                 "tracking": {"pre_level", "peak", "reconverged", "reconverged_at",
                              "reconvergence_time"},
                 "observer": {...}}, ...],      # agentd.faultsummary; [] without faults
     "counters": {name: {...}}}

Norms are Euclidean norms of the error vectors; ``rms`` is the root of the
mean squared norm over the phase's samples.  Phase ``j`` covers
``[phases[j], phases[j+1])``, the last one includes its stop.  Non-finite
numbers are written as ``null`` (strict JSON).

Length: a little over the project's ~400-line guide: the builder, the
error evaluation it needs (leader propagation, tracking errors) and the
file's validator describe one format and are kept in one place.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass
from typing import Mapping

import numpy as np
from scipy.linalg import expm

from agentd.faultsummary import BIN, ErrorBins, fault_records
from mascore.errors import ConfigError
from mascore.jsonio import to_json

FORMAT = "mas-summary"
VERSION = 1
#: Errors above this are treated as divergence (and the agent marked not finite).
DIVERGED = 1e12


@dataclass(frozen=True)
class SampleErrors:
    """Errors of one follower sample.

    Attributes
    ----------
    t : float
        Sample time (scenario seconds).
    tracking : numpy.ndarray
        ``y_i(t) - C_0 x_0(t)``, shape (q,).
    observer : numpy.ndarray
        ``xi_i(t) - x_0(t)``, shape (n,).
    """

    t: float
    tracking: np.ndarray
    observer: np.ndarray

    @property
    def tracking_norm(self) -> float:
        return float(np.linalg.norm(self.tracking))

    @property
    def observer_norm(self) -> float:
        return float(np.linalg.norm(self.observer))


class LeaderPropagator:
    """``x_0(t)`` from leader samples, propagated exactly with ``expm``.

    ``expm(A_0 d)`` is cached per distinct ``d`` (rounded to the nanosecond),
    which makes the common case of simultaneous or regularly spaced samples
    cheap.
    """

    def __init__(self, A0: np.ndarray, cache_size: int = 4096) -> None:
        self.A0 = np.asarray(A0, dtype=float)
        self._n = self.A0.shape[0]
        self._cache: dict[int, np.ndarray] = {}
        self._cache_size = cache_size

    def phi(self, d: float) -> np.ndarray:
        """``expm(A_0 d)``."""
        key = int(round(d * 1e9))
        m = self._cache.get(key)
        if m is None:
            m = np.eye(self._n) if key == 0 else expm(self.A0 * (key * 1e-9))
            if len(self._cache) >= self._cache_size:
                self._cache.clear()
            self._cache[key] = m
        return m

    def at(self, t: np.ndarray, t_leader: np.ndarray, x_leader: np.ndarray) -> np.ndarray:
        """Leader states at times ``t`` (k,) from samples ``(t_leader (m,), x_leader (m, n))``.

        Each time uses the latest leader sample at or before it (the first
        sample for times before every sample).  ``t_leader`` must be sorted.
        """
        t = np.asarray(t, dtype=float)
        tl = np.asarray(t_leader, dtype=float)
        xl = np.asarray(x_leader, dtype=float)
        if tl.size == 0:
            raise ConfigError("leader: no samples to propagate from")
        idx = np.clip(np.searchsorted(tl, t, side="right") - 1, 0, tl.size - 1)
        d = t - tl[idx]
        out = xl[idx].copy()
        keys = np.round(d * 1e9).astype(np.int64)
        nz = keys != 0
        if np.any(nz):
            for key in np.unique(keys[nz]):
                sel = keys == key
                out[sel] = xl[idx[sel]] @ self.phi(key * 1e-9).T
        return out


def tracking_errors(
    scenario,
    agent: int,
    t: np.ndarray,
    y: np.ndarray,
    xi: np.ndarray,
    t_leader: np.ndarray,
    x_leader: np.ndarray,
    propagator: LeaderPropagator | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Tracking and observer errors of a follower's sample series.

    Parameters
    ----------
    scenario : scenario.Scenario
        Gives ``A_0`` and ``C_0``.
    agent : int
        Follower id (only used in error messages).
    t : ndarray, shape (k,)
        Follower sample times.
    y, xi : ndarray, shapes (k, q) and (k, n)
        The follower's outputs and observer states.
    t_leader, x_leader : ndarray, shapes (m,) and (m, n)
        Leader samples, ``t_leader`` sorted.

    Returns
    -------
    (tracking (k, q), observer (k, n))
    """
    C0 = np.asarray(scenario.leader.C, dtype=float)
    y = np.atleast_2d(np.asarray(y, dtype=float))
    xi = np.atleast_2d(np.asarray(xi, dtype=float))
    if y.shape[1] != C0.shape[0]:
        raise ConfigError(f"agent {agent}: output has {y.shape[1]} entries, leader output {C0.shape[0]}")
    if xi.shape[1] != C0.shape[1]:
        raise ConfigError(f"agent {agent}: observer has {xi.shape[1]} entries, leader state {C0.shape[1]}")
    prop = propagator or LeaderPropagator(scenario.leader.A)
    x0 = prop.at(t, t_leader, x_leader)
    with np.errstate(all="ignore"):
        return y - x0 @ C0.T, xi - x0


def _num(v: float) -> float | None:
    """A metric: its value, or None when it is not finite (the run diverged).

    Unlike :func:`mascore.jsonio.to_json` (which writes infinity as ``"inf"``),
    a summary metric is a number or null, so that readers (``agentd compare``)
    see a diverged metric as missing, not as a string.
    """
    v = float(v)
    return v if math.isfinite(v) else None


class _Phase:
    __slots__ = ("start", "stop", "n", "ss_tr", "max_tr", "ss_obs", "max_obs")

    def __init__(self, start: float, stop: float) -> None:
        self.start, self.stop = start, stop
        self.n = 0
        self.ss_tr = self.ss_obs = 0.0
        self.max_tr = self.max_obs = 0.0

    def add(self, tr: np.ndarray, ob: np.ndarray) -> None:
        """Add squared-norm arrays of several samples."""
        if tr.size == 0:
            return
        self.n += int(tr.size)
        self.ss_tr += float(np.sum(tr))
        self.ss_obs += float(np.sum(ob))
        self.max_tr = max(self.max_tr, float(np.max(tr)))
        self.max_obs = max(self.max_obs, float(np.max(ob)))

    def as_dict(self) -> dict:
        n = self.n
        return {
            "start": self.start,
            "stop": self.stop,
            "samples": n,
            "rms_tracking": _num(math.sqrt(self.ss_tr / n)) if n else None,
            "max_tracking": _num(math.sqrt(self.max_tr)) if n else None,
            "rms_observer": _num(math.sqrt(self.ss_obs / n)) if n else None,
            "max_observer": _num(math.sqrt(self.max_obs)) if n else None,
        }


class _Agent:
    def __init__(self, phases: tuple[float, ...]) -> None:
        self.bounds = np.asarray(phases, dtype=float)
        self.phases = [_Phase(a, b) for a, b in zip(phases[:-1], phases[1:])]
        self.samples = 0
        self.unreferenced = 0
        self.finite = True
        self.final_t = -math.inf
        self.final_tr: np.ndarray | None = None
        self.final_obs: np.ndarray | None = None
        self.ages: dict[str, list[float]] = {}  # src -> [n, sum, max]
        self.age_bins: dict[str, dict[int, list[float]]] = {}  # src -> bin -> [n, sum, max]
        self.bins = ErrorBins()                  # for the faults' re-convergence
        self._bounds_list = [float(v) for v in phases]

    def add(self, t: np.ndarray, tr: np.ndarray, ob: np.ndarray) -> None:
        with np.errstate(all="ignore"):
            tr2 = np.sum(tr * tr, axis=1)
            ob2 = np.sum(ob * ob, axis=1)
        bad = ~np.isfinite(tr2) | ~np.isfinite(ob2) | (tr2 > DIVERGED**2) | (ob2 > DIVERGED**2)
        if np.any(bad):
            self.finite = False
            tr2 = np.where(np.isfinite(tr2), tr2, np.inf)
            ob2 = np.where(np.isfinite(ob2), ob2, np.inf)
        self.samples += int(t.size)
        self.bins.add(t, tr2, ob2)
        b = self.bounds
        if b.size >= 2:
            # phase index of each sample; the last phase includes its stop
            j = np.searchsorted(b, t, side="right") - 1
            j = np.where(t == b[-1], b.size - 2, j)
            for k, ph in enumerate(self.phases):
                sel = j == k
                if np.any(sel):
                    ph.add(tr2[sel], ob2[sel])
        last = int(np.argmax(t))
        if t[last] >= self.final_t:
            self.final_t = float(t[last])
            self.final_tr = np.array(tr[last], dtype=float)
            self.final_obs = np.array(ob[last], dtype=float)

    def add_one(self, t: float, tr: np.ndarray, ob: np.ndarray) -> None:
        """One sample (the monitor's path): as :meth:`add`, in scalar arithmetic."""
        tr2 = sum(v * v for v in tr.tolist())     # Python floats: inf, never a warning
        ob2 = sum(v * v for v in ob.tolist())
        if not (math.isfinite(tr2) and math.isfinite(ob2)) or tr2 > DIVERGED**2 \
                or ob2 > DIVERGED**2:
            self.add(np.array([t]), tr[None, :], ob[None, :])
            return
        self.samples += 1
        self.bins.add_one(t, tr2, ob2)
        b = self.bounds
        if b.size >= 2:
            j = bisect_right(self._bounds_list, t) - 1
            if t == self._bounds_list[-1]:
                j = b.size - 2
            if 0 <= j < len(self.phases):
                ph = self.phases[j]
                ph.n += 1
                ph.ss_tr += tr2
                ph.ss_obs += ob2
                if tr2 > ph.max_tr:
                    ph.max_tr = tr2
                if ob2 > ph.max_obs:
                    ph.max_obs = ob2
        if t >= self.final_t:
            self.final_t = t
            self.final_tr = np.array(tr, dtype=float)
            self.final_obs = np.array(ob, dtype=float)

    def add_age(self, src: str, age: float, t: float | None = None) -> None:
        """One age (the monitor's path), in scalar arithmetic; binned when ``t`` is given."""
        if not math.isfinite(age):
            return
        acc = self.ages.get(src)
        if acc is None:
            acc = self.ages[src] = [0, 0.0, -math.inf]
        acc[0] += 1
        acc[1] += age
        if age > acc[2]:
            acc[2] = age
        if t is not None and math.isfinite(t):
            bins = self.age_bins.get(src)
            if bins is None:
                bins = self.age_bins[src] = {}
            k = math.floor(t / BIN)
            b = bins.get(k)
            if b is None:
                bins[k] = [1, age, age]
            else:
                b[0] += 1
                b[1] += age
                if age > b[2]:
                    b[2] = age

    def add_ages(self, src: str, ages: np.ndarray, t: np.ndarray | None = None) -> None:
        ages = np.asarray(ages, dtype=float).ravel()
        ok = np.isfinite(ages)
        if t is not None:
            t = np.asarray(t, dtype=float).ravel()
            ok &= np.isfinite(t)
            t = t[ok]
        ages = ages[ok]
        if ages.size == 0:
            return
        acc = self.ages.setdefault(src, [0, 0.0, -math.inf])
        acc[0] += int(ages.size)
        acc[1] += float(np.sum(ages))
        acc[2] = max(acc[2], float(np.max(ages)))
        if t is not None:
            bins = self.age_bins.setdefault(src, {})
            ks = np.floor(t / BIN).astype(np.int64)
            for k in np.unique(ks).tolist():
                sel = ages[ks == k]
                b = bins.get(k)
                if b is None:
                    bins[k] = [int(sel.size), float(np.sum(sel)), float(np.max(sel))]
                else:
                    b[0] += int(sel.size)
                    b[1] += float(np.sum(sel))
                    b[2] = max(b[2], float(np.max(sel)))

    def _age_bins(self, src: str) -> dict:
        """The measured age's mean and max per bin of scenario time (a run's delay figure)."""
        bins = self.age_bins.get(src)
        if not bins:
            return {"width": BIN, "start": None, "mean": [], "max": []}
        k0, k1 = min(bins), max(bins)
        get = [bins.get(k) for k in range(k0, k1 + 1)]
        return {"width": BIN, "start": k0 * BIN,
                "mean": [_num(b[1] / b[0]) if b else None for b in get],
                "max": [_num(b[2]) if b else None for b in get]}

    def as_dict(self) -> dict:
        fin_tr = self.final_tr
        fin_obs = self.final_obs
        with np.errstate(all="ignore"):
            return self._as_dict(fin_tr, fin_obs)

    def _bins(self) -> dict:
        """The tracking error's RMS per bin of scenario time (settling times, live and
        simulated alike): ``rms[k]`` covers ``[start + k width, start + (k + 1) width)``."""
        r = self.bins.rms("tracking")
        if not r:
            return {"width": BIN, "start": None, "rms": []}
        k0, k1 = min(r), max(r)
        return {"width": BIN, "start": k0 * BIN,
                "rms": [_num(r[k]) if k in r else None for k in range(k0, k1 + 1)]}

    def _as_dict(self, fin_tr, fin_obs) -> dict:
        return {
            "samples": self.samples,
            "unreferenced": self.unreferenced,
            "finite": self.finite,
            "phases": [p.as_dict() for p in self.phases],
            "final_time": _num(self.final_t) if fin_tr is not None else None,
            "final_tracking": _num(np.linalg.norm(fin_tr)) if fin_tr is not None else None,
            "final_observer": _num(np.linalg.norm(fin_obs)) if fin_obs is not None else None,
            "final_tracking_vector": [_num(v) for v in fin_tr] if fin_tr is not None else None,
            "final_observer_vector": [_num(v) for v in fin_obs] if fin_obs is not None else None,
            "tracking_bins": self._bins(),
            "delays": {
                src: {"samples": n, "mean": _num(s / n), "max": _num(m),
                      "bins": self._age_bins(src)}
                for src, (n, s, m) in sorted(self.ages.items(), key=lambda kv: _src_key(kv[0]))
            },
        }


def _src_key(s: str):
    return (0, int(s), "") if s.isdigit() else (1, 0, s)


class SummaryBuilder:
    """Accumulates samples of one run into a summary (see the module docstring).

    Parameters
    ----------
    scenario : scenario.Scenario
        The run's scenario (leader matrices, followers, runtime phases).
    source : str
        ``"live"`` or ``"simulation"``.

    Two ways to feed it: sample by sample (:meth:`add_leader`,
    :meth:`add_follower`; the monitor) or as whole series
    (:meth:`add_leader_series`, :meth:`add_follower_series`; the simulation).
    Sample-by-sample follower errors use the latest leader sample received so
    far; series use the latest leader sample at or before each follower
    sample.  Both are exact (the leader is autonomous and linear).
    """

    def __init__(self, scenario, source: str = "simulation") -> None:
        if source not in ("live", "simulation"):
            raise ConfigError(f"source: expected 'live' or 'simulation', got {source!r}")
        self.scenario = scenario
        self.source = source
        self._C0 = np.asarray(scenario.leader.C, dtype=float)
        self._n = self._C0.shape[1]
        self._prop = LeaderPropagator(scenario.leader.A)
        phases = tuple(float(p) for p in scenario.runtime.phases)
        self.phases = phases
        self._followers = {int(f.id): f for f in scenario.followers}
        self._agents = {i: _Agent(phases) for i in self._followers}
        self._leader_t: list[float] = []
        self._leader_x: list[np.ndarray] = []
        self._leader_latest: tuple[float, np.ndarray] | None = None
        self._series: list[tuple] = []
        self._counters: dict[str, dict] = {}
        self._faults: list[dict] = []
        self._t_max = -math.inf

    # ---------------------------------------------------------------- leader
    def _check_leader(self, x0) -> np.ndarray:
        x0 = np.asarray(x0, dtype=float)
        if x0.shape[-1] != self._n:
            raise ConfigError(f"leader: state has {x0.shape[-1]} entries, expected {self._n}")
        return x0

    def add_leader(self, t: float, x0) -> None:
        """One leader sample: its state ``x0`` at scenario time ``t``."""
        x0 = self._check_leader(x0).reshape(self._n).copy()
        t = float(t)
        self._leader_t.append(t)
        self._leader_x.append(x0)
        if self._leader_latest is None or t >= self._leader_latest[0]:
            self._leader_latest = (t, x0)
        self._t_max = max(self._t_max, t)

    def add_leader_series(self, t, x0) -> None:
        """Leader samples ``t`` (k,), ``x0`` (k, n)."""
        t = np.asarray(t, dtype=float).ravel()
        x0 = self._check_leader(np.atleast_2d(x0))
        if x0.shape[0] != t.size:
            raise ConfigError(f"leader: {t.size} times but {x0.shape[0]} states")
        for tk, xk in zip(t, x0):
            self.add_leader(tk, xk)

    # ------------------------------------------------------------- followers
    def _agent(self, i: int) -> _Agent:
        try:
            return self._agents[int(i)]
        except (KeyError, ValueError, TypeError):
            raise ConfigError(f"agent: {i!r} is not a follower of scenario {self.scenario.name!r}") from None

    def add_follower(self, i: int, t: float, y, xi, ages: Mapping | None = None) -> SampleErrors | None:
        """One follower sample; returns its errors (``None`` before any leader sample).

        Parameters
        ----------
        i : int
            Follower id.
        t : float
            Sample time (scenario seconds).
        y, xi : array_like
            Output ``y_i(t)`` (q,) and observer state ``xi_i(t)`` (n,).
        ages : mapping, optional
            ``{src: age}``: measured age of the freshest sample per in-link.
        """
        ag = self._agent(i)
        t = float(t)
        self._t_max = max(self._t_max, t)
        if ages:
            for src, a in ages.items():
                ag.add_age(str(src), float(a), t)
        if self._leader_latest is None:
            ag.unreferenced += 1
            return None
        tk, xk = self._leader_latest
        x0 = self._prop.phi(t - tk) @ xk
        y = np.asarray(y, dtype=float).reshape(-1)
        xi = np.asarray(xi, dtype=float).reshape(-1)
        if y.size != self._C0.shape[0]:
            raise ConfigError(f"agent {i}: output has {y.size} entries, leader output {self._C0.shape[0]}")
        if xi.size != self._n:
            raise ConfigError(f"agent {i}: observer has {xi.size} entries, leader state {self._n}")
        with np.errstate(all="ignore"):
            tr = y - self._C0 @ x0
            ob = xi - x0
        ag.add_one(t, tr, ob)
        return SampleErrors(t, tr, ob)

    def add_follower_series(self, i: int, t, y, xi, ages: Mapping | None = None) -> None:
        """Follower samples ``t`` (k,), ``y`` (k, q), ``xi`` (k, n), ``ages {src: (k,)}``.

        Evaluated in :meth:`result` against every leader sample added by then.
        """
        ag = self._agent(i)
        t = np.asarray(t, dtype=float).ravel()
        y = np.atleast_2d(np.asarray(y, dtype=float))
        xi = np.atleast_2d(np.asarray(xi, dtype=float))
        if y.shape[0] != t.size or xi.shape[0] != t.size:
            raise ConfigError(f"agent {i}: {t.size} times, {y.shape[0]} outputs, {xi.shape[0]} observer states")
        if t.size:
            self._t_max = max(self._t_max, float(np.max(t)))
        for src, a in (ages or {}).items():
            ag.add_ages(str(src), a, t)
        self._series.append((int(i), t, y, xi))

    def set_faults(self, windows) -> None:
        """The run's fault windows (``{"index", "label", "kind", "start", "stop"}``),
        whose outage and re-convergence the summary reports (:mod:`agentd.faultsummary`)."""
        self._faults = [dict(w) for w in windows]

    def set_counters(self, name: str, counters: Mapping) -> None:
        """Attach a JSON-able dict of counters (wire rejects, netem stats, ...)."""
        self._counters[str(name)] = to_json(counters)

    # ---------------------------------------------------------------- result
    def _flush_series(self) -> None:
        if not self._series:
            return
        order = np.argsort(np.asarray(self._leader_t), kind="stable")
        tl = np.asarray(self._leader_t, dtype=float)[order]
        xl = np.asarray(self._leader_x, dtype=float).reshape(-1, self._n)[order]
        for i, t, y, xi in self._series:
            ag = self._agents[i]
            if tl.size == 0:
                ag.unreferenced += int(t.size)
                continue
            tr, ob = tracking_errors(self.scenario, i, t, y, xi, tl, xl, self._prop)
            ag.add(t, tr, ob)
        self._series.clear()

    def result(self) -> dict:
        """The summary as a JSON-able dict (see the module docstring)."""
        self._flush_series()
        return {
            "format": FORMAT,
            "version": VERSION,
            "scenario": self.scenario.name,
            "scenario_hash": getattr(self.scenario, "hash", None),
            "source": self.source,
            "duration": _num(self._t_max) if math.isfinite(self._t_max) else 0.0,
            "planned_duration": float(self.scenario.runtime.duration),
            "phases": [[a, b] for a, b in zip(self.phases[:-1], self.phases[1:])],
            "leader": {"samples": len(self._leader_t)},
            "agents": {str(i): ag.as_dict() for i, ag in sorted(self._agents.items())},
            "faults": to_json(fault_records({i: ag.bins for i, ag in self._agents.items()},
                                            self._faults)),
            "counters": dict(self._counters),
        }


def validate_summary(d) -> dict:
    """Check that ``d`` is a mas-summary v1 dict; raise :class:`ConfigError` naming the field."""
    if not isinstance(d, dict):
        raise ConfigError("summary: not a JSON object")
    if d.get("format") != FORMAT:
        raise ConfigError(f"format: expected {FORMAT!r}, got {d.get('format')!r}")
    if d.get("version") != VERSION:
        raise ConfigError(f"version: expected {VERSION}, got {d.get('version')!r}")
    for f in ("scenario", "source", "phases", "agents"):
        if f not in d:
            raise ConfigError(f"{f}: missing")
    if not isinstance(d["agents"], dict):
        raise ConfigError("agents: not an object")
    for i, ag in d["agents"].items():
        if not isinstance(ag, dict) or not isinstance(ag.get("phases"), list):
            raise ConfigError(f"agents.{i}.phases: missing or not a list")
        for k, ph in enumerate(ag["phases"]):
            if not isinstance(ph, dict) or "rms_tracking" not in ph:
                raise ConfigError(f"agents.{i}.phases[{k}]: missing rms_tracking")
    return d
