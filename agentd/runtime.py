"""The agent's real-time loop (:class:`AgentRuntime`), written against :class:`mascore.bus.Bus`.

Every tick ``k`` happens at scenario time ``t_k = k dt_ns`` (``dt_ns`` from the
run's :class:`netem.wiring.TimeGrid`, integer scenario nanoseconds), i.e. at the
wall-clock deadline ``epoch + t_k / s``: the loop sleeps until that *absolute*
deadline, so lateness never accumulates (no drift).  A tick that ends after
the next deadline is an overrun; the following ticks then run back to back
until the loop has caught up, so the model never skips time.

At each tick the loop takes the messages received since the previous tick
(handed over from the transport's threads through a lock-protected list),
steps the model (:mod:`agentd.model`) and publishes its outbox on the keys of
the wiring: obs and act in one period bundle on ``raw/out/<i>`` (netem takes it
apart and delays each item per link) and ``tel/<i>`` (undelayed telemetry for the
monitor).  It receives netem's
bundle ``link/in/<i>`` (every sample released to it at one instant, in one
message) and, for a proxy that does not bundle, each in-link's own key.  Send time is the
tick's nominal scenario time ``t_k`` (the vectors are the state at ``t_k``).

Every received message is validated by :func:`mascore.wire.decode` (run id,
kind, the sender expected on that key, dimension, finite values, send time
not too far in the future or the past) on the receiving thread; a rejected
message is counted under its reason and dropped, it never reaches the model.

A runtime that starts after the epoch first fast-forwards its model from
``t = 0`` (no messages, zero input: the plant has been running open loop
since the epoch) and then joins the grid.  With a checkpoint writer it hands
a copy of its state to the writer's thread every ``checkpoint_every`` ticks
(before that tick's step); restored from a checkpoint (:meth:`AgentRuntime.restore`),
it catches up from the checkpoint's tick the same way
(:func:`agentd.recovery.catch_up`: empty inbox, nothing published) and says so
once, through ``on_rejoin``.  What arrived before the first live tick's
interval is dropped (``lost_before_rejoin``): the model was not running then.

The process around it (configuration, Zenoh session, signals, Rerun, the
exit summary) is :mod:`agentd.daemon`.

The final counters are read by :func:`agentd.runtime_stats.runtime_stats`.

Length: a little over the project's ~400-line guide: receiving, the loop,
its counters and their checkpoint share the runtime's lock and state.
"""

from __future__ import annotations

import functools
import logging
import os
import threading
import time
from array import array
from typing import Callable

import numpy as np

from agentd import rrlog
from agentd.recovery import catch_up
from agentd.runtime_stats import percentiles_ms, runtime_stats
from mascore import wire
from mascore.bus import Bus, Subscription
from mascore.clock import ScenarioClock
from mascore.errors import ConfigError, WireError
from mascore.host import host_steal
from netem.wiring import Wiring

__all__ = ["AgentRuntime", "percentiles_ms", "COUNTER_EVERY"]

log = logging.getLogger("agentd.runtime")

#: Release -> arrival figures kept for the percentiles (the newest; 8 bytes each).
HOP_KEEP = 1 << 17
#: Telemetry carries the running counters (``ctr_*``) every this many publications.
COUNTER_EVERY = 100
#: Telemetry rows per message: every row is kept (the monitor sees every publication
#: tick), but they travel ``TEL_BATCH`` to a message, as a bundle of envelopes
#: (:func:`mascore.wire.pack_bundle`), a tenth of the messages at the default.
TEL_BATCH = 10
#: The stats keep the ticks of this many overruns (``overrun_ticks``), the first ones.
OVERRUN_LOG = 2000


def _no_beat() -> None:
    """The heartbeat of a runtime whose process keeps none."""


class AgentRuntime:
    """The loop of one agent, written against :class:`mascore.bus.Bus`.

    Parameters
    ----------
    model : agentd.model.Leader or agentd.model.Follower
        The agent.
    bus : mascore.bus.Bus
        Transport (a ZenohBus in ``agentd run``, a MemoryBus in tests).
    clock : mascore.clock.ScenarioClock
        Shared epoch and time scale.
    wiring : netem.wiring.Wiring
        The run's keys, this agent's in-links and the tick grid (``dt_ns``,
        integer scenario ns per tick: tick ``k`` is at exactly ``k * dt_ns``,
        and the model steps ``dt_ns * 1e-9`` seconds, as in the simulation).
    logger : rrlog.BackgroundLogger, optional
        Rerun logging (off when None).
    sleep : callable
        ``sleep(seconds)``; injected for tests.
    tel_batch : int
        Telemetry rows per message.
    checkpoints : agentd.checkpoint.CheckpointWriter, optional
        Where the state goes on the ticks ``k % checkpoint_every == 0``.
    checkpoint_every : int
        Ticks between checkpoints (:func:`agentd.recovery.checkpoint_every`).
    wake_every : int, optional
        Ticks per wake-up of the loop (:meth:`run_loop`); default the model's
        ``publish_every``, so that the loop wakes when it publishes; 1 wakes on
        every tick.  The wake ticks are ``k % wake_every == publish_phase %
        wake_every`` (the model's phase: 0 unless publications are staggered).
    """

    def __init__(self, model, bus: Bus, clock: ScenarioClock, wiring: Wiring,
                 logger: rrlog.BackgroundLogger | None = None,
                 sleep: Callable[[float], None] = time.sleep, tel_batch: int = TEL_BATCH,
                 checkpoints=None, checkpoint_every: int = 1,
                 wake_every: int | None = None) -> None:
        if wiring.grid is None:
            raise ConfigError("wiring: the agent runtime needs a time grid (build_wiring(grid=...))")
        self.model = model
        self.bus = bus
        self.clock = clock
        self.wiring = wiring
        self.run = wiring.run_id
        self.dt_ns = wiring.grid.dt_ns
        self.dt = wiring.grid.dt
        self.logger = logger
        self.sleep = sleep
        if isinstance(tel_batch, bool) or not isinstance(tel_batch, int) or tel_batch < 1:
            raise ConfigError(f"tel_batch: must be an integer >= 1, got {tel_batch!r}")
        self.tel_batch = tel_batch
        every = model.publish_every if wake_every is None else wake_every
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ConfigError(f"wake_every: must be an integer >= 1, got {wake_every!r}")
        self.wake_every = every
        self.wake_phase = getattr(model, "publish_phase", 0) % every
        self.wakes = 0
        self._tel_rows: list[tuple[str, int, bytes]] = []
        self.id = model.id
        self.state = model.initial_state()
        self.k = 0
        self._lock = threading.Lock()
        self._inbox: list = []
        self.counters: dict[str, wire.RejectCounter] = {}
        self.seq = {"obs": 0, "act": 0, "tel": 0}
        self.lateness_ns = array("q")
        self.overruns = 0
        self.overrun_ticks: list[int] = []      # the wake ticks that overran (the first OVERRUN_LOG)
        self.catch_up_ticks = 0
        self.log_submit_ns = 0
        self.log_submits = 0
        self.publish_errors = 0
        self.handler_errors = 0     # exceptions of the receive path other than bad input
        self.held_back = 0          # message-ticks held for a later tick (arrived after t_k)
        #: per in-link ``kind_src``: [stamped deliveries, missed their tick, scenario ns
        #: those waited beyond it, the largest wait]; netem's bundles carry their
        #: release instant, whose tick is the first at or after it
        self.deliveries: dict[str, list[int]] = {}
        self.delivery_wall_ns = array("q")  # release -> arrival, wall ns (the newest HOP_KEEP)
        self._hop_n = 0
        self.missed_at: list[float] = []    # scenario s of the first misses (diagnosis)
        #: per in-link: the largest |x_k| of the samples accepted (what reached the model)
        self.peaks: dict[str, list[float]] = {}
        self._publications = 0
        self.stop_requested = threading.Event()
        self._subs: list[Subscription] = []
        self._pub: dict[str, Callable[[bytes], None]] = {}
        self.started_wall_ns = 0
        self.cpu0 = os.times()
        self.steal0: tuple[int, int] | None = None      # read at the first tick
        self.checkpoints = checkpoints
        self.checkpoint_every = max(1, int(checkpoint_every))
        self.restores = 0           # restarts from a checkpoint over the run (from the checkpoint)
        self.restored_from: float | None = None     # scenario t of the checkpoint restored
        self.rejoined_at: float | None = None       # scenario t of the first live tick after it
        self.lost_before_rejoin = 0
        self.seq_skipped: dict[str, int] = {}      # sequence numbers of the ticks away
        #: ``on_rejoin(t_checkpoint, t_rejoin)``, called once after a restored model caught up
        self.on_rejoin: Callable[[float, float], None] | None = None
        #: the process' heartbeat (:meth:`mascore.status.NodeStatus.beat`, set by
        #: ``agentd run``): called once per tick of :meth:`run_loop` and once per step of
        #: the catch-up, from the loop itself, so a stopped or stuck loop stops beating
        self.beat: Callable[[], None] = _no_beat

    # -- receiving (runs on the transport's threads) -----------------------

    def link_keys(self) -> list[tuple[str, str, int]]:
        """``(key, kind, src)`` of every in-link of this agent (from the wiring)."""
        return [(r.link_key, r.kind, r.src) for r in self.wiring.in_links(self.id)]

    def out_keys(self) -> list[str]:
        return list(self.wiring.out_keys(self.id))

    def declare_publishers(self) -> None:
        """Declare the publishers before the first tick (Zenoh drops the first puts of
        a publisher declared on the spot while its routes are being set up)."""
        self._pub = {key: self.bus.declare_publisher(key).put for key in self.out_keys()}

    def subscribe(self) -> None:
        handlers = {}
        for key, kind, src in self.link_keys():
            counter = self.counters.setdefault(f"{kind}_{src}", wire.RejectCounter())
            handlers[(kind, src)] = h = self._handler(kind, src, counter)
            self._subs.append(self.bus.subscribe(key, h))
        self.counters.setdefault("bundle", wire.RejectCounter())
        bundle_counter = self.counters["bundle"]
        self._subs.append(self.bus.subscribe(wire.in_key(self.run, self.id),
                                             self._bundle_handler(handlers, bundle_counter)))

    def _bundle_handler(self, handlers: dict, counter: wire.RejectCounter):
        """The callback of netem's bundle for this agent: each item goes to its
        in-link's handler (validated there, as a message on its own key); a bundle
        that is not one, or an item of no in-link of this agent, is counted here."""

        def on_bundle(key: str, payload: bytes) -> None:
            try:
                try:
                    release, items = wire.unpack_bundle_at(payload)
                except WireError as err:
                    with self._lock:
                        counter.reject(err)
                    return
                for kind, src, item in items:
                    h = handlers.get((kind, src))
                    if h is None:
                        with self._lock:
                            counter.reject(WireError("bad_sender", f"{kind}/{src}"))
                        continue
                    h(key, item, release)
            except Exception:
                self._handler_failed(key)

        return on_bundle

    def _handler(self, kind: str, src: int, counter: wire.RejectCounter):
        """The callback of one in-link (runs on the transport's threads).

        Bad input (anything :func:`mascore.wire.decode` refuses) is counted
        under its reason and dropped.  Any other exception is a programming
        error of this process, not of the sender: it is counted separately
        (``handler_errors`` in the stats and the summary line) and logged
        with its traceback the first time only; it is not re-raised, because
        the exception would land in the transport's thread (Zenoh prints it
        and drops the message anyway; a MemoryBus would hand it to the
        sender), once per message at the publication rate.
        """
        kinds = (kind,)
        senders = {src: 1}
        dims = self.model.dims
        dt = self.dt_ns
        ontime = self.deliveries.setdefault(f"{kind}_{src}", [0, 0, 0, 0])
        peaks = self.peaks.setdefault(f"{kind}_{src}", [0.0])
        hop = self.delivery_wall_ns

        def on_message(key: str, payload: bytes, release_ns: int | None = None) -> None:
            try:
                arrived = self.clock.now_ns()
                try:
                    env = wire.decode(payload, run=self.run, kinds=kinds, senders=senders,
                                      dims=dims, now_ns=arrived)
                except WireError as err:
                    with self._lock:
                        counter.reject(err)
                    return
                peak = max(map(abs, env.x), default=0.0)
                with self._lock:
                    counter.accepted += 1
                    self._inbox.append((arrived, env))
                    if peak > peaks[0]:
                        peaks[0] = peak
                    if release_ns is not None:
                        # the tick that should use it: the first at or after its release
                        due = -(-release_ns // dt) * dt
                        ontime[0] += 1
                        w = int((arrived - release_ns) / self.clock.scale)
                        if len(hop) < HOP_KEEP:
                            hop.append(w)
                        else:                   # a ring: the newest HOP_KEEP of all links
                            hop[self._hop_n % HOP_KEEP] = w
                        self._hop_n += 1
                        if arrived > due:
                            waited = -(-arrived // dt) * dt - due
                            ontime[1] += 1
                            ontime[2] += waited
                            if len(self.missed_at) < 20:
                                self.missed_at.append(round(arrived * 1e-9, 3))
                            if waited > ontime[3]:
                                ontime[3] = waited
            except Exception:
                self._handler_failed(key)

        return on_message

    def _handler_failed(self, key: str) -> None:
        with self._lock:
            self.handler_errors += 1
            first = self.handler_errors == 1
        if first:
            # the line's node name (mascore.logfmt) says which agent
            log.exception("handling a message on %s failed (further failures only counted, "
                          "as handler_errors)", key)

    def take_inbox(self, t_ns: int | None = None, count: bool = True) -> list:
        """Messages that arrived by scenario time ``t_ns`` (all when None).

        A late tick (nominal time ``t_k``, running after it) must not see what
        arrived after ``t_k``: that would use samples before netem's release
        time; they wait for the tick they arrived in (``held_back`` counts them
        when ``count``).
        """
        with self._lock:
            box = self._inbox
            if t_ns is None or all(a <= t_ns for a, _ in box):
                self._inbox = []
                later = None
            else:
                later = [m for m in box if m[0] > t_ns]
                box = [m for m in box if m[0] <= t_ns]
                self._inbox = later
        if later is not None and count:
            self.held_back += len(later)
        return [env for _, env in box]

    # -- the loop -----------------------------------------------------------

    def t_ns(self, k: int) -> int:
        return k * self.dt_ns

    def publish(self, t_ns: int, outbox) -> None:
        """One publication tick: obs and act in one period bundle on ``raw/out/<i>``
        (:func:`mascore.wire.out_key`; netem takes its items apart), then telemetry."""
        run, i = self.run, self.id
        period = []
        tel = None
        for ob in outbox:
            kind = ob.kind
            # lists of Python floats: wire.pack converts element by element, which is
            # several times slower on numpy arrays
            aux = {k: v.tolist() for k, v in ob.aux.items()} if ob.aux else None
            payload = wire.pack(run, kind, i, self.seq[kind], t_ns, ob.x.tolist(), aux)
            self.seq[kind] += 1
            if kind != "tel":
                period.append((kind, i, payload))
            elif self.tel_batch > 1:
                self._tel_rows.append(("tel", i, payload))
                if len(self._tel_rows) >= self.tel_batch:
                    tel = wire.pack_bundle(self._tel_rows)
                    self._tel_rows = []
            else:
                tel = payload
        if period:
            self._put(wire.out_key(run, i), wire.pack_bundle(period))
        if tel is not None:
            self._put(self.wiring.out_key("tel", i), tel)

    def _put(self, key: str, payload: bytes) -> None:
        put = self._pub.get(key)
        try:
            if put is None:
                self.bus.publish(key, payload)
            else:
                put(payload)
        except Exception:   # the session is closing (counted, the loop goes on)
            self.publish_errors += 1

    def fast_forward(self) -> None:
        """Bring the model to the current tick: a late start from t = 0 (open loop),
        a restored one from its checkpoint; empty inbox, nothing published."""
        now = self.clock.now_ns()
        k0 = self.k
        k_now = max(k0, int(now // self.dt_ns)) if now > 0 else k0
        self.state, n = catch_up(self.model, self.state, k_now, self.dt_ns, self.beat)
        self.k = k_now
        self.catch_up_ticks += n
        if n:
            with self._lock:        # arrived before the rejoin tick's interval: not seen
                keep = [m for m in self._inbox if m[0] > self.t_ns(k_now - 1)]
                self.lost_before_rejoin += len(self._inbox) - len(keep)
                self._inbox = keep
        if self.restored_from is not None and self.rejoined_at is None:
            pe = self.model.publish_every   # sequence numbers go on as if it had published
            ph = getattr(self.model, "publish_phase", 0)
            skipped = -(-(k_now - ph) // pe) - -(-(k0 - ph) // pe)
            for kind in ("obs", "act", "tel") if self.id else ("obs", "tel"):
                self.seq[kind] += skipped
                self.seq_skipped[kind] = self.seq_skipped.get(kind, 0) + skipped
            self.rejoined_at = self.t_ns(k_now) / 1e9
            if self.on_rejoin is not None:
                self.on_rejoin(self.restored_from, self.rejoined_at)

    # -- checkpoints ----------------------------------------------------------

    _COUNTERS = ("overruns", "catch_up_ticks", "held_back", "publish_errors", "handler_errors",
                 "restores", "lost_before_rejoin")

    def runtime_counters(self) -> dict:
        """The loop's counters that a restored runtime goes on from."""
        with self._lock:
            links = {name: c.as_dict() for name, c in self.counters.items()}
        return {"seq": dict(self.seq), "seq_skipped": dict(self.seq_skipped), "wire": links,
                **{name: getattr(self, name) for name in self._COUNTERS}}

    def restore(self, ck) -> None:
        """Start from checkpoint ``ck`` (an :class:`agentd.checkpoint.Checkpoint` of
        this agent): its state and tick, and its counters; :meth:`run_loop` then
        catches up to the current tick."""
        self.state = ck.state
        self.k = ck.state.k
        rt = ck.runtime
        for name in self._COUNTERS:
            v = rt.get(name)
            if isinstance(v, int) and not isinstance(v, bool):
                setattr(self, name, v)
        self.restores += 1
        for kind, v in (rt.get("seq") or {}).items():
            if kind in self.seq and isinstance(v, int):
                self.seq[kind] = v
        self.seq_skipped = {str(k): int(v) for k, v in (rt.get("seq_skipped") or {}).items()}
        for name, c in (rt.get("wire") or {}).items():
            counter = self.counters.setdefault(str(name), wire.RejectCounter())
            counter.accepted = int(c.get("accepted", 0))
            counter.rejected.update({str(r): int(n) for r, n in c.get("rejected", {}).items()})
        self.restored_from = ck.t

    def counter_aux(self, lateness_ns: int | None) -> dict:
        """Running counters carried in telemetry (``ctr_*``, 1-vectors) for the monitor."""
        with self._lock:
            acc = sum(c.accepted for c in self.counters.values())
            rej = sum(c.total_rejected for c in self.counters.values())
        st = self.state
        return {
            "ctr_ticks": np.array([float(self.k)]),
            "ctr_overruns": np.array([float(self.overruns)]),
            "ctr_accepted": np.array([float(acc)]),
            "ctr_rejected": np.array([float(rej)]),
            "ctr_stale": np.array([float(sum(st.stale.values()))]),
            "ctr_held_back": np.array([float(self.held_back)]),
            "ctr_missed": np.array([float(sum(d[1] for d in self.deliveries.values()))]),
            "ctr_lateness_ms": np.array([0.0 if lateness_ns is None else lateness_ns / 1e6]),
        }

    def tick(self, k: int, lateness_ns: int | None = None, deferred: bool = False) -> None:
        """Checkpoint (every ``checkpoint_every`` ticks), step the model at tick ``k``
        with the inbox, publish, log.  ``deferred``: a tick run at a later wake
        (:meth:`run_loop`), whose later arrivals are held by design, not counted."""
        t_ns = self.t_ns(k)
        t = t_ns * 1e-9              # as the simulation: the grid is integer ns
        if self.checkpoints is not None and k % self.checkpoint_every == 0:
            self.checkpoints.submit(self.state, self.runtime_counters())
        inbox = self.take_inbox(t_ns, count=not deferred)
        self.state, out = self.model.step(t, self.state, inbox)
        if out:
            self._publications += 1
            if self._publications % COUNTER_EVERY == 1 or COUNTER_EVERY == 1:
                out = [ob._replace(aux={**ob.aux, **self.counter_aux(lateness_ns)})
                       if ob.kind == "tel" else ob for ob in out]
            self.publish(t_ns, out)
            if self.logger is not None:
                c0 = time.perf_counter_ns()
                for ob in out:
                    if ob.kind == "tel":
                        self.logger.submit(t, functools.partial(
                            rrlog.agent_entries, self.id, ob.aux,
                            None if lateness_ns is None else lateness_ns / 1e6))
                self.log_submit_ns += time.perf_counter_ns() - c0
                self.log_submits += 1

    def run_loop(self, duration: float | None = None, max_ticks: int | None = None) -> None:
        """Run ticks on absolute wall-clock deadlines until stopped or ``duration``.

        The loop wakes once per ``wake_every`` ticks, at the deadline of a wake tick
        (``k % wake_every == wake_phase``: the publication ticks at the default), and first runs
        the ticks since the last wake, each with what had arrived by its own nominal
        time, then the wake tick.  What those ticks compute is what they computed on
        deadlines of their own (their inbox is cut at the same instants); they publish
        nothing, so nothing outside the process can tell.  Lateness is the wake
        tick's; an overrun is a wake whose work ends after the next tick's deadline.
        """
        clock = self.clock
        wall = clock.wall_ns
        self.started_wall_ns = wall()
        self.cpu0 = os.times()
        self.fast_forward()
        beat = self.beat
        every, phase = self.wake_every, self.wake_phase
        end_k = None if duration is None else -(-(int(round(duration * 1e9)) - 1) // self.dt_ns)
        ticks = 0
        while not self.stop_requested.is_set():
            k = self.k
            if end_k is not None and k >= end_k:
                break
            if max_ticks is not None and ticks >= max_ticks:
                break
            K = k + (phase - k) % every             # the wake tick: the next at or after k
            if end_k is not None:
                K = min(K, end_k - 1)
            if max_ticks is not None:
                K = min(K, k + max_ticks - ticks - 1)
            deadline = clock.wall_of(self.t_ns(K))
            now = wall()
            if now < deadline:
                self.sleep((deadline - now) * 1e-9)
                if self.stop_requested.is_set():
                    break
                now = wall()
            if ticks == 0:               # CPU and wall figures count from the first tick
                self.started_wall_ns = now
                self.cpu0 = os.times()
                self.steal0 = host_steal()
            late = now - deadline
            self.lateness_ns.append(late)
            self.wakes += 1
            for j in range(k, K):       # the ticks since the last wake, on their own times
                beat()
                self.tick(j, None, deferred=True)
            beat()
            self.tick(K, late)
            self.k = K + 1
            ticks += K + 1 - k
            if wall() > clock.wall_of(self.t_ns(K + 1)):
                self.overruns += 1
                if len(self.overrun_ticks) < OVERRUN_LOG:
                    self.overrun_ticks.append(K)

    def flush_telemetry(self) -> None:
        """Publish the telemetry rows still waiting for a full batch."""
        if self._tel_rows:
            rows, self._tel_rows = self._tel_rows, []
            try:
                self.bus.publish(self.wiring.out_key("tel", self.id), wire.pack_bundle(rows))
            except Exception:
                self.publish_errors += 1

    def close(self) -> None:
        self.flush_telemetry()
        for s in self._subs:
            s.close()
        self._subs.clear()

    # -- reporting ----------------------------------------------------------

    def stats(self) -> dict:
        """The final counters (:func:`agentd.runtime_stats.runtime_stats`)."""
        return runtime_stats(self)
