"""Offline simulation: every agent's model in virtual time, every link through netem.

The same agent code as the real-time daemon (:func:`agentd.model.build_agent`
and ``step``), driven by a virtual clock instead of the wall clock, and the
same delays: every ``obs`` and ``act`` message goes through
:class:`netem.scheduler.Scheduler` with the scenario's own profiles, ordering
policies and impairments.  Runs are bit-for-bit repeatable: the only random
streams are netem's, seeded from the scenario seed.

Timing (as the daemon sees it)
------------------------------
Tick ``k`` is at scenario time ``t_k = k dt``, ``dt = time_scale / tick_hz``
(integer nanoseconds, ``dt_ns = round(dt * 1e9)``); agents publish every
``publish_every = round(tick_hz / publish_hz)`` ticks.  At each tick, first
every message whose release time is ``<= t_k`` is delivered to its receiver's
inbox, then every agent steps (leader first, then the followers in id order)
and its outbox is offered to the scheduler with send time ``t_k``.  A message
is therefore seen at the first tick at or after its release time, and never at
the tick it was sent (a zero-delay message is seen one tick later, as by a
daemon that reads its inbox before it computes).

Transports: ``"direct"`` hands the :class:`mascore.wire.Envelope` objects over;
``"wire"`` encodes every message with :func:`mascore.wire.pack` and decodes and
validates it at the receiver with :func:`mascore.wire.decode`, exactly like the
daemon (rejections counted).  Both give identical trajectories (msgpack keeps
float64 exactly); ``direct`` is faster.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from agentd.model import build_agent
from agentd.summary import SummaryBuilder, tracking_errors
from mascore.errors import ConfigError
from netem.links import derive_seed
from netem.profiles import Sinusoid, Constant
from netem.scheduler import Scheduler
from mascore.wire import RejectCounter, decode, pack
from mascore.errors import WireError

__all__ = [
    "SimConfig", "AgentTrace", "SimResult", "simulate", "config_from_scenario",
    "with_input_delay", "without_disturbances", "with_ordering", "with_seed",
    "ConvergenceCriterion", "Verdict", "converged", "input_delay_margins",
]

TRANSPORTS = ("direct", "wire")


@dataclass(frozen=True)
class SimConfig:
    """How to run a simulation.

    Attributes
    ----------
    duration : float
        Scenario seconds to simulate (ticks ``0 .. floor(duration / dt)``).
    tick_hz, publish_hz : float
        The daemon's loop and publication rates (wall clock).
    time_scale : float
        Scenario seconds per wall second (``dt = time_scale / tick_hz``).
    transport : str
        ``"direct"`` or ``"wire"`` (see the module docstring).
    record_links : bool
        Keep every message's target and achieved delay (for the .rrd).
    run_id : str
        Run id stamped on the envelopes.
    measure : bool
        Time the model's ``step`` calls and the scheduler separately
        (``stats["simulation"]["model_s"]``, ``["scheduler_s"]``; costs about
        0.3 us per call).
    """

    duration: float = 400.0
    tick_hz: float = 200.0
    publish_hz: float = 100.0
    time_scale: float = 1.0
    transport: str = "direct"
    record_links: bool = False
    run_id: str = "sim"
    measure: bool = False

    def __post_init__(self) -> None:
        for name in ("duration", "tick_hz", "publish_hz", "time_scale"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"{name}: must be a positive number, got {v!r}")
        if self.time_scale < 1.0:
            raise ConfigError(f"time_scale: must be >= 1, got {self.time_scale!r}")
        if self.publish_hz > self.tick_hz:
            raise ConfigError(f"publish_hz: {self.publish_hz} exceeds tick_hz {self.tick_hz}")
        if self.transport not in TRANSPORTS:
            raise ConfigError(f"transport: must be one of {', '.join(TRANSPORTS)}, got {self.transport!r}")

    @property
    def dt(self) -> float:
        return self.dt_ns * 1e-9

    @property
    def dt_ns(self) -> int:
        return int(round(self.time_scale / self.tick_hz * 1e9))

    @property
    def publish_every(self) -> int:
        return max(1, int(round(self.tick_hz / self.publish_hz)))

    @property
    def ticks(self) -> int:
        """Number of ticks simulated (including tick 0)."""
        return int(math.floor(self.duration * 1e9 / self.dt_ns + 1e-9)) + 1


def config_from_scenario(scenario, **overrides) -> SimConfig:
    """The scenario's runtime section as a :class:`SimConfig` (``None`` overrides ignored)."""
    rt = scenario.runtime
    base = dict(duration=rt.duration, tick_hz=rt.tick_hz, publish_hz=rt.publish_hz)
    base.update({k: v for k, v in overrides.items() if v is not None})
    return SimConfig(**base)


@dataclass(frozen=True)
class AgentTrace:
    """An agent's telemetry: one row per publish tick.

    ``t`` (m,) and ``series[name]`` (m, len) for every telemetry vector
    (``x, y`` for the leader; ``x, y, xi, u, u_applied, age_<src>, age_act``
    for followers; an ``age_*`` row is NaN before the link's first sample).
    """

    id: int
    t: np.ndarray
    series: Mapping[str, np.ndarray]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.series[name]


@dataclass(frozen=True)
class LinkTrace:
    """Per-message delays of one link: delivery time, target and achieved delay (s)."""

    name: str
    t: np.ndarray
    target: np.ndarray
    achieved: np.ndarray


@dataclass(frozen=True)
class SimResult:
    """Everything a run produced.

    Attributes
    ----------
    scenario : design.scenario.Scenario
    config : SimConfig
    agents : dict of int to AgentTrace
        0 is the leader.
    tracking, observer : dict of int to ndarray
        Per follower ``y_i - y_0`` (m, q) and ``xi_i - x_0`` (m, n) at the
        follower's telemetry times.
    summary : dict
        The mas-summary (as the monitor writes it).
    links : dict of str to LinkTrace
        Only with ``record_links``.
    stats : dict
        netem's per-link counters, wire rejections, timing.
    wall_s : float
        Wall-clock seconds of the run (without summary and output).
    """

    scenario: object
    config: SimConfig
    agents: Mapping[int, AgentTrace]
    tracking: Mapping[int, np.ndarray]
    observer: Mapping[int, np.ndarray]
    summary: dict
    links: Mapping[str, LinkTrace] = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    wall_s: float = 0.0

    def tracking_norm(self, i: int) -> np.ndarray:
        return np.linalg.norm(self.tracking[i], axis=1)


# --------------------------------------------------------------------------
# Scenario transforms (pure; used by the reproduction and the tests)


def with_input_delay(scenario, tau_u: float | Mapping[int, float]):
    """Set the mean input delay ``tau_u`` of the ``act`` links (paper: ``tau_u_i = tau_u + ...``).

    A sinusoidal act profile keeps its amplitude and frequency and gets
    ``offset = tau_u``; a constant profile becomes ``tau_u``.  ``tau_u`` is a
    number (every follower) or ``{follower id: tau_u}`` (those followers).
    Delays are clipped at 0 by netem, so ``tau_u`` below a profile's
    amplitude clips the low part of the sinusoid.
    """
    if isinstance(tau_u, Mapping):
        per = {int(k): float(v) for k, v in tau_u.items()}
    else:
        per = {i: float(tau_u) for i in scenario.ids}
    links = []
    for lk in scenario.links:
        if lk.kind == "act" and lk.src in per:
            v = per[lk.src]
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"tau_u[{lk.src}]: must be a non-negative number, got {v!r}")
            p = lk.profile
            if isinstance(p, Sinusoid):
                p = dataclasses.replace(p, offset=v)
            elif isinstance(p, Constant):
                p = Constant(v)
            else:
                raise ConfigError(f"links act/{lk.src}/{lk.src}.profile: only constant and sin/cos "
                                  f"profiles can be shifted, got {p.kind!r}")
            lk = lk.replace(profile=p)
        links.append(lk)
    return scenario.replace(links=tuple(links))


def without_disturbances(scenario):
    """The scenario with every follower's disturbance removed."""
    return scenario.replace(followers=tuple(dataclasses.replace(f, disturbance=None)
                                            for f in scenario.followers))


def with_ordering(scenario, ordering: str):
    """Every link with ordering policy ``ordering`` (``exact`` or ``fifo``)."""
    if ordering not in ("exact", "fifo"):
        raise ConfigError(f"ordering: must be exact or fifo, got {ordering!r}")
    return scenario.replace(links=tuple(lk.replace(ordering=ordering) for lk in scenario.links))


def with_seed(scenario, seed: int):
    """The scenario with seed ``seed``; links whose seed was derived from the old one re-derive it.

    Links with an explicit seed in the file keep it.
    """
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ConfigError(f"seed: must be an integer, got {seed!r}")
    links = []
    for lk in scenario.links:
        if lk.seed == derive_seed(scenario.seed, lk.name):
            lk = lk.replace(seed=derive_seed(seed, lk.name))
        links.append(lk)
    return scenario.replace(seed=seed, links=tuple(links))


# --------------------------------------------------------------------------
# The driver


class _Msg:
    """A delivered message on the direct transport: the fields of
    :class:`mascore.wire.Envelope` that the model reads (``x`` is the sender's
    fresh outbound array, never mutated afterwards)."""

    __slots__ = ("kind", "src", "seq", "t_ns", "x")

    def __init__(self, kind: str, src: int, seq: int, t_ns: int, x) -> None:
        self.kind, self.src, self.seq, self.t_ns, self.x = kind, src, seq, t_ns, x

    @property
    def t(self) -> float:
        return self.t_ns * 1e-9


def simulate(scenario, gains, config: SimConfig | None = None) -> SimResult:
    """Run ``scenario`` with ``gains`` in virtual time.

    Parameters
    ----------
    scenario : design.scenario.Scenario
    gains : design.gains.Gains
        ``gains.agent(i)`` gives ``K1, K2`` of follower ``i``.
    config : SimConfig, optional
        Default: the scenario's runtime section.

    Returns
    -------
    SimResult
    """
    cfg = config or config_from_scenario(scenario)
    dt_ns = cfg.dt_ns
    dt = dt_ns * 1e-9
    every = cfg.publish_every
    ids = (0, *scenario.ids)
    agents = [build_agent(scenario, i, gains if i else None, dt, every) for i in ids]
    states = [a.initial_state() for a in agents]
    pos = {i: k for k, i in enumerate(ids)}

    # Links: who receives what.
    out_links: dict[tuple[str, int], list[str]] = {}
    dst_of: dict[str, int] = {}
    for lk in scenario.links:
        out_links.setdefault((lk.kind, lk.src), []).append(lk.name)
        dst_of[lk.name] = lk.dst
    rate = cfg.publish_hz / cfg.time_scale  # messages per scenario second
    sched = Scheduler(scenario.links, rate_hz=rate, horizon=cfg.duration)

    wire = cfg.transport == "wire"
    rejects = {i: RejectCounter() for i in ids}
    decoders = {}
    if wire:
        for a in agents:
            decoders[a.id] = functools.partial(
                decode, run=cfg.run_id, kinds=("obs", "act"),
                senders={s: 1 for s in (*a.in_links, a.id)}, dims=a.dims)

    inbox: list[list] = [[] for _ in ids]
    seq: dict[tuple[str, int], int] = {}
    tel_t: list[list[float]] = [[] for _ in ids]
    tel_rows: list[list[Mapping]] = [[] for _ in ids]
    rec = cfg.record_links
    link_rec: dict[str, list] = {n: [] for n in dst_of} if rec else {}
    run = cfg.run_id
    offer = sched.offer
    due = sched.due

    measure = cfg.measure
    clock = time.perf_counter
    model_s = [0.0] * len(ids)
    sched_s = 0.0
    t0 = time.perf_counter()
    n_ticks = cfg.ticks
    for k in range(n_ticks):
        t_ns = k * dt_ns
        t = t_ns * 1e-9
        if measure:
            c0 = clock()
            rels = due(t_ns)
            sched_s += clock() - c0
        else:
            rels = due(t_ns)
        if rels:
            for rel in rels:
                d = dst_of[rel.link]
                msg = rel.payload
                if wire:
                    try:
                        msg = decoders[d](msg, now_ns=t_ns)
                    except WireError as err:
                        rejects[d].reject(err)
                        continue
                    rejects[d].accepted += 1
                inbox[pos[d]].append(msg)
                if rec:
                    ts = msg.t_ns
                    link_rec[rel.link].append((t_ns, rel.release_ns - ts, t_ns - ts))
        for j, agent in enumerate(agents):
            box = inbox[j]
            if measure:
                c0 = clock()
                states[j], outbox = agent.step(t, states[j], box)
                model_s[j] += clock() - c0
            else:
                states[j], outbox = agent.step(t, states[j], box)
            if box:
                inbox[j] = []
            if not outbox:
                continue
            src = agent.id
            for ob in outbox:
                kind = ob.kind
                if kind == "tel":
                    tel_t[j].append(t)
                    tel_rows[j].append(ob.aux)
                    continue
                key = (kind, src)
                s = seq.get(key, 0)
                seq[key] = s + 1
                names = out_links.get(key)
                if not names:
                    continue
                if wire:
                    msg = pack(run, kind, src, s, t_ns, ob.x)
                else:
                    msg = _Msg(kind, src, s, t_ns, ob.x)
                if measure:
                    c0 = clock()
                    for name in names:
                        offer(name, msg, t_ns, t_ns)
                    sched_s += clock() - c0
                else:
                    for name in names:
                        offer(name, msg, t_ns, t_ns)
    wall = time.perf_counter() - t0
    timing = {"model_s": sum(model_s), "model_s_per_agent": {str(i): m for i, m in zip(ids, model_s)},
              "scheduler_s": sched_s} if measure else {}

    traces = {i: _trace(i, tel_t[pos[i]], tel_rows[pos[i]]) for i in ids}
    return _finish(scenario, cfg, traces, sched, rejects, link_rec, states, agents, wall, timing)


def _trace(i: int, ts: list[float], rows: list[Mapping]) -> AgentTrace:
    t = np.asarray(ts, dtype=float)
    names: dict[str, int] = {}
    for r in (rows[0], rows[-1]) if rows else ():
        for name, v in r.items():
            names.setdefault(name, len(v))
    series = {}
    for name, width in names.items():
        try:
            series[name] = np.array([r[name] for r in rows], dtype=float).reshape(len(rows), width)
            continue
        except (KeyError, ValueError):
            pass
        arr = np.full((len(rows), width), np.nan)  # rows without this vector (age before a sample)
        for k, r in enumerate(rows):
            v = r.get(name)
            if v is not None:
                arr[k] = v
        series[name] = arr
    return AgentTrace(i, t, series)


def _finish(scenario, cfg, traces, sched, rejects, link_rec, states, agents, wall, timing) -> SimResult:
    lead = traces[0]
    x_lead = lead.series["x"]
    sb = SummaryBuilder(scenario, source="simulation")
    sb.add_leader_series(lead.t, x_lead)
    tracking, observer = {}, {}
    for i in scenario.ids:
        tr = traces[i]
        ages = {name[4:]: tr.series[name][:, 0] for name in tr.series if name.startswith("age_")}
        sb.add_follower_series(i, tr.t, tr.series["y"], tr.series["xi"], ages=ages)
        e_tr, e_ob = tracking_errors(scenario, i, tr.t, tr.series["y"], tr.series["xi"], lead.t, x_lead)
        tracking[i], observer[i] = e_tr, e_ob
    netem_stats = sched.stats()
    for v in netem_stats.values():
        v.pop("error", None)  # release errors are a live-proxy statistic
    sb.set_counters("netem", netem_stats)
    if cfg.transport == "wire":
        sb.set_counters("wire", {str(i): c.as_dict() for i, c in rejects.items()})
    model = {}
    for a, s in zip(agents, states):
        if a.id:
            pred = getattr(a, "_predict", None)  # the model's prediction cache, if it has one
            model[str(a.id)] = {"stale": dict(s.stale), "unexpected": s.unexpected,
                                "off_grid_predictions": getattr(pred, "off_grid", None)}
    sb.set_counters("model", model)
    ticks = cfg.ticks
    sim = {"ticks": ticks, "agents": len(agents), "dt": cfg.dt, "publish_every": cfg.publish_every,
           "tick_hz": cfg.tick_hz, "publish_hz": cfg.publish_hz, "time_scale": cfg.time_scale,
           "transport": cfg.transport, "wall_s": wall,
           "agent_steps_per_s": ticks * len(agents) / wall if wall > 0 else None, **timing}
    sb.set_counters("simulation", sim)
    links = {}
    for name, rows in link_rec.items():
        a = np.asarray(rows, dtype=float).reshape(-1, 3)
        links[name] = LinkTrace(name, a[:, 0] * 1e-9, a[:, 1] * 1e-9, a[:, 2] * 1e-9)
    stats = {"netem": netem_stats, "simulation": sim, "model": model}
    if cfg.transport == "wire":
        stats["wire"] = {str(i): c.as_dict() for i, c in rejects.items()}
    return SimResult(scenario=scenario, config=cfg, agents=traces, tracking=tracking,
                     observer=observer, summary=sb.result(), links=links, stats=stats,
                     wall_s=wall)


# --------------------------------------------------------------------------
# Convergence and the largest tolerated input delay


@dataclass(frozen=True)
class ConvergenceCriterion:
    """When a run counts as converged (per follower).

    With ``E(a, b)`` the largest tracking-error norm ``||y_i - y_0||`` over
    ``[a, b]`` and ``T`` the run's end: the follower converged iff every sample
    is finite and ``E(T - window/2, T) <= threshold`` (times ``E(0, window/2)``
    when ``relative``) and the error is not growing,
    ``E(T - window/2, T) <= E(T - window, T - window/2)`` (or already below
    ``floor``).

    Attributes
    ----------
    window : float
        Scenario seconds at the end of the run that are judged.
    threshold : float
        Largest admissible error at the end.
    floor : float
        Below this the growth test is waived (numerical zero).
    relative : bool
        Threshold relative to the largest error of the first ``window/2``.
    """

    window: float = 100.0
    threshold: float = 0.05
    floor: float = 1e-6
    relative: bool = False


@dataclass(frozen=True)
class Verdict:
    """The judgement of one follower's run."""

    converged: bool
    late: float      # E(T - window/2, T)
    early: float     # E(T - window, T - window/2)
    finite: bool


def converged(result: SimResult, i: int, crit: ConvergenceCriterion = ConvergenceCriterion()) -> Verdict:
    """Judge follower ``i`` of ``result`` by ``crit`` (see :class:`ConvergenceCriterion`)."""
    t = result.agents[i].t
    e = result.tracking_norm(i)
    finite = bool(np.all(np.isfinite(e)))
    if not finite:
        return Verdict(False, math.inf, math.inf, False)
    T = float(t[-1])
    half = crit.window / 2.0
    late_sel = t >= T - half
    early_sel = (t >= T - crit.window) & ~late_sel
    late = float(np.max(e[late_sel])) if np.any(late_sel) else math.inf
    early = float(np.max(e[early_sel])) if np.any(early_sel) else math.inf
    thr = crit.threshold
    if crit.relative:
        first = t <= float(t[0]) + half
        thr = thr * float(np.max(e[first]))
    ok = late <= thr and (late <= early or late <= crit.floor)
    return Verdict(ok, late, early, True)


@dataclass(frozen=True)
class MarginResult:
    """Largest tolerated mean input delay per follower, from bisection on simulations.

    ``lo[i]`` converged, ``hi[i]`` did not (``hi[i] = inf`` if even the upper
    end of the search converged, ``lo[i] = nan`` if even the lower end
    failed).  ``runs`` simulations were needed.
    """

    lo: Mapping[int, float]
    hi: Mapping[int, float]
    runs: int
    criterion: ConvergenceCriterion
    config: SimConfig


def input_delay_margins(scenario, gains, config: SimConfig, *, lo: float = 0.0, hi: float = 8.0,
                        tol: float = 0.05, crit: ConvergenceCriterion = ConvergenceCriterion(),
                        agents: Sequence[int] | None = None) -> MarginResult:
    """Bisect the mean input delay ``tau_u`` per follower on simulated runs.

    Every follower's plant loop depends only on its own input delay (the
    observers do not depend on the plants), so one simulation tests a
    different ``tau_u`` for each follower: all followers are bisected at once,
    ``ceil(log2((hi - lo) / tol)) + 2`` runs in all.

    Parameters
    ----------
    scenario : design.scenario.Scenario
        Its act profiles keep their amplitude and frequency; the offset is
        bisected (see :func:`with_input_delay`).
    gains : design.gains.Gains
    config : SimConfig
        Rates and horizon of each run (the criterion's window must fit).
    lo, hi : float
        Search interval of ``tau_u`` (scenario seconds).
    tol : float
        Width at which the bisection stops.
    """
    ids = tuple(agents or scenario.ids)
    if config.duration < crit.window:
        raise ConfigError(f"duration: {config.duration} is shorter than the convergence window {crit.window}")
    runs = 0

    def run(tau: Mapping[int, float]) -> dict[int, bool]:
        nonlocal runs
        runs += 1
        res = simulate(with_input_delay(scenario, tau), gains, config)
        return {i: converged(res, i, crit).converged for i in ids}

    ok_hi = run({i: hi for i in ids})
    ok_lo = run({i: lo for i in ids})
    L = {i: lo for i in ids}
    H = {i: hi for i in ids}
    active = {i for i in ids if ok_lo[i] and not ok_hi[i]}
    while active and max(H[i] - L[i] for i in active) > tol:
        mid = {i: (0.5 * (L[i] + H[i]) if i in active else L[i] if ok_lo[i] else lo) for i in ids}
        ok = run(mid)
        for i in list(active):
            if ok[i]:
                L[i] = mid[i]
            else:
                H[i] = mid[i]
            if H[i] - L[i] <= tol:
                active.discard(i)
    out_lo = {i: (L[i] if ok_lo[i] else math.nan) for i in ids}
    out_hi = {i: (math.inf if ok_hi[i] else (H[i] if ok_lo[i] else lo)) for i in ids}
    return MarginResult(out_lo, out_hi, runs, crit, config)


# --------------------------------------------------------------------------
# Outputs: summary JSON, Rerun recording, PNG plots


def _stride(t: np.ndarray, hz: float | None) -> np.ndarray:
    """Indices that keep at most ``hz`` samples per scenario second (all if None)."""
    if hz is None or t.size < 2:
        return np.arange(t.size)
    step = float(np.median(np.diff(t)))
    k = max(1, int(round(1.0 / (hz * step)))) if step > 0 else 1
    return np.arange(0, t.size, k)


def write_rrd(result: SimResult, path, *, rrd_hz: float | None = 20.0,
              recording_id: str | None = None) -> str:
    """Write ``result`` as a Rerun recording (timeline ``scenario_time``, seconds).

    Entity paths as the live processes log them: ``agent/<i>/{output,state,
    observer,input}/<k>``, ``agent/<i>/link_age/<src>`` (``act`` for the input
    link), ``monitor/tracking_error/<i>/<k>``, ``monitor/tracking_norm/<i>``,
    ``monitor/observer_error/<i>`` and, with recorded links,
    ``netem/link/<kind>_<src>_<dst>/{target_delay,achieved_delay}``.
    ``rrd_hz`` thins the series to that many samples per scenario second
    (``None``: every published sample).
    """
    from mascore import rerun_api

    rid = recording_id or f"sim-{result.scenario.name}-{result.scenario.seed}"
    rec = rerun_api.recording(rid, save=str(path))

    def send(entity: str, t: np.ndarray, v: np.ndarray) -> None:
        ok = np.isfinite(v)
        if not np.any(ok):
            return
        rerun_api.send_scalars(rec, entity, t[ok], v[ok])

    names = {"y": "output", "x": "state", "xi": "observer", "u_applied": "input"}
    for i, tr in result.agents.items():
        sel = _stride(tr.t, rrd_hz)
        t = tr.t[sel]
        for key, ent in names.items():
            if key in tr.series:
                arr = tr.series[key][sel]
                for k in range(arr.shape[1]):
                    send(f"agent/{i}/{ent}/{k}", t, arr[:, k])
        for key, arr in tr.series.items():
            if key.startswith("age_"):
                send(f"agent/{i}/link_age/{key[4:]}", t, arr[sel, 0])
        if i in result.tracking:
            e = result.tracking[i][sel]
            for k in range(e.shape[1]):
                send(f"monitor/tracking_error/{i}/{k}", t, e[:, k])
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


def write_outputs(result: SimResult, out_dir, *, rrd: bool = True, plots: bool = True,
                  rrd_hz: float | None = 20.0, stem: str | None = None) -> dict[str, str]:
    """Write ``<stem>.summary.json``, ``<stem>.rrd`` and ``<stem>.tracking.png`` into ``out_dir``."""
    import json
    from pathlib import Path

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = stem or result.scenario.name
    files = {}
    p = out / f"{stem}.summary.json"
    p.write_text(json.dumps(result.summary, indent=1, allow_nan=False) + "\n")
    files["summary"] = str(p)
    if rrd:
        p = out / f"{stem}.rrd"
        write_rrd(result, p, rrd_hz=rrd_hz)
        files["rrd"] = str(p)
    if plots:
        from agentd.plots import plot_tracking

        shade = []
        for f in result.scenario.followers:
            if f.disturbance is not None:
                shade.append((f.disturbance.start, min(f.disturbance.stop, result.config.duration)))
        p = out / f"{stem}.tracking.png"
        plot_tracking(result, p, title=f"{result.scenario.name}: output tracking errors "
                      f"y_i - y_0 (simulation, {result.config.tick_hz:g} Hz ticks, "
                      f"{result.config.publish_hz:g} Hz messages)", shade=sorted(set(shade))[:1])
        files["plot"] = str(p)
    return files


# --------------------------------------------------------------------------
# Command line (argparse lives in agentd/cli.py)


def _design_gains(scenario):
    from design.api import design_scenario

    return design_scenario(scenario)


def _load_gains(path, scenario):
    from design.gains import load_gains

    return load_gains(path, scenario)


def main(scenario_path, *, gains_path=None, duration: float | None = None, out_dir=None,
         seed: int | None = None, tick_hz: float | None = None, publish_hz: float | None = None,
         time_scale: float | None = None, transport: str = "direct", rrd: bool = True,
         rrd_hz: float | None = 20.0, plots: bool = True, least_squares: bool = False,
         ordering: str | None = None, quiet: bool = False) -> int:
    """``agentd simulate``: run a scenario offline and write its outputs.

    Returns the exit code (0).  Bad input raises :class:`ConfigError` (exit 2);
    a design that cannot proceed raises the design's errors (exit 3).
    """
    from pathlib import Path

    from design.scenario import load_scenario

    scn = load_scenario(scenario_path)
    if least_squares:
        scn = scn.with_design(least_squares=True)
    if seed is not None:
        scn = with_seed(scn, seed)
    if ordering is not None:
        scn = with_ordering(scn, ordering)
    cfg = config_from_scenario(scn, duration=duration, tick_hz=tick_hz, publish_hz=publish_hz,
                               time_scale=time_scale, transport=transport, record_links=rrd)
    gains = _load_gains(gains_path, scn) if gains_path else _design_gains(scn)
    res = simulate(scn, gains, cfg)
    out = Path(out_dir) if out_dir else Path("sim-" + scn.name)
    files = write_outputs(res, out, rrd=rrd, plots=plots, rrd_hz=rrd_hz)
    if not quiet:
        sim = res.stats["simulation"]
        print(f"{scn.name}: {cfg.duration:g} s simulated in {res.wall_s:.2f} s wall "
              f"({sim['ticks']} ticks x {sim['agents']} agents, dt {cfg.dt:g} s, "
              f"publish every {cfg.publish_every} ticks)")
        for i, ag in res.summary["agents"].items():
            rms = ", ".join(f"{p['start']:g}-{p['stop']:g}: {_f(p['rms_tracking'])}" for p in ag["phases"])
            print(f"  agent {i}: rms tracking [{rms}]  final {_f(ag['final_tracking'])}"
                  + ("" if ag["finite"] else "  DIVERGED"))
        for k, v in files.items():
            print(f"  {k}: {v}")
    return 0


def _f(v) -> str:
    return "-" if v is None else f"{v:.3g}"
