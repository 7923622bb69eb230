"""The monitor: every agent's telemetry in, tracking and observer errors out.

``agentd monitor SCENARIO --run-id ID --epoch-ns NS --time-scale S --connect EP
--summary FILE [--duration T]`` subscribes to ``mas/<run>/tel/*`` (undelayed
telemetry, validated like every other message), to netem's periodic stats
(``mas/<run>/netem/stats/*``) and to the agents' liveliness tokens.  For each
follower sample it evaluates, with :class:`agentd.summary.SummaryBuilder`,

* the output tracking error ``y_i(t) - y_0(t)`` and
* the observer error ``xi_i(t) - x_0(t)``

at the follower's sample time ``t``, with the leader's state propagated
exactly from its latest sample (the leader is autonomous and linear, so the
samples need not be simultaneous), and logs them to Rerun
(``monitor/tracking_error/<i>/<k>``, ``monitor/tracking_norm/<i>``,
``monitor/observer_error/<i>``).

Measured delays against the profiles: each follower sample carries the age of
the freshest sample per in-link (``age_<src>``, and ``age_act`` for its own
delayed command).  On a ``network`` link the sample was sent at ``t - age``, so netem's profile
says it was due ``tau(t - age)`` after sending; ``excess = age - tau(t - age)``
is the time the sample has been held since its release (>= 0 up to the release
error; a link whose delay grows faster than time holds samples longer).  On a
``paper`` link the sample was delivered at the last grid instant ``g <= t`` (netem's
release grid, half a tick after the publication ticks ``k P``) as the latest sent at
or before ``g - tau(g)``, so ``excess = age - tau(g) - (t - g)`` is how much older it
is than ``g - tau(g)``: in ``[0, P)`` for samples sent every ``P``, up to the release
error, whatever the follower's publication phase.  The
summary's counters carry min / mean / max excess per link.

At ``--duration`` (scenario time, plus a short wall-clock grace for the last
messages) or on SIGINT/SIGTERM it writes the summary JSON (``mas-summary``
v1, see :mod:`agentd.summary`) with the counters: telemetry per agent
(accepted, sequence gaps, rejections per reason), netem's latest stats, the
delay excess per link and the agents seen alive.

Length: a little over the project's ~400-line guide: the monitor's receive
path, its evaluation and its process glue (config, signals) are one command.
"""

from __future__ import annotations

import json
import logging
import math
import re
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import msgpack

from agentd import rrlog
from agentd.liveview import LiveRows
from agentd.events import EventLog
from agentd.recovery import read_executed
from agentd.faultsummary import fault_windows
from agentd.summary import SummaryBuilder
from mascore import rerun_api, validators, wire
from mascore.bus import Bus, Subscription, open_bus
from mascore.security import MONITOR, Security, security_options
from mascore.status import check_status_path, open_status
from mascore.clock import ScenarioClock, check_epoch
from mascore.errors import ConfigError, WireError
from mascore.node import Node
from netem.wiring import time_grid

__all__ = ["MonitorConfig", "Monitor", "main"]

#: Rows per scenario second and agent that the monitor logs to Rerun (the plots'
#: resolution; the summary uses every row).
LOG_HZ = 10.0
#: Wall seconds between two sends of the batched series to the recording: each send
#: is one chunk per entity on disk, whose schema costs more than a second of its rows
#: (the live view has its own stream, agentd.liveview, sent every LIVE_FLUSH_S).
FLUSH_S = 5.0
#: Wall seconds between two sends of the live view's rows (a few entities: agentd.liveview).
LIVE_FLUSH_S = 0.5

log = logging.getLogger("agentd.monitor")


@dataclass(frozen=True)
class MonitorConfig:
    """What ``agentd monitor`` needs (see :class:`agentd.daemon.RunConfig` for the shared fields).

    Attributes
    ----------
    summary : str
        Where the summary JSON is written.
    grace : float
        Wall seconds to keep listening after ``duration`` for the last messages.
    tls_dir, identity : str or None
        TLS with mutual authentication (identity default ``monitor``); None: insecure.
    events : str or None
        The supervisor's event log (JSON lines, :mod:`agentd.events`), followed
        while the run lasts: each event is logged to Rerun and kept in the summary.
    faults_executed : str or None
        The kill faults as executed (``faults.json``), read for the summary's
        fault windows (:func:`agentd.faultsummary.fault_windows`).
    status : str or None
        The status file for the supervisor (:mod:`mascore.status`): phases
        ``config``, ``ready``, ``running``, ``done``, and ``FILE.beat``, advanced
        once per pass of the main loop (None: none).
    rerun_live_url : str or None
        The live view's server (:mod:`agentd.liveview`): the few series a live viewer
        draws, beside the full recording at ``rerun_url`` (None: none).
    """

    scenario: str
    run_id: str
    epoch_ns: int | None
    summary: str
    time_scale: float = 1.0
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    mode: str = "client"
    listen: tuple[str, ...] = ()
    duration: float | None = None
    rerun_url: str | None = None
    rerun_save: str | None = None
    recording_id: str | None = None
    rerun_live_url: str | None = None
    grace: float = 0.5
    epoch_file: str | None = None
    tls_dir: str | None = None
    identity: str | None = None
    events: str | None = None
    faults_executed: str | None = None
    status: str | None = None

    def __post_init__(self) -> None:
        validators.run_id(self.run_id, "--run-id")
        check_status_path(self.status)
        for opt, v in (("--events", self.events), ("--faults-executed", self.faults_executed)):
            if v is not None and not Path(v).resolve().parent.is_dir():
                raise ConfigError(f"{opt}: directory {Path(v).resolve().parent} does not exist")
        self.security()
        validators.time_scale(self.time_scale, "--time-scale")
        check_epoch(self.epoch_ns, self.epoch_file)
        if self.duration is not None:
            validators.positive(self.duration, "--duration")
        validators.nonnegative(self.grace, "grace")
        parent = Path(self.summary).resolve().parent
        if not parent.is_dir():
            raise ConfigError(f"--summary: directory {parent} does not exist")
        if self.rerun_url and self.rerun_save:
            raise ConfigError("--rerun-url, --rerun-save: give one of them")
        if self.rerun_live_url is not None and not re.fullmatch(r"rerun\+https?://.+/proxy",
                                                                self.rerun_live_url):
            raise ConfigError("--rerun-live-url: expected rerun+http://HOST:PORT/proxy, got "
                              f"'{self.rerun_live_url}'")

    def security(self) -> "Security | None":
        """The monitor's TLS material (None: insecure); ConfigError for a missing file."""
        return security_options(self.tls_dir, self.identity, MONITOR)

    def check(self) -> "MonitorConfig":
        """The config itself: it was validated when it was made (kept for callers)."""
        return self


def _no_beat() -> None:
    """The heartbeat of a monitor whose process keeps none."""


class _Excess:
    __slots__ = ("n", "total", "lo", "hi")

    def __init__(self) -> None:
        self.n, self.total, self.lo, self.hi = 0, 0.0, math.inf, -math.inf

    def add(self, v: float) -> None:
        self.n += 1
        self.total += v
        self.lo = min(self.lo, v)
        self.hi = max(self.hi, v)

    def as_dict(self) -> dict:
        if not self.n:
            return {"samples": 0, "min": None, "mean": None, "max": None}
        return {"samples": self.n, "min": self.lo, "mean": self.total / self.n, "max": self.hi}


class Monitor:
    """Telemetry to errors and summary; transport-independent (feed :meth:`on_tel`).

    Parameters
    ----------
    scenario : scenario.Scenario
        The run's scenario.
    run_id : str
        Run id (other runs' messages are rejected).
    clock : mascore.clock.ScenarioClock
        For the timestamp sanity checks.
    rec : rerun.RecordingStream, optional
        Where errors are logged (none: no logging).
    live : rerun.RecordingStream, optional
        The live view's stream (:mod:`agentd.liveview`; none: no live stream).
    """

    def __init__(self, scenario, run_id: str, clock: ScenarioClock, rec=None,
                 log_agents: bool = True, log_hz: float = LOG_HZ, live=None) -> None:
        self.scenario = scenario
        self.run = run_id
        self.clock = clock
        self.rec = rec
        self.live = live
        self._live_rows = (LiveRows((0, *scenario.ids), scenario.ids, scenario.leader.C.shape[0])
                           if live is not None else None)
        self.sb = SummaryBuilder(scenario, source="live")
        self.ids = (0, *scenario.ids)
        self.dims = {("tel", 0): scenario.leader.n}
        for f in scenario.followers:
            self.dims[("tel", f.id)] = f.n
        self.senders = {i: 1 for i in self.ids}
        self._n0 = scenario.leader.n
        self._q0 = scenario.leader.C.shape[0]
        self._lock = threading.Lock()
        #: the process' heartbeat (set by ``agentd monitor``), also called within long
        #: batches and Rerun flushes
        self.beat: Callable[[], None] = _no_beat
        self._pending: list[wire.Envelope] = []
        self.tel = {i: wire.RejectCounter() for i in self.ids}
        self.other = wire.RejectCounter()          # payloads on tel keys of unknown agents
        self.gaps = {i: 0 for i in self.ids}
        self.unusable = {i: 0 for i in self.ids}    # valid envelopes without y/xi of the right size
        self.agent_counters: dict[int, dict] = {}   # latest ctr_* an agent reported
        self._last_seq: dict[int, int] = {}
        self._last_t: dict[int, float] = {}
        #: per agent, the scenario-time intervals without telemetry longer than SILENT_S
        self.silent: dict[int, list[tuple[float, float]]] = {}
        self.netem: dict[str, dict] = {}
        self.netem_bad = 0
        self.netem_restarts = 0      # a shard's stats came from another netem instance
        self.netem_lost = 0          # what the instances before held when they went away
        self._instances: dict[str, set] = {}    # every netem instance seen, per shard
        self.handler_errors = 0      # exceptions of on_tel other than bad input
        self.alive: dict[str, dict] = {}
        self.excess: dict[str, _Excess] = {}
        self.events: list[dict] = []                # the supervisor's (agentd.events)
        self.event_log = None
        self.faults = scenario.faults                # the kills as executed, once known
        # every agent's series (agent/<i>/...) are logged here, once, from the telemetry
        self.log_agents = log_agents and rec is not None
        self._log_every = 1.0 / validators.positive(log_hz, "log_hz")
        self._flushed = self._live_flushed = time.monotonic()
        self._next_log: dict[int, float] = {}
        self._profiles = {}
        self._paper = set()
        for ln in scenario.links:
            self._profiles[(ln.kind, ln.src, ln.dst)] = ln.profile
            if getattr(ln, "semantics", "network") == "paper":
                self._paper.add((ln.kind, ln.src, ln.dst))
        rt = scenario.runtime
        g = time_grid(rt.tick_hz, rt.publish_hz, clock.scale)
        self._grid_s = g.release_ns * 1e-9                   # netem's release grid
        self._grid_off_s = g.release_offset_ns * 1e-9        # and where it sits
        self.samples = 0
        self._batch = rrlog.ScalarBatch()
        self.last_error: dict[int, tuple[float, float, float]] = {}

    # -- receiving (transport threads) ----------------------------------------

    def attach(self, bus: Bus) -> list[Subscription]:
        """Subscribe to the run's telemetry, netem's stats and the agents' liveliness."""
        run = self.run
        return [bus.subscribe(wire.tel_expr(run), self.on_tel),
                bus.subscribe(wire.stats_expr(run), self.on_stats),
                bus.subscribe_liveliness(wire.alive_expr(run), self.on_alive)]

    def on_tel(self, key: str, payload: bytes) -> None:
        """Validate one telemetry message (the subscription's callback).

        Bad input (what :func:`mascore.wire.decode` refuses, or a key of no
        agent) is counted under its reason and dropped.  Any other exception is
        a programming error of the monitor: counted as ``handler_errors`` (in
        the summary's counters) and logged with its traceback the first time;
        it is not re-raised into the transport's thread, where it would be
        printed, and the message dropped, once per message.
        """
        try:
            self._on_tel(key, payload)
        except Exception:
            self._handler_failed(key)

    def _handler_failed(self, key: str) -> None:
        with self._lock:
            self.handler_errors += 1
            first = self.handler_errors == 1
        if first:
            log.exception("handling a message on %s failed (further failures only counted, "
                          "as handler_errors)", key)

    def _on_tel(self, key: str, payload: bytes) -> None:
        try:
            src = int(key.rsplit("/", 1)[1])
        except ValueError:
            src = -1
        counter = self.tel.get(src, self.other)
        if payload[:1] and (0x90 <= payload[0] <= 0x9F or payload[0] in (0xDC, 0xDD)):
            try:                      # a batch of rows (agentd.runtime.TEL_BATCH)
                rows = [p for _, _, p in wire.unpack_bundle(payload)]
            except WireError as err:
                with self._lock:
                    counter.reject(err)
                return
        else:
            rows = [payload]
        now = self.clock.now_ns()
        for row in rows:
            try:
                env = wire.decode(row, run=self.run, kinds=("tel",),
                                  senders={src: 1} if src in self.tel else self.senders,
                                  dims=self.dims, now_ns=now)
            except WireError as err:
                with self._lock:
                    counter.reject(err)
                continue
            if src not in self.tel:
                with self._lock:
                    counter.reject(WireError("bad_sender", f"tel key {key}"))
                return
            with self._lock:
                counter.accepted += 1
                self._pending.append(env)

    def on_stats(self, key: str, payload: bytes) -> None:
        """Keep one netem stats map; an undecodable one is counted (``undecodable``).

        When a shard's ``instance`` changes, netem was restarted: what the
        instance before held in its last stats is counted as lost
        (``lost_in_restart``), and the restart in ``restarts``.  A late map of
        an instance already replaced is left out.
        """
        try:
            d = msgpack.unpackb(payload, raw=False, strict_map_key=False)
        except wire.UNPACK_ERRORS:
            d = None
        if not isinstance(d, dict):
            with self._lock:
                self.netem_bad += 1
            return
        shard = key.rsplit("/", 1)[1]
        inst = _instance(d)
        with self._lock:
            prev = self.netem.get(shard)
            seen = self._instances.setdefault(shard, set())
            if prev is not None and inst != _instance(prev):
                if inst in seen:
                    return                  # the instance before, late: already counted
                self.netem_restarts += 1
                self.netem_lost += _held(prev)
            seen.add(inst)
            self.netem[shard] = d

    def on_alive(self, key: str, present: bool) -> None:
        agent = key.rsplit("/", 1)[1]
        t = self.clock.now()
        with self._lock:
            a = self.alive.setdefault(agent, {"joined": None, "left": None, "joins": 0})
            if present:
                a["joins"] += 1
                if a["joined"] is None:
                    a["joined"] = t
            else:
                a["left"] = t

    # -- processing (main thread) ---------------------------------------------

    def process(self) -> int:
        """Evaluate everything received since the last call; returns the count."""
        with self._lock:
            batch, self._pending = self._pending, []
        # leader samples first, so that followers of the same batch are referenced
        batch.sort(key=lambda e: (e.src != 0, e.t_ns))
        beat = self.beat
        for n, env in enumerate(batch):
            if n & 255 == 255:   # a long batch (a large run, a busy host) is progress
                beat()
            i = env.src
            last = self._last_seq.get(i)
            if last is not None and env.seq > last + 1:
                self.gaps[i] += env.seq - last - 1
            if last is None or env.seq > last:
                self._last_seq[i] = env.seq
            t = env.t
            lt = self._last_t.get(i)
            if lt is None or t > lt:
                if lt is not None and t - lt > SILENT_S:   # dead, hung, or cut off: silent
                    self.silent.setdefault(i, []).append((round(lt, 3), round(t, 3)))
                self._last_t[i] = t
            aux = env.aux
            if self._live_rows is not None and "y" in aux:
                self._live_rows.output(i, t, aux["y"])
            # Rerun gets every agent's series at log_hz per agent (scenario time); the
            # summary below uses every row
            log_row = self.rec is not None and t >= self._next_log.get(i, -math.inf)
            if log_row:
                self._next_log[i] = t + self._log_every
            if log_row and self.log_agents:
                self._batch.add_entries(t, rrlog.agent_entries(i, aux))
            if i == 0:
                ctr = {k[4:]: v[0] for k, v in aux.items() if k.startswith("ctr_") and v}
                if ctr:
                    self.agent_counters[0] = {"t": t, **ctr}
                self.sb.add_leader(t, env.x)
                if log_row and "y" in aux:
                    self._batch.add_vector("monitor/leader_output", t, aux["y"])
                continue
            if (len(aux.get("y", ())) != self._q0 or len(aux.get("xi", ())) != self._n0):
                self.unusable[i] += 1
                continue
            ctr = {k[4:]: v[0] for k, v in aux.items() if k.startswith("ctr_") and v}
            if ctr:
                self.agent_counters[i] = {"t": t, **ctr}
                if self.rec is not None and "missed" in ctr:
                    self._batch.add_entries(t, [(f"agent/{i}/missed_deliveries", ctr["missed"])])
            ages = {}
            for k, v in aux.items():
                if k.startswith("age_") and v:
                    src = k[4:]
                    age = v[0]
                    kind, s = ("act", i) if src == "act" else ("obs", int(src) if src.isdigit() else -1)
                    prof = self._profiles.get((kind, s, i))
                    if prof is None:
                        continue
                    ages[src] = age
                    name = f"{kind}/{s}/{i}"
                    ex = self.excess.get(name)
                    if ex is None:
                        ex = self.excess[name] = _Excess()
                    if (kind, s, i) in self._paper:   # due from the last grid instant
                        P, off = self._grid_s, self._grid_off_s
                        g = math.floor((t - off) / P + 1e-9) * P + off
                        ex.add(age - prof.tau(g) - (t - g))
                    else:
                        ex.add(age - prof.tau(t - age))
            try:
                err = self.sb.add_follower(i, t, aux["y"], aux["xi"], ages=ages)
            except ConfigError:
                self.unusable[i] += 1
                continue
            self.samples += 1
            if err is not None:
                tn, on = err.tracking_norm, err.observer_norm
                self.last_error[i] = (t, tn, on)
                if self._live_rows is not None:
                    self._live_rows.errors(i, t, tn, on)
                if log_row:
                    self._batch.add_vector(f"monitor/tracking_error/{i}", t, err.tracking)
                    self._batch.add(f"monitor/tracking_norm/{i}", t, tn)
                    self._batch.add(f"monitor/observer_error/{i}", t, on)
        self.flush_rerun(force=False)
        return len(batch)

    def flush_rerun(self, force: bool = True) -> None:
        """Send the batched series to Rerun: one column per entity path, at most every
        ``FLUSH_S`` wall seconds (each ``send_columns`` costs about a millisecond,
        whatever its length), or now with ``force``."""
        now = time.monotonic()
        if self.live is not None and (force or now - self._live_flushed >= LIVE_FLUSH_S):
            self._live_flushed = now
            try:
                for ent, (ts, rows) in self._live_rows.take(force).items():
                    rerun_api.send_scalars(self.live, ent, ts, rows)
            except Exception:            # a logging failure never stops the monitor
                pass
        if self.rec is None or not len(self._batch):
            return
        if not force and now - self._flushed < FLUSH_S:
            return
        self._flushed = now
        try:
            self._batch.flush(self.rec, self.beat)
        except Exception:            # a logging failure never stops the monitor
            self._batch = rrlog.ScalarBatch()

    def on_events(self, events: list[dict]) -> None:
        """The supervisor's new events: logged to Rerun at their scenario time, and kept."""
        for ev in events:
            self.events.append(ev)
            t = ev.get("t")
            if (self.rec is None and self.live is None) or not isinstance(t, (int, float)):
                continue
            text = " ".join(f"{k}={v}" for k, v in ev.items() if k not in ("t", "wall_ns"))
            level = "WARN" if ev.get("event") in ("exit", "fault", "give-up") else "INFO"
            for rec in (self.rec, self.live):
                if rec is None:
                    continue
                try:
                    rerun_api.log_text(rec, float(t), "events/supervisor", text, level)
                except Exception:        # a logging failure never stops the monitor
                    pass

    def set_faults(self, faults) -> None:
        """The run's faults with the kills as executed (:func:`agentd.recovery.read_executed`):
        the summary's fault windows."""
        self.faults = tuple(faults)

    def counters(self) -> dict:
        with self._lock:
            tel = {str(i): {**c.as_dict(), "sequence_gaps": self.gaps[i],
                            "unusable": self.unusable[i],
                            "silent": [list(w) for w in self.silent.get(i, ())]}
                   for i, c in self.tel.items()}
            other = self.other.as_dict()
            netem = dict(self.netem)
            alive = {k: dict(v) for k, v in self.alive.items()}
        return {
            "telemetry": {"agents": tel, "unknown_keys": other,
                          "handler_errors": self.handler_errors},
            "netem": {"shards": netem, "undecodable": self.netem_bad,
                      "restarts": self.netem_restarts, "lost_in_restart": self.netem_lost},
            "delay_excess": {name: ex.as_dict() for name, ex in sorted(self.excess.items())},
            "alive": alive,
            "agents": {str(i): dict(c) for i, c in sorted(self.agent_counters.items())},
            "supervisor": {"events": list(self.events),
                           "bad_lines": self.event_log.bad if self.event_log else 0},
        }

    def result(self) -> dict:
        self.sb.set_faults(fault_windows(self.faults))
        self.process()
        self.flush_rerun()
        for name, c in self.counters().items():
            self.sb.set_counters(name, c)
        return self.sb.result()


def _instance(stats: dict) -> str | None:
    v = stats.get("instance")
    return v if isinstance(v, str) else None


def _held(stats: dict) -> int:
    """The messages a netem stats map says its links hold (bad entries count 0)."""
    links = stats.get("links")
    if not isinstance(links, dict):
        return 0
    return sum(v["held"] for v in links.values() if isinstance(v, dict)
               and isinstance(v.get("held"), int) and not isinstance(v["held"], bool)
               and v["held"] > 0)


#: Scenario seconds between two telemetry rows of an agent past which it was silent (its
#: rows come at the publish rate, 100 Hz in scenario time): the summary lists each such
#: interval (``counters.telemetry.agents.<i>.silent``), a crash's, a hang's or a cut's.
SILENT_S = 0.5


def _status_text(mon: Monitor) -> str:
    """``t=12.0 s: 1: |e_y| ... |e_xi| ...; 2: ...``: the errors of every follower now."""
    parts = []
    for i, (t, tn, on) in sorted(mon.last_error.items()):
        parts.append(f"{i}: |e_y| {tn:.3g} |e_xi| {on:.3g}")
    return f"t={mon.clock.now():.1f} s: " + ("; ".join(parts) or "no follower samples yet")


def main(cfg: MonitorConfig, out=sys.stdout) -> int:
    """``agentd monitor``: returns the exit code."""
    cfg.check()
    from scenario import load_scenario

    scn = load_scenario(cfg.scenario)
    status = open_status(cfg.status, "monitor")
    try:
        return _main(cfg, scn, status, out)
    finally:
        status.close()


def _main(cfg: MonitorConfig, scn, status, out) -> int:
    """:func:`main` once the scenario is loaded: ``status`` is the node's status file."""
    node = Node("monitor", status, out)
    with node:
        stop = node.stop
        rec = rrlog.open_recording(cfg.recording_id or cfg.run_id, cfg.rerun_url, cfg.rerun_save)
        live = (rrlog.open_recording(cfg.recording_id or cfg.run_id, cfg.rerun_live_url)
                if cfg.rerun_live_url else None)
        with open_bus(cfg.connect, cfg.mode, cfg.listen, security=cfg.security()) as bus:
            epoch = node.epoch(cfg.epoch_ns, cfg.epoch_file)
            if epoch is None:
                return 0
            clock = ScenarioClock(epoch, cfg.time_scale)
            mon = Monitor(scn, cfg.run_id, clock, rec, live=live)
            events = mon.event_log = EventLog(cfg.events) if cfg.events else None
            subs = mon.attach(bus)
            node.say(f"up (scenario {scn.name!r}, run {cfg.run_id}, agents {list(mon.ids)})")
            end_wall = None
            last_status = time.monotonic()
            next_events = 0.0
            node.running()
            beat = mon.beat = status.beat
            while not stop.is_set():
                beat()
                stop.wait(0.1)
                mon.process()
                if events is not None and time.monotonic() >= next_events:
                    mon.on_events(events.poll())        # once a second
                    next_events = time.monotonic() + 1.0
                if time.monotonic() - last_status > 5.0:
                    text = _status_text(mon)
                    node.say(text)
                    node.running(progress=f"monitor {text}")   # the launcher's progress line
                    last_status = time.monotonic()
                if cfg.duration is not None and end_wall is None and clock.now() >= cfg.duration:
                    end_wall = time.monotonic() + cfg.grace
                if end_wall is not None and time.monotonic() >= end_wall:
                    break
            for sub in subs:
                sub.close()
            if events is not None:
                mon.on_events(events.poll())
            try:
                if cfg.faults_executed and Path(cfg.faults_executed).exists():
                    mon.set_faults(read_executed(cfg.faults_executed, scn.faults))
            except ConfigError as exc:   # the summary is still written, with the schedule
                node.warn(f"--faults-executed: {exc}; using the scheduled fault times")
            summary = mon.result()
    for r in (rec, live):
        if r is not None:
            try:
                r.flush(timeout_sec=5.0)
            except Exception:
                pass
    Path(cfg.summary).write_text(json.dumps(summary, indent=1, allow_nan=False) + "\n")
    node.say(_status_text(mon))
    tel = summary["counters"]["telemetry"]["agents"]
    acc = sum(v["accepted"] for v in tel.values())
    rej = sum(sum(v["rejected"].values()) for v in tel.values())
    node.say(f"{acc} telemetry samples, {rej} rejected, summary -> {cfg.summary}")
    status.phase("done")
    return 0
