"""The Zenoh delay proxy: raw messages in, delayed copies out, one per link.

For every link ``kind/src/dst`` it serves, the proxy subscribes to
``mas/<run>/raw/<kind>/*`` and the agents' period bundles ``mas/<run>/raw/out/*`` (one
message per sender and publication tick, its obs and act; a shard of several: the keys
of its own links' senders only), validates each payload with :mod:`mascore.wire`
(shape, run id, kind, sender = the key's sender, timestamp sanity, size), and
republishes the *unchanged bytes* on ``mas/<run>/link/<kind>/<src>/<dst>`` at
wall-clock time ``clock.wall_of(t_s + tau(t_s))``, where ``t_s`` is the send
time carried in the message (scenario ns).  A rejected payload is counted (per
link and per reason) and dropped; the proxy keeps running.

Timing: one release thread sleeps until a spin window before the next
release, then spins on the wall clock (holding the GIL: a window is shorter
than the switch interval) and publishes everything that is due.  The window
adapts to the host: the 80th percentile of the last 64 oversleeps, between 20
and 50 us (``--spin-us`` fixes it); the thread's timer slack is set to 1 us.
A message whose release is earlier than the one being waited for wakes the
thread.  The process' GIL switch interval is lowered (``SWITCH_INTERVAL``)
so that Zenoh's callback threads cannot hold the release thread off for the
default 5 ms.  The release error recorded in the stats is wall-clock
``publish time - target`` (ns).

Observability:

* per link stats (:meth:`Scheduler.stats`) published every ``stats_period``
  seconds on ``mas/<run>/netem/stats/<shard>`` as a msgpack map
  ``{shard, instance, links_total, t, wall_ns, final, links: {name: {...}}, rejected: {...}}``
  (``final`` is true only in the map published at stop; ``instance`` names the
  process, :attr:`DelayProxy.instance`);
* Rerun (optional): per link ``netem/link/<kind>_<src>_<dst>/target_delay``
  and ``.../achieved_delay`` (scenario seconds, on timeline ``scenario_time``)
  and each counter under ``netem/link/<kind>_<src>_<dst>/<counter>``;
* trace CSV (optional): ``link,seq,send_s,target_s,actual_s,error_ms`` per
  release (scenario seconds; error in wall-clock ms);
* :meth:`DelayProxy.summary_table` for the exit summary.

Size: the Rerun sink is :mod:`netem.rerunsink`, the admin requests
:mod:`netem.admin`, the faults' bookkeeping :mod:`netem.faultplan`; what
remains (over 400 lines) is one object, whose input path, release thread,
stats and fault announcements share one scheduler under one lock, plus its
:class:`ProxyConfig`; split further, that lock's invariants would be spread
over several modules.

Faults: the proxy applies the scenario's network faults itself
(:func:`scenario.faults.network_faults`; its scheduler does, in scenario time, as
in the offline simulation) and announces each fault's begin and end once, at
its scenario time: a line through ``announce`` (netem's log) and a Rerun
text-log event at ``events/faults``.  A restarted netem re-reads them from
the scenario and announces only what is still to come (what is in effect is
logged as such).  Every stats map carries the process' ``instance`` id, so that
a reader can tell a restarted netem from the one before (whose ``held``
messages were lost with it).

Reconfiguration: a queryable on ``mas/<run>/netem/admin`` answers JSON
requests (``get``, ``set_profile``, ``set_link``, ``fault``): :mod:`netem.admin`.
"""

from __future__ import annotations

import json
import logging
import os
import pathlib
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import msgpack

from mascore import validators, wire
from mascore.bus import Bus, Publisher, Subscription
from mascore.clock import ScenarioClock
from mascore.errors import ConfigError, WireError
from netem.admin import handle_admin
from netem.faultplan import Announcements, to_ns
from scenario.faults import Fault, network_faults
from scenario.links import LinkSpec
from netem.rerunsink import RERUN_COUNTERS, RerunSink, entity_name  # noqa: F401 (re-exported)
from netem.errorstats import ErrorStats
from netem.scheduler import FAULT_COUNTERS, Scheduler, finish_stats
from netem.wiring import build_wiring

__all__ = ["DelayProxy", "ProxyConfig", "RerunSink", "SPIN_NS", "SWITCH_INTERVAL"]

log = logging.getLogger("netem.proxy")

#: The release thread sleeps until a spin window before a release, then spins on the
#: wall clock.  By default the window adapts: the 80th percentile of the last 64
#: oversleeps, between these bounds.  With a 1 us timer slack an idle host
#: oversleeps by tens of microseconds; a loaded host oversleeps by milliseconds
#: whatever the window, and a 1 ms window there made the thread spin without a
#: pause above 1,000 releases/s (a whole core, taken from Zenoh's own threads).
#: Twice the percentile, between 50 and 100 us, cost 10-12 % of a core more at
#: 5,000 releases/s for the same release error (docs/netem.md, "Release timing").
MIN_SPIN_NS = 20_000
MAX_SPIN_NS = 50_000
SPIN_NS = None
#: GIL switch interval set while a proxy runs (seconds; CPython's default is 0.005).
SWITCH_INTERVAL = 0.0002
#: Samples a subscription's channel holds before Zenoh drops (receive="channel").
RX_CAPACITY = 1 << 16
#: How raw messages reach the proxy (:attr:`ProxyConfig.receive`).
RECEIVE_MODES = ("callback", "channel")
#: The release thread's longest sleep (wall ns): it advances the process' heartbeat
#: (:attr:`DelayProxy.beat`) at least this often, with or without traffic.
BEAT_NS = 100_000_000


def _set_timer_slack(ns: int) -> None:
    """prctl(PR_SET_TIMERSLACK) for the calling thread (Linux; ignored elsewhere)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(29, ctypes.c_ulong(ns), 0, 0, 0)  # 29 = PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        pass


#: The kinds netem delays (the items a period bundle may carry).
_DELAYED = frozenset({"obs", "act"})


@dataclass(frozen=True)
class ProxyConfig:
    """The settings of one :class:`DelayProxy` (validated on construction).

    Attributes
    ----------
    run_id : str
        The run id (one key chunk).
    shard : (int, int)
        ``(K, N)``: this process serves shard K of N; used in the stats key and
        the admin replies.
    rate_hz : float
        Messages per second per link, for the default queue limits.
    horizon : float, optional
        Scenario duration, for the delay bounds.
    stats_period : float
        Seconds (wall) between stats publications.
    trace_path : path, optional
        Per-release CSV trace.
    max_future_ns, max_age_ns, max_bytes : int
        Timestamp sanity window (scenario ns) and payload limit for validation.
    base_dir : path, optional
        Where trace profiles given through the admin queryable are looked up.
    spin_ns : int, optional
        How long before a release the thread stops sleeping and spins; None
        (default) adapts it to the host (see ``MIN_SPIN_NS``, ``MAX_SPIN_NS``).
    receive : str
        ``callback`` (default): raw messages are handled in the bus'
        subscriber callbacks; ``channel``: they queue in the bus' channel and
        one thread per subscription handles them, so the transport's threads
        never wait for the GIL (:meth:`mascore.bus.Bus.subscribe`).
    bundle : bool
        True (default): every release batch goes out as one message per
        receiver on ``link/in/<dst>`` (:func:`mascore.wire.pack_bundle`);
        False: one message per release on its link key.
    grid_ns : int, optional
        The release grid of ``paper`` links, scenario ns (the agents'
        publication period, :class:`netem.wiring.TimeGrid`); default
        ``1e9 / rate_hz``.
    grid_offset_ns : int
        Its instants' offset (:attr:`netem.wiring.TimeGrid.release_offset_ns`).

    Raises
    ------
    ConfigError
        One line naming the field.
    """

    run_id: str
    shard: tuple[int, int] = (0, 1)
    rate_hz: float = 100.0
    horizon: float | None = None
    stats_period: float = 1.0
    trace_path: str | pathlib.Path | None = None
    max_future_ns: int = 1_000_000_000
    max_age_ns: int = 60_000_000_000
    max_bytes: int = wire.MAX_PAYLOAD
    base_dir: pathlib.Path | None = None
    spin_ns: int | None = SPIN_NS
    receive: str = "callback"
    bundle: bool = True
    grid_ns: int | None = None
    grid_offset_ns: int = 0

    def __post_init__(self) -> None:
        validators.run_id(self.run_id, "run_id")
        k_n = self.shard
        if not (isinstance(k_n, tuple) and len(k_n) == 2
                and all(isinstance(v, int) and not isinstance(v, bool) for v in k_n)
                and 0 <= k_n[0] < k_n[1]):
            raise ConfigError(f"shard: must be (K, N) with 0 <= K < N, got {k_n!r}")
        for name in ("rate_hz", "stats_period"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0 \
                    or v == float("inf"):
                raise ConfigError(f"{name}: must be a positive number, got {v!r}")
        if self.horizon is not None and not (isinstance(self.horizon, (int, float))
                                             and self.horizon > 0):
            raise ConfigError(f"horizon: must be a positive number or None, got {self.horizon!r}")
        for name in ("max_future_ns", "max_age_ns", "max_bytes"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ConfigError(f"{name}: must be a positive integer, got {v!r}")
        if self.spin_ns is not None and (isinstance(self.spin_ns, bool) or not isinstance(
                self.spin_ns, int) or not 0 <= self.spin_ns <= 100_000_000):
            raise ConfigError(f"spin_ns: must be None or an integer in 0..100000000, "
                              f"got {self.spin_ns!r}")
        if self.grid_ns is not None and (isinstance(self.grid_ns, bool) or not isinstance(
                self.grid_ns, int) or self.grid_ns <= 0):
            raise ConfigError(f"grid_ns: must be None or a positive integer, got {self.grid_ns!r}")
        if self.receive not in RECEIVE_MODES:
            raise ConfigError(f"receive: must be one of {', '.join(RECEIVE_MODES)}, "
                              f"got {self.receive!r}")


class DelayProxy:
    """The delay proxy around a :class:`Scheduler`.  Use as a context manager.

    Parameters
    ----------
    links : sequence of LinkSpec
        The links this process serves (already sharded).
    config : ProxyConfig
        Run id, shard, limits, trace, timing and receive mode.
    clock : ScenarioClock
    bus : mascore.bus.Bus
        Where to subscribe, publish and serve the admin queryable.
    all_links : sequence of LinkSpec, optional
        Every link of the scenario (to tell "another shard's link" from "no
        such link" in the admin queryable); defaults to ``links``.
    rerun : RerunSink, optional
    faults : sequence of scenario.faults.Fault
        The scenario's faults (checked); the proxy applies the network ones
        on its own links and announces them.
    announce : callable, optional
        Where a fault's begin or end is told (one line); default the log (INFO).
    beat : callable, optional
        The process' heartbeat (:meth:`mascore.status.NodeStatus.beat`): the
        release thread calls it on every pass of its loop, at least every
        ``BEAT_NS`` of wall clock (a stopped or stuck release thread stops it).
    """

    def __init__(
        self,
        links: Sequence[LinkSpec],
        config: ProxyConfig,
        *,
        clock: ScenarioClock,
        bus: Bus,
        all_links: Sequence[LinkSpec] | None = None,
        rerun: RerunSink | None = None,
        faults: Sequence[Fault] = (),
        announce: Callable[[str], None] | None = None,
        beat: Callable[[], None] | None = None,
    ) -> None:
        self.config = config
        self.beat: Callable[[], None] = beat or (lambda: None)
        self.run_id = run_id = config.run_id
        self.clock = clock
        self.serving_ns: int | None = None   # scenario ns its subscriptions were up
        self.bus = bus
        self.links = tuple(links)
        self.all_links = {l.name: l for l in (all_links if all_links is not None else links)}
        self.shard = config.shard
        self.shard_name = f"{config.shard[0]}/{config.shard[1]}"
        mine = {l.name for l in self.links}
        net = tuple(f for f in network_faults(faults) if mine.intersection(f.links))
        self.sched = Scheduler(self.links, rate_hz=config.rate_hz, horizon=config.horizon,
                               grid_ns=config.grid_ns, grid_offset_ns=config.grid_offset_ns,
                               faults=net)
        #: This process (a restarted netem has another): start time ns and pid.
        self.instance = f"{time.time_ns()}-{os.getpid()}"
        self.agent_ids = frozenset({0} | {l.src for l in self.all_links.values()}
                                   | {l.dst for l in self.all_links.values()})
        self._n_faults = len(tuple(faults))
        self.announce = announce or (lambda text: log.info("%s", text))
        self._news = Announcements(net)        # fault begins and ends still to announce
        self._fault_wake = threading.Event()
        self.rerun = rerun
        self.spin_ns = config.spin_ns
        self.spin_now_ns = config.spin_ns if config.spin_ns is not None else MAX_SPIN_NS
        # the release error's stages, per release instant: the release thread's wake
        # (when it had the GIL again, after its sleep and spin) against the instant; from
        # that wake to the end of the instant's last put; the bookkeeping after the puts
        # (the per-link error, Rerun's samples, the trace)
        self.stage_wake = ErrorStats()
        self.stage_puts = ErrorStats()
        self.stage_after = ErrorStats()
        self.rejects = wire.RejectCounter()
        self.bad_keys = 0
        self.handler_errors = 0
        self.wiring = build_wiring(run_id, self.links)
        # (kind, src) -> [(link name, out key, dst)]
        self._routes: dict[tuple[str, int], list[tuple[str, str, int]]] = {
            ks: [(r.link, r.link_key, r.dst) for r in rs] for ks, rs in self.wiring.fanout.items()}
        # src -> every route of that sender (where a bad period bundle is counted)
        self._sender_routes: dict[int, list[tuple[str, str, int]]] = {}
        for (_, src), rs in self._routes.items():
            self._sender_routes.setdefault(src, []).extend(rs)
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._subs: list[Subscription] = []
        self._queryable: Subscription | None = None
        trace_path = config.trace_path
        try:
            self._trace = open(trace_path, "w", buffering=1 << 16) if trace_path else None
        except OSError as exc:
            raise ConfigError(f"--trace: cannot write {str(trace_path)!r}: {exc.strerror}"
                              ) from None
        if self._trace:
            self._trace.write("link,seq,send_s,target_s,actual_s,error_ms\n")
        self._old_switch = None
        self.started_wall_ns: int | None = None
        self._put: dict[str, Callable[[bytes], Any]] = {}
        self._put_in: dict[int, Callable[[bytes], Any]] = {}
        self._publishers: list[Publisher] = []
        self._overflow_logged: dict[str, int] = {}

    # ------------------------------------------------------------------ lifecycle

    def _declare_publishers(self) -> None:
        """Declare every out key's publisher up front (no declaration on the hot path).

        The link keys block under congestion (``block=True``): the proxy must
        not add losses that the scenario did not ask for.
        """
        keys = ({wire.in_key(self.run_id, r.dst) for r in self.wiring.routes}
                if self.config.bundle else {r.link_key for r in self.wiring.routes})
        for key in sorted(keys):
            pub = self.bus.declare_publisher(key, block=True)
            self._publishers.append(pub)
            self._put[key] = pub.put
        if self.config.bundle:   # by receiver, for the release thread
            self._put_in = {r.dst: self._put[wire.in_key(self.run_id, r.dst)]
                            for r in self.wiring.routes}

    def start(self) -> "DelayProxy":
        self._old_switch = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL)
        self.started_wall_ns = time.time_ns()
        self._declare_publishers()
        # One process sees every raw key (and counts malformed keys); a shard listens
        # only to the senders of its own links.
        channel = RX_CAPACITY if self.config.receive == "channel" else None
        for expr in self.wiring.raw_subscriptions(every_sender=self.shard[1] == 1):
            self._subs.append(self.bus.subscribe(expr, self._on_raw, channel=channel))
        # from here on it keeps what it receives: a restarted netem's return (its "back")
        self.serving_ns = self.clock.now_ns()
        self._queryable = self.bus.declare_queryable(wire.admin_key(self.run_id),
                                                     self._on_query)
        self._skip_past_boundaries()
        for target, name in ((self._release_loop, "netem-release"),
                             (self._stats_loop, "netem-stats"),
                             (self._fault_loop, "netem-faults")):
            th = threading.Thread(target=target, name=name, daemon=True)
            th.start()
            self._threads.append(th)
        return self

    def stop(self) -> None:
        """Stop receiving, stop releasing, publish final stats, close the trace."""
        if self._stop.is_set():
            return
        for s in self._subs:
            s.close()
        self._subs.clear()
        if self._queryable is not None:
            self._queryable.close()
            self._queryable = None
        self._stop.set()
        self._wake.set()
        self._fault_wake.set()
        for th in self._threads:
            th.join(timeout=5.0)
        self._threads.clear()
        for pub in self._publishers:
            pub.close()
        self._publishers.clear()
        try:
            self.publish_stats(final=True)
        except Exception as exc:  # the session may be closing
            log.warning("final stats not published: %s", exc)
        if self.rerun is not None:
            self.rerun.close()
        if self._trace:
            self._trace.close()
            self._trace = None
        if self._old_switch is not None:
            sys.setswitchinterval(self._old_switch)

    def __enter__(self) -> "DelayProxy":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ input

    def _on_raw(self, key: str, payload: bytes) -> None:
        """The subscription's callback: :meth:`handle_raw`, which counts bad input itself.

        Anything else it raises is a programming error, not bad input: it is
        counted as ``handler_errors`` (in the stats) and logged with its
        traceback the first time; it never propagates into the transport's
        thread, which would lose the next messages too.
        """
        try:
            self.handle_raw(key, payload)
        except Exception:
            with self._lock:
                self.handler_errors += 1
                first = self.handler_errors == 1
            if first:
                log.exception("handling a message on %s failed (further failures only "
                              "counted, as handler_errors)", key)

    def handle_raw(self, key: str, payload: bytes) -> None:
        """Validate and schedule one raw message (the subscriber callback): a single
        message on ``raw/<kind>/<src>``, or a sender's period bundle on ``raw/out/<src>``
        (:func:`mascore.wire.out_key`), each of whose items is taken as if it had come
        on its own kind's key.  A bundle that is not one is counted once, on every link
        of its sender; a bad item is counted on its own and the others go on."""
        parts = key.rsplit("/", 2)
        kind = parts[-2] if len(parts) == 3 else ""
        try:
            src = int(parts[-1])
        except ValueError:
            self.bad_keys += 1
            return
        now = self.clock.now_ns()
        if kind == wire.OUT:
            routes = self._sender_routes.get(src)
            if routes is None:
                return  # a sender with no link on this shard
            try:
                items = wire.unpack_bundle(payload, max_bytes=self.config.max_bytes)
            except WireError as err:
                self._reject(err, routes)
                return
            accepted = []
            for k, s, p in items:
                if s != src or k not in _DELAYED:
                    self._reject(WireError("bad_sender" if s != src else "bad_kind",
                                           f"{k}/{s} in the bundle of {src}"), routes)
                    continue
                r = self._routes.get((k, src))
                if r is not None:       # else: that kind has no link on this shard
                    env = self._decode(k, src, p, now, r)
                    if env is not None:
                        accepted.append((k, p, env, r))
        else:
            routes = self._routes.get((kind, src))
            if routes is None:
                return  # a sender with no link on this shard
            env = self._decode(kind, src, payload, now, routes)
            if env is None:
                return
            accepted = [(kind, payload, env, routes)]
        wake = False
        with self._lock:
            sched = self.sched
            for kind, p, env, routes in accepted:
                self.rejects.accepted += 1
                for name, out_key, dst in routes:
                    item = (p, out_key, env.seq, env.t_ns, kind, src, dst)
                    for r in sched.offer(name, item, env.t_ns, now):
                        if r.release_ns == sched.next_release_ns():
                            wake = True
        if wake:
            self._wake.set()

    def _decode(self, kind: str, src: int, payload: bytes, now: int, routes):
        """The envelope of one message of ``kind`` from ``src``, or None (counted)."""
        cfg = self.config
        try:
            return wire.decode(payload, run=self.run_id, kinds=(kind,), senders={src: 1},
                               now_ns=now, max_future_ns=cfg.max_future_ns,
                               max_age_ns=cfg.max_age_ns, max_bytes=cfg.max_bytes)
        except WireError as err:
            self._reject(err, routes)
            return None

    def _reject(self, err: WireError, routes) -> None:
        with self._lock:
            self.rejects.reject(err)
            for name, _, _ in routes:
                self.sched.count_malformed(name, err.reason)

    # ------------------------------------------------------------------ release

    def _release_loop(self) -> None:
        _set_timer_slack(1000)  # this thread's sleeps wake within ~1 us of the timer, not 50
        clock = self.clock
        wall = clock.wall_ns
        sched = self.sched
        fixed = self.spin_ns is not None
        spin = self.spin_ns if fixed else MAX_SPIN_NS
        late = [0] * 64  # recent oversleeps (ns), for the adaptive spin window
        k = 0
        beat = self.beat
        while not self._stop.is_set():
            beat()
            self._wake.clear()
            with self._lock:
                nxt = sched.next_release_ns()
            if nxt is None:
                self._wake.wait(0.05)
                continue
            target_wall = clock.wall_of(nxt)
            now = wall()
            dt = target_wall - now
            if dt > spin:
                until = target_wall - spin
                if until - now > BEAT_NS:  # a far release: wake on the way, for the beat
                    self._wake.wait(BEAT_NS * 1e-9)
                    continue
                woken = self._wake.wait((until - now) * 1e-9)
                if not woken and not fixed:
                    # Spin for the 80th percentile of recent oversleeps.  On a loaded
                    # host they are bimodal (tens of us, or ms when preempted); no
                    # window rescues the preempted ones, so they are not chased.
                    late[k] = max(0, wall() - until)
                    k = (k + 1) & 63
                    spin = min(MAX_SPIN_NS, max(MIN_SPIN_NS, sorted(late)[51]))
                    self.spin_now_ns = spin
                continue  # re-read: an earlier message may have arrived
            while (woke := wall()) < target_wall:
                # Spin holding the GIL: the window (<= 50 us) is shorter than the switch
                # interval, and a sleep(0) per turn cost a system call and a GIL hand-off
                # each (a quarter of a core in the kernel at 5,000 releases/s).
                pass
            with self._lock:
                due = sched.due(max(clock.now_ns(), nxt))
            try:
                self._publish(due, woke - target_wall, woke)
            except Exception:  # keep releasing whatever one batch did
                log.exception("release of %d messages failed", len(due))

    def _publish(self, due, wake_ns: int | None = None, woke: int = 0) -> None:
        """Put every release of ``due``; with ``wake_ns`` (the release thread's wake against
        the instant, at wall ``woke``), the instant's stages go to ``release_stages``."""
        clock = self.clock
        put = self._put
        rerun = self.rerun
        trace = self._trace
        notes = []
        if self.config.bundle:
            # one bundle per receiver and release instant, stamped with it (a late
            # release loop may pop several instants at once)
            bundles: dict[tuple[int, int], list] = {}
            for rel, _, (payload, _, _, _, kind, src, dst) in due:
                bundles.setdefault((dst, rel), []).append((kind, src, payload))
            put_in = self._put_in
            for (dst, rel), items in bundles.items():
                try:
                    put_in[dst](wire.pack_bundle(items, rel))
                except Exception as exc:  # session closing; count as released, log once
                    log.warning("publish on %s failed: %s", wire.in_key(self.run_id, dst), exc)
        sent = clock.wall_ns()            # the last put (bundles), or before the first
        for rel, name, (payload, out_key, seq, send_ns, _, _, _) in due:
            if not self.config.bundle:
                try:
                    put[out_key](payload)
                except Exception as exc:  # session closing; count as released, log once
                    log.warning("publish on %s failed: %s", out_key, exc)
            actual_wall = clock.wall_ns()
            target_wall = clock.wall_of(rel)
            notes.append((name, target_wall, actual_wall))
            if rerun is not None or trace is not None:
                actual_t = int((actual_wall - clock.epoch_ns) * clock.scale)
                if rerun is not None:
                    st = self.sched.state(name)
                    # target: the paper's tau at the release instant on a paper link (the
                    # age its sample should have there), t_send's release delay otherwise
                    target = (st.profile_tau(rel * 1e-9) if st.paper
                              else (rel - send_ns) * 1e-9)
                    rerun.sample(name, rel if st.paper else send_ns, target,
                                 (actual_t - send_ns) * 1e-9)
                if trace is not None:
                    trace.write(f"{name},{seq},{send_ns * 1e-9:.9f},{rel * 1e-9:.9f},"
                                f"{actual_t * 1e-9:.9f},"
                                f"{(actual_wall - target_wall) * 1e-6:.4f}\n")
        if not self.config.bundle and notes:
            sent = notes[-1][2]             # singles: put one by one in the loop above
        done = clock.wall_ns()
        with self._lock:
            for name, tw, aw in notes:
                self.sched.note_release(name, tw, aw)
            if wake_ns is not None and due:
                self.stage_wake.add(wake_ns)
                self.stage_puts.add(sent - woke)
                self.stage_after.add(done - sent)

    # ------------------------------------------------------------------ stats

    def snapshot(self) -> dict:
        with self._lock:  # copies only: the percentiles' sorting happens outside the lock
            raw = self.sched.stats_snapshot()
            stage = {"wake": self.stage_wake.copy(), "puts": self.stage_puts.copy(),
                     "after": self.stage_after.copy()}
            rejected = {k: v for k, v in self.rejects.rejected.items() if v}
            accepted = self.rejects.accepted
        links = finish_stats(raw)
        stages = {k: v.as_dict() for k, v in stage.items()}
        return {
            "shard": self.shard_name,
            "instance": self.instance,
            "t": self.clock.now(),
            "wall_ns": time.time_ns(),
            "links_total": len(self.links),
            "accepted": accepted,
            "rejected": rejected,
            "bad_keys": self.bad_keys,
            "handler_errors": self.handler_errors,
            "spin_us": self.spin_now_ns / 1000.0,
            "release_stages": stages,
            "links": links,
        }

    def publish_stats(self, final: bool = False) -> dict:
        """Publish a :meth:`snapshot` on the stats key; ``final`` marks the one sent at stop."""
        snap = self.snapshot()
        snap["final"] = final
        for name, st in snap["links"].items():
            n = st["dropped_overflow"]
            if n > self._overflow_logged.get(name, 0):
                log.warning("link %s: %d messages dropped on overflow so far (queue limit %d)",
                            name, n, st["queue_limit"])
                self._overflow_logged[name] = n
        self.bus.publish(wire.stats_key(self.run_id, self.shard[0]),
                         msgpack.packb(snap, use_bin_type=True))
        if self.rerun is not None:
            self.rerun.flush(snap["t"], snap["links"], force=final)
        return snap

    def _stats_loop(self) -> None:
        try:  # bookkeeping never competes with a real-time release thread
            if os.sched_getscheduler(0) != os.SCHED_OTHER:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except (AttributeError, OSError):
            pass
        while not self._stop.wait(self.config.stats_period):
            try:
                self.publish_stats()
            except Exception:
                log.exception("stats publication failed")

    def summary_table(self) -> str:
        """A fixed-width table of every link's counters and release error."""
        snap = self.snapshot()
        head = (f"{'link':<12}{'in':>9}{'out':>9}{'loss':>7}{'ovfl':>7}{'bad':>6}{'dup':>6}"
                f"{'reord':>7}{'held':>6}{'err p50':>9}{'p99':>8}{'max':>8}  (ms)")
        lines = [head, "-" * len(head)]

        def ms(v: float) -> str:
            return f"{v * 1e-6:.3f}" if v == v else "-"

        for name, s in snap["links"].items():
            e = s["error"]
            lines.append(
                f"{name:<12}{s['in']:>9}{s['out']:>9}{s['dropped_loss']:>7}"
                f"{s['dropped_overflow']:>7}{s['malformed']:>6}{s['duplicated']:>6}"
                f"{s['reordered']:>7}{s['held']:>6}{ms(e['p50_ns']):>9}{ms(e['p99_ns']):>8}"
                f"{ms(e['max_ns']):>8}")
        hit = {name: {k: s[k] for k in FAULT_COUNTERS if s[k]}
               for name, s in snap["links"].items()}
        hit = {name: c for name, c in hit.items() if c}
        if hit:
            lines.append("faults: " + "; ".join(
                f"{name} " + ", ".join(f"{k} {v}" for k, v in c.items())
                for name, c in hit.items()))
        if snap["rejected"] or snap["bad_keys"]:
            rej = ", ".join(f"{k}={v}" for k, v in sorted(snap["rejected"].items()))
            lines.append(f"rejected: {rej or '-'}; bad keys: {snap['bad_keys']}")
        return "\n".join(lines)

    # ------------------------------------------------------------------ admin

    def handle_admin(self, request: bytes | None) -> dict | None:
        """Answer one admin request (:func:`netem.admin.handle_admin`); never raises.

        Parameters
        ----------
        request : bytes or None
            The JSON request (the query's payload); None or empty means ``get``.

        Returns
        -------
        dict or None
            The JSON reply; None when another shard answers.
        """
        return handle_admin(self, request)

    # ------------------------------------------------------------------ faults

    def next_fault_index(self) -> int:
        """The index the next fault added by the admin op gets (after the scenario's)."""
        with self._lock:
            return self._n_faults

    def add_fault(self, fault: Fault) -> tuple[str, ...]:
        """Add a checked network fault to the running schedule; its links on this shard."""
        with self._lock:
            self._n_faults = max(self._n_faults, fault.index + 1)
            mine = self.sched.add_fault(fault) if set(fault.links) & set(self.sched.links) \
                else ()
            if mine:
                self._news.add(fault, self.clock.now())
        if mine:
            log.info("fault %d added: %s", fault.index, ", ".join(mine))
            self._fault_wake.set()
        return mine

    def _skip_past_boundaries(self) -> None:
        """At start (a restarted netem too): what already began is in effect, not news."""
        with self._lock:
            lines = self._news.skip_past(self.clock.now())
        for line in lines:
            self.announce(line)

    def _fault_loop(self) -> None:
        """Announce each fault's begin and end at its scenario time (log and Rerun)."""
        clock = self.clock
        while not self._stop.is_set():
            self._fault_wake.clear()
            now_ns = clock.now_ns()
            with self._lock:
                due = self._news.due(now_ns)
                nxt = self._news.next_t()
            for b in due:
                self.announce(f"{b.text} (t = {b.t:g} s)")
                if self.rerun is not None:
                    self.rerun.event(b.t, b.text)
            if due:
                continue
            wait = 1.0 if nxt is None else (clock.wall_of(to_ns(nxt)) - clock.wall_ns()) * 1e-9
            self._fault_wake.wait(min(max(wait, 0.0), 1.0))

    def _on_query(self, payload: bytes) -> bytes | None:
        """The admin queryable's handler (on the bus' thread): JSON in, JSON out."""
        reply = self.handle_admin(payload)
        return None if reply is None else json.dumps(reply).encode()
