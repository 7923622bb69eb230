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
``publish_every = round(tick_hz / publish_hz)`` ticks (on the ticks ``k %
publish_every == 0``, or agent ``i`` on ``k % publish_every == i % publish_every``
with ``runtime.publication = "staggered"``).  At each tick, first
every message whose release time is ``<= t_k`` is delivered to its receiver's
inbox, then every agent steps (leader first, then the followers in id order)
and its outbox is offered to the scheduler with send time ``t_k``.  A message
is therefore seen at the first tick at or after its release time, and never at
the tick it was sent (a zero-delay message is seen one tick later, as by a
daemon that reads its inbox before it computes).

Lockstep: the followers that share a state layout are stepped together
(:mod:`agentd.lockstep`: their states are the rows of one matrix and each
tick's products one batched ``matmul`` per group, the same BLAS call per agent
as :meth:`agentd.model.Follower.step`'s), so a run gives the same bits as
stepping them one by one (``SimConfig(lockstep=False)``, which scenarios with
agent kills always use); ``tests/agentd/test_lockstep.py`` compares the two.

Kills: every ``kill`` fault of an ``agent<i>`` (:mod:`agentd.recovery`, the
live agent's rule): the agent runs the ticks before the kill, reverts to its
last checkpoint (every ``runtime.checkpoint_period``), is away until the
fault's ``down`` has passed (it publishes nothing, what is delivered to it is
lost, its telemetry has a gap), then catches up from the checkpoint with an
empty inbox and runs on.  Kills of netem or the router are netem's.

Transports: ``"direct"`` hands the :class:`mascore.wire.Envelope` objects over;
``"wire"`` encodes every message with :func:`mascore.wire.pack` and decodes and
validates it at the receiver with :func:`mascore.wire.decode`, exactly like the
daemon (rejections counted).  Both give identical trajectories (msgpack keeps
float64 exactly); ``direct`` is faster.

Related modules: the scenario transforms (``with_input_delay``, ``with_seed``,
...) are in :mod:`design.transforms`; the convergence criterion and the
input-delay bisection in :mod:`agentd.sweep`; the Rerun writer
(:func:`agentd.rrlog.write_rrd`) next to the live processes' Rerun logging;
the plots in :mod:`agentd.plots`; the ``agentd simulate`` command in
:mod:`agentd.cli`.  What is left here is the driver, its configuration and
result records, and the bundle of a run's output files.

Length: a little over the project's ~400-line guide: the driver and its
result records (SimConfig, SimResult) are one job.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np

from agentd.model import build_agent
from agentd.faultsummary import fault_windows
from agentd.recovery import Outages, agent_kills, checkpoint_every
from agentd.summary import SummaryBuilder, tracking_errors
from mascore import validators
from mascore.errors import WireError
from mascore.wire import Envelope, RejectCounter, decode, pack
from netem.scheduler import Scheduler
from netem.wiring import TimeGrid, build_wiring, time_grid

__all__ = [
    "SimConfig", "AgentTrace", "LinkTrace", "SimResult", "simulate", "config_from_scenario",
    "write_outputs",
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
    lockstep : bool
        Step the followers that share a state layout together
        (:mod:`agentd.lockstep`, the default); False steps them one by one with
        :meth:`agentd.model.Follower.step`.  Both give the same results, bit for
        bit; a scenario with agent kills always runs one by one.
    """

    duration: float = 400.0
    tick_hz: float = 200.0
    publish_hz: float = 100.0
    time_scale: float = 1.0
    transport: str = "direct"
    record_links: bool = False
    run_id: str = "sim"
    measure: bool = False
    lockstep: bool = True

    def __post_init__(self) -> None:
        validators.positive(self.duration, "duration")
        self.grid  # the rates and the time scale: one rule, netem.wiring.time_grid's
        validators.choice(self.transport, "transport", TRANSPORTS)

    @property
    def grid(self) -> TimeGrid:
        """The time grid shared with the daemon (:func:`netem.wiring.time_grid`)."""
        return time_grid(self.tick_hz, self.publish_hz, self.time_scale)

    @property
    def dt(self) -> float:
        return self.grid.dt

    @property
    def dt_ns(self) -> int:
        return self.grid.dt_ns

    @property
    def publish_every(self) -> int:
        return self.grid.publish_every

    @property
    def ticks(self) -> int:
        """Number of ticks simulated (including tick 0)."""
        return self.grid.ticks(self.duration)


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
    (``x, y`` for the leader; ``x, y, xi, u, u_applied, age_<src>, age_act,
    stale_<src>`` for followers; an ``age_*`` row is NaN before the link's
    first sample).  An agent away after a kill has no rows for those ticks.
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
    scenario : scenario.Scenario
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
# The driver


def simulate(scenario, gains, config: SimConfig | None = None, *,
             progress: Callable[[int, int], None] | None = None) -> SimResult:
    """Run ``scenario`` with ``gains`` in virtual time.

    Parameters
    ----------
    scenario : scenario.Scenario
    gains : design.gains.Gains
        ``gains.agent(i)`` gives ``K1, K2`` of follower ``i``.
    config : SimConfig, optional
        Default: the scenario's runtime section.
    progress : callable, optional
        ``progress(ticks_done, ticks)``, called about a hundred times and at the end (a
        progress bar; the simulation itself does no I/O).

    Returns
    -------
    SimResult
    """
    cfg = config or config_from_scenario(scenario)
    grid = cfg.grid
    wiring = build_wiring(cfg.run_id, scenario.links, grid)
    dt_ns = grid.dt_ns
    ids = (0, *scenario.ids)
    agents = [build_agent(scenario, i, gains if i else None, grid.dt, grid.publish_every)
              for i in ids]
    states = [a.initial_state() for a in agents]
    pos = {i: k for k, i in enumerate(ids)}

    # Links: who receives what (the same routes as the daemon's and the proxy's).
    out_links = {ks: [r.link for r in rs] for ks, rs in wiring.fanout.items()}
    dst_of = {r.link: r.dst for r in wiring.routes}
    rate = cfg.publish_hz / cfg.time_scale  # messages per scenario second
    # the scenario's faults: netem's network faults and its own (and the router's) kills
    sched = Scheduler(scenario.links, rate_hz=rate, horizon=cfg.duration,
                      grid_ns=grid.release_ns, grid_offset_ns=grid.release_offset_ns,
                      faults=getattr(scenario, "faults", ()))

    wire = cfg.transport == "wire"
    rejects = {i: RejectCounter() for i in ids}
    decoders = {}
    if wire:
        for a in agents:
            decoders[a.id] = functools.partial(
                decode, run=cfg.run_id, kinds=("obs", "act"),
                senders=wiring.senders(a.id), dims=a.dims)

    kills = agent_kills(scenario.faults, dt_ns)
    outages = Outages(kills, {a.id: a for a in agents},
                      checkpoint_every(scenario.runtime.checkpoint_period, grid.dt),
                      dt_ns) if kills else None
    away = outages.away if outages else set()
    # while the router is down the monitor receives no telemetry either: none is recorded
    blind = [f.router_window for f in scenario.faults if f.router_window is not None]
    inbox: list[list] = [[] for _ in ids]
    seq: dict[tuple[str, int], int] = {}
    tel_t: list[list[float]] = [[] for _ in ids]
    tel_rows: list[list[Mapping]] = [[] for _ in ids]
    rec = cfg.record_links
    link_rec: dict[str, list] = {n: [] for n in dst_of} if rec else {}
    run = cfg.run_id
    offer = sched.offer
    due = sched.due

    if outages is None and cfg.lockstep and len(agents) > 1:
        traces, wall, timing = _run_lockstep(
            cfg, grid, agents, states, sched, dst_of, out_links, decoders, rejects, blind,
            link_rec, progress)
        return _finish(scenario, cfg, traces, sched, rejects, link_rec, states, agents, wall,
                       timing)

    measure = cfg.measure
    clock = time.perf_counter
    model_s = [0.0] * len(ids)
    sched_s = 0.0
    t0 = time.perf_counter()
    n_ticks = grid.ticks(cfg.duration)
    report = max(1, n_ticks // 100) if progress is not None else 0
    for k in range(n_ticks):
        if report and k % report == 0:
            progress(k, n_ticks)
        t_ns = k * dt_ns
        t = t_ns * 1e-9
        if outages is not None:
            outages.begin_tick(k, states, pos)
        if measure:
            c0 = clock()
            rels = due(t_ns)
            sched_s += clock() - c0
        else:
            rels = due(t_ns)
        if rels:
            for rel in rels:
                d = dst_of[rel.link]
                if away and d in away:
                    outages.lost(d)
                    continue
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
            if away and agent.id in away:
                continue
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
                    if blind and any(a <= t < b for a, b in blind):
                        continue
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
                else:  # x: the sender's fresh outbound array, never mutated afterwards
                    msg = Envelope(run, kind, src, s, t_ns, ob.x)
                if measure:
                    c0 = clock()
                    for name in names:
                        offer(name, msg, t_ns, t_ns)
                    sched_s += clock() - c0
                else:
                    for name in names:
                        offer(name, msg, t_ns, t_ns)
    wall = time.perf_counter() - t0
    if progress is not None:
        progress(n_ticks, n_ticks)
    timing = {"model_s": sum(model_s), "model_s_per_agent": {str(i): m for i, m in zip(ids, model_s)},
              "scheduler_s": sched_s} if measure else {}

    traces = {i: _trace(i, tel_t[pos[i]], tel_rows[pos[i]]) for i in ids}
    return _finish(scenario, cfg, traces, sched, rejects, link_rec, states, agents, wall, timing,
                   outages.records if outages is not None else None)


def _run_lockstep(cfg, grid, agents, states, sched, dst_of, out_links, decoders, rejects, blind,
                  link_rec, progress):
    """The loop of :func:`simulate` with the followers stepped by layout groups
    (:class:`agentd.lockstep.Lockstep`): the same deliveries, merges, publications
    and advances, in the same order per link, so the same results bit for bit."""
    from agentd.lockstep import Lockstep, group_by_layout

    dt_ns, every = grid.dt_ns, grid.publish_every
    n_ticks = grid.ticks(cfg.duration)
    leader, followers = agents[0], agents[1:]
    fstates = states[1:]
    groups = []
    where = [None] * len(agents)            # agent index -> (group, row in the group)
    for idx in group_by_layout(followers):  # a group: one layout and one publication phase
        for ph in sorted({followers[j].publish_phase for j in idx}):
            sub = [j for j in idx if followers[j].publish_phase == ph]
            rows = max(0, (n_ticks - ph + every - 1) // every)
            grp = Lockstep([followers[j] for j in sub], [fstates[j] for j in sub], dt_ns,
                           n_ticks, rows)
            grp.phase = ph
            for b, j in enumerate(sub):
                where[j + 1] = (grp, b)
            groups.append(grp)
    by_phase = [[g for g in groups if g.phase == ph] for ph in range(every)]
    pos = {a.id: j for j, a in enumerate(agents)}
    slot = {name: pos[d] for name, d in dst_of.items()}     # link -> receiver's index
    wire = cfg.transport == "wire"
    rec = cfg.record_links
    run = cfg.run_id
    offer, due = sched.offer, sched.due
    inbox: list[list] = [[] for _ in agents]
    lead_seq = 0
    lead_t: list[float] = []
    lead_rows: list[Mapping] = []
    tel_t: list[list[float]] = [[] for _ in range(every)]    # per publication phase
    keep: list[list[bool]] = [[] for _ in range(every)]
    # per phase, per follower publishing on it (in id order):
    # (its index, agent id, obs links, act links, group, row in group)
    pubs: list[list[tuple]] = [[] for _ in range(every)]
    for j, a in enumerate(agents):
        if j:
            grp, b = where[j]
            pubs[a.publish_phase].append(
                (j - 1, a.id, out_links.get(("obs", a.id)), out_links.get(("act", a.id)), grp, b))
    lead_obs = out_links.get(("obs", 0))
    seq_obs = [0] * (len(agents) - 1)
    seq_act = [0] * (len(agents) - 1)
    measure = cfg.measure
    clock = time.perf_counter
    model_s = [0.0] * len(agents)
    sched_s = 0.0
    report = max(1, n_ticks // 100) if progress is not None else 0
    t0 = time.perf_counter()
    for k in range(n_ticks):
        if report and k % report == 0:
            progress(k, n_ticks)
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
                msg = rel.payload
                if wire:
                    d = dst_of[rel.link]
                    try:
                        msg = decoders[d](msg, now_ns=t_ns)
                    except WireError as err:
                        rejects[d].reject(err)
                        continue
                    rejects[d].accepted += 1
                j = slot[rel.link]
                if j:
                    if measure:
                        c0 = clock()
                    grp, b = where[j]
                    grp.merge(b, t, k, msg)
                    if measure:
                        model_s[j] += clock() - c0
                else:
                    inbox[0].append(msg)
                if rec:
                    ts = msg.t_ns
                    link_rec[rel.link].append((t_ns, rel.release_ns - ts, t_ns - ts))
        # the leader steps first, as in the agent-by-agent loop
        if measure:
            c0 = clock()
        lbox = inbox[0]
        states[0], lout = leader.step(t, states[0], lbox)
        if lbox:
            inbox[0] = []
        if measure:
            model_s[0] += clock() - c0
        ph = k % every
        if lout or pubs[ph]:
            if measure:
                c0 = clock()
            vecs = {}                                # group -> (xi rows, u rows) of this tick
            for grp in by_phase[ph]:
                row = grp.publish(k)
                vecs[id(grp)] = (list(grp.XH[row, :, grp.lay.xi_at:grp.lay.W_at]),
                                 list(grp.UH[row]))
            if measure:
                dtg = clock() - c0
                for j in range(1, len(agents)):
                    model_s[j] += dtg / (len(agents) - 1)
            kept = not (blind and any(a <= t < b for a, b in blind))
            if pubs[ph]:
                keep[ph].append(kept)
                if kept:
                    tel_t[ph].append(t)
            # offers: leader, then followers in id order (their order in the agent loop)
            if measure:
                c0 = clock()
            for ob in lout:
                if ob.kind == "tel":
                    if kept:
                        lead_t.append(t)
                        lead_rows.append(ob.aux)
                    continue
                sq = lead_seq                    # the leader publishes obs only
                lead_seq += 1
                if lead_obs:
                    msg = pack(run, ob.kind, 0, sq, t_ns, ob.x) if wire else \
                        Envelope(run, ob.kind, 0, sq, t_ns, ob.x)
                    for name in lead_obs:
                        offer(name, msg, t_ns, t_ns)
            for f, src, obs_names, act_names, grp, b in pubs[ph]:
                xis, us = vecs[id(grp)]
                sq = seq_obs[f]
                seq_obs[f] = sq + 1
                if obs_names:
                    xi = xis[b]
                    msg = pack(run, "obs", src, sq, t_ns, xi) if wire else \
                        Envelope(run, "obs", src, sq, t_ns, xi)
                    for name in obs_names:
                        offer(name, msg, t_ns, t_ns)
                sq = seq_act[f]
                seq_act[f] = sq + 1
                if act_names:
                    u = us[b]
                    msg = pack(run, "act", src, sq, t_ns, u) if wire else \
                        Envelope(run, "act", src, sq, t_ns, u)
                    for name in act_names:
                        offer(name, msg, t_ns, t_ns)
            if measure:
                sched_s += clock() - c0
        if measure:
            c0 = clock()
        if k == n_ticks - 1:
            for grp in groups:
                grp.keep_last()
        for grp in groups:
            grp.advance(k, t)
        if measure:
            dtg = clock() - c0
            for j in range(1, len(agents)):
                model_s[j] += dtg / (len(agents) - 1)
    wall = time.perf_counter() - t0
    for grp in groups:
        grp.finish(n_ticks, 0.0 if n_ticks else None)
    if progress is not None:
        progress(n_ticks, n_ticks)
    ids = [a.id for a in agents]
    timing = {"model_s": sum(model_s), "model_s_per_agent": {str(i): m for i, m in zip(ids, model_s)},
              "scheduler_s": sched_s} if measure else {}
    traces = {0: _trace(0, lead_t, lead_rows)}
    for grp in groups:
        t_arr = np.asarray(tel_t[grp.phase], dtype=float)
        keep_arr = np.asarray(keep[grp.phase], dtype=bool)
        for a, ser in zip(grp.agents, grp.traces(t_arr, keep_arr)):
            traces[a.id] = AgentTrace(a.id, t_arr.copy() if ser else np.asarray([], float), ser)
    return {i: traces[i] for i in ids}, wall, timing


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


def _finish(scenario, cfg, traces, sched, rejects, link_rec, states, agents, wall, timing,
            kills=None) -> SimResult:
    lead = traces[0]
    x_lead = lead.series["x"]
    summary = SummaryBuilder(scenario, source="simulation")
    summary.set_faults(fault_windows(scenario.faults))
    summary.add_leader_series(lead.t, x_lead)
    tracking, observer = {}, {}
    for i in scenario.ids:
        tr = traces[i]
        ages = {name[4:]: tr.series[name][:, 0] for name in tr.series if name.startswith("age_")}
        summary.add_follower_series(i, tr.t, tr.series["y"], tr.series["xi"], ages=ages)
        e_tr, e_ob = tracking_errors(scenario, i, tr.t, tr.series["y"], tr.series["xi"], lead.t, x_lead)
        tracking[i], observer[i] = e_tr, e_ob
    netem_stats = sched.stats()
    for v in netem_stats.values():
        v.pop("error", None)  # release errors are a live-proxy statistic
    summary.set_counters("netem", netem_stats)
    if cfg.transport == "wire":
        summary.set_counters("wire", {str(i): c.as_dict() for i, c in rejects.items()})
    model = {}
    for a, s in zip(agents, states):
        if a.id:
            model[str(a.id)] = {"stale": dict(s.stale), "unexpected": s.unexpected,
                                "off_grid_predictions": a.off_grid_predictions,
                                "stale_ticks": {f"obs_{src}": n for src, n in
                                                zip(a.in_links, s.stale_ticks)}}
    summary.set_counters("model", model)
    ticks = cfg.ticks
    sim = {"ticks": ticks, "agents": len(agents), "dt": cfg.dt, "publish_every": cfg.publish_every,
           "tick_hz": cfg.tick_hz, "publish_hz": cfg.publish_hz, "time_scale": cfg.time_scale,
           "transport": cfg.transport, "wall_s": wall,
           "agent_steps_per_s": ticks * len(agents) / wall if wall > 0 else None, **timing}
    summary.set_counters("simulation", sim)
    links = {}
    for name, rows in link_rec.items():
        a = np.asarray(rows, dtype=float).reshape(-1, 3)
        links[name] = LinkTrace(name, a[:, 0] * 1e-9, a[:, 1] * 1e-9, a[:, 2] * 1e-9)
    stats = {"netem": netem_stats, "simulation": sim, "model": model}
    if kills is not None:
        summary.set_counters("kills", kills)
        stats["kills"] = kills
    if cfg.transport == "wire":
        stats["wire"] = {str(i): c.as_dict() for i, c in rejects.items()}
    return SimResult(scenario=scenario, config=cfg, agents=traces, tracking=tracking,
                     observer=observer, summary=summary.result(), links=links, stats=stats,
                     wall_s=wall)


# --------------------------------------------------------------------------
# Outputs: summary JSON, Rerun recording (agentd.rrlog), PNG plots (agentd.plots)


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
        from agentd.rrlog import write_rrd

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
