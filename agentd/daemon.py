"""The real-time agent daemon: one OS process per agent, on the wall clock, over a bus.

``agentd run SCENARIO --agent I --gains FILE --run-id ID --epoch-ns NS
--time-scale S --connect EP`` runs agent ``I`` (0 = the leader) of the
scenario.  Every tick ``k`` happens at scenario time ``t_k = k dt`` (``dt =
time_scale / tick_hz``), i.e. at the wall-clock deadline ``epoch + t_k / s``:
the loop sleeps until that *absolute* deadline, so lateness never accumulates
(no drift).  A tick that ends after the next deadline is an overrun; the
following ticks then run back to back until the loop has caught up, so the
model never skips time.

At each tick the loop takes the messages received since the previous tick
(handed over from Zenoh's threads through a lock-protected list), steps the
model (:mod:`agentd.model`) and publishes its outbox on the keys of
:mod:`mascore.wire`: ``raw/obs/<i>`` and ``raw/act/<i>`` (netem delays them per
link) and ``tel/<i>`` (undelayed telemetry for the monitor).  Send time is the
tick's nominal scenario time ``t_k`` (the vectors are the state at ``t_k``).

Every received message is validated by :func:`mascore.wire.decode` (run id,
kind, the sender expected on that key, dimension, finite values, send time
not too far in the future or the past) on the receiving thread; a rejected
message is counted under its reason and dropped, it never reaches the model.

A process that starts after the epoch first fast-forwards its model from
``t = 0`` (no messages, zero input: the plant has been running open loop
since the epoch) and then joins the grid.
"""

from __future__ import annotations

import functools
import gc
import json
import os
import resource
import signal
import sys
import threading
import time
from array import array
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from agentd import rrlog
from agentd.model import build_agent
from mascore import validators, wire
from mascore.bus import open_bus
from mascore.clock import ScenarioClock, check_epoch, wait_for_epoch
from mascore.errors import ConfigError, WireError
from mascore.host import host_steal, steal_fraction
from mascore.stop import StopRequest

__all__ = ["RunConfig", "AgentRuntime", "load_agent", "main", "percentiles_ms"]

#: Telemetry carries the running counters (``ctr_*``) every this many publications.
COUNTER_EVERY = 100
#: GIL switch interval while the daemon runs (seconds; CPython's default is 0.005).
SWITCH_INTERVAL = 0.0005


@dataclass(frozen=True)
class RunConfig:
    """Everything ``agentd run`` needs; an invalid one cannot be made (:class:`ConfigError`).

    Attributes
    ----------
    scenario : str
        Scenario file.
    agent : int
        Agent id (0 = leader).
    gains : str or None
        Gains file (required for followers).
    run_id : str
        Run id (part of every key and envelope).
    epoch_ns : int or None
        Wall-clock ns of scenario time 0, shared by the run.
    epoch_file : str or None
        Instead of ``epoch_ns``: wait (after the imports, the session and the
        gains are ready) until this file exists and read the epoch from it, a
        start barrier for launchers (write it atomically: temp file + rename).
    time_scale : float
        Scenario seconds per wall second (>= 1).
    connect : tuple of str
        Zenoh endpoints to connect to.
    mode : str
        Zenoh mode: ``client`` (default, through a router) or ``peer``.
    listen : tuple of str
        Endpoints to listen on (peer mode).
    tick_hz, publish_hz : float or None
        Loop and publication rates (wall clock); default the scenario's runtime.
    duration : float or None
        Exit at this scenario time; ``None`` runs until SIGINT/SIGTERM.
    rerun_url, rerun_save : str or None
        Rerun gRPC url, or an .rrd file; neither: no logging.
    recording_id : str or None
        The run's recording id (default: the run id).
    stats : str or None
        Write the final counters as JSON here.
    rt_priority : int
        If > 0, run the loop thread under ``SCHED_FIFO`` at this priority (Linux,
        needs CAP_SYS_NICE; refused permission is reported and the loop runs at
        normal priority).  The loop sleeps most of the time (a few % of a core),
        so it cannot starve the host.
    """

    scenario: str
    agent: int
    gains: str | None
    run_id: str
    epoch_ns: int | None
    time_scale: float = 1.0
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    mode: str = "client"
    listen: tuple[str, ...] = ()
    tick_hz: float | None = None
    publish_hz: float | None = None
    duration: float | None = None
    rerun_url: str | None = None
    rerun_save: str | None = None
    recording_id: str | None = None
    stats: str | None = None
    rt_priority: int = 0
    epoch_file: str | None = None

    def __post_init__(self) -> None:
        validators.run_id(self.run_id, "--run-id")
        validators.time_scale(self.time_scale, "--time-scale")
        check_epoch(self.epoch_ns, self.epoch_file)
        for name in ("tick_hz", "publish_hz", "duration"):
            if getattr(self, name) is not None:
                validators.positive(getattr(self, name), "--" + name.replace("_", "-"))
        validators.choice(self.mode, "--mode", ("client", "peer"))
        if self.mode == "client" and not self.connect:
            raise ConfigError("--connect: a client needs at least one router endpoint")
        if self.rerun_url and self.rerun_save:
            raise ConfigError("--rerun-url, --rerun-save: give one of them")
        if validators.integer(self.rt_priority, "--rt-priority") not in range(100):
            raise ConfigError(f"--rt-priority: must be 0 (off) .. 99, got {self.rt_priority}")

    def check(self) -> "RunConfig":
        """The config itself: it was validated when it was made (kept for callers)."""
        return self


def set_realtime(priority: int) -> str | None:
    """SCHED_FIFO for the calling thread; returns an error text instead of raising."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as e:
        return str(e)
    return None


def load_agent(cfg: RunConfig):
    """Load scenario and gains and build the model; every refusal is a ConfigError.

    Returns ``(scenario, model, dt)``.
    """
    from design.scenario import load_scenario

    scn = load_scenario(cfg.scenario)
    tick_hz = cfg.tick_hz or scn.runtime.tick_hz
    publish_hz = cfg.publish_hz or scn.runtime.publish_hz
    if publish_hz > tick_hz:
        raise ConfigError(f"--publish-hz: {publish_hz} exceeds the tick rate {tick_hz}")
    every = max(1, int(round(tick_hz / publish_hz)))
    dt = cfg.time_scale / tick_hz
    if cfg.agent != 0 and cfg.agent not in scn.ids:
        ids = ", ".join(str(i) for i in (0, *scn.ids))
        raise ConfigError(f"--agent: {cfg.agent} is not in scenario {scn.name!r} (agents {ids})")
    gains = None
    if cfg.gains is not None:
        if not Path(cfg.gains).is_file():
            raise ConfigError(f"--gains: {cfg.gains}: no such file")
        from design.gains import load_gains

        gains = load_gains(cfg.gains, scn)
    elif cfg.agent != 0:
        raise ConfigError(f"--gains: follower {cfg.agent} needs a gains file")
    model = build_agent(scn, cfg.agent, gains, dt, publish_every=every)
    return scn, model, dt


def percentiles_ms(values_ns) -> dict:
    """p50/p99/max (ms) of a sequence of ns values."""
    a = np.frombuffer(values_ns, dtype=np.int64) if isinstance(values_ns, array) else np.asarray(values_ns)
    if a.size == 0:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    return {"p50": float(np.percentile(a, 50)) / 1e6, "p99": float(np.percentile(a, 99)) / 1e6,
            "max": float(a.max()) / 1e6, "n": int(a.size)}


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
    run_id : str
        The run id.
    dt : float
        Scenario seconds per tick.
    logger : rrlog.BackgroundLogger, optional
        Rerun logging (off when None).
    sleep : callable
        ``sleep(seconds)``; injected for tests.
    """

    def __init__(self, model, bus, clock: ScenarioClock, run_id: str, dt: float,
                 logger: rrlog.BackgroundLogger | None = None,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.model = model
        self.bus = bus
        self.clock = clock
        self.run = run_id
        self.dt = dt
        self.dt_ns = dt * 1e9
        self.logger = logger
        self.sleep = sleep
        self.id = model.id
        self.state = model.initial_state()
        self.k = 0
        self._lock = threading.Lock()
        self._inbox: list = []
        self.counters: dict[str, wire.RejectCounter] = {}
        self.seq = {"obs": 0, "act": 0, "tel": 0}
        self.lateness_ns = array("q")
        self.overruns = 0
        self.catch_up_ticks = 0
        self.log_submit_ns = 0
        self.log_submits = 0
        self.publish_errors = 0
        self.held_back = 0          # message-ticks held for a later tick (arrived after t_k)
        self._publications = 0
        self.stop_requested = threading.Event()
        self._subs: list = []
        self.started_wall_ns = 0
        self.cpu0 = os.times()
        self.steal0: tuple[int, int] | None = None      # read at the first tick

    # -- receiving (runs on the transport's threads) -----------------------

    def link_keys(self) -> list[tuple[str, str, int]]:
        """``(key, kind, src)`` of every in-link of this agent."""
        keys = [(wire.link_key(self.run, "obs", s, self.id), "obs", s) for s in self.model.in_links]
        if self.id != 0:
            keys.append((wire.link_key(self.run, "act", self.id, self.id), "act", self.id))
        return keys

    def out_keys(self) -> list[str]:
        kinds = ("obs",) if self.id == 0 else ("obs", "act")
        return [wire.raw_key(self.run, k, self.id) for k in kinds] + [wire.tel_key(self.run, self.id)]

    def declare_publishers(self) -> None:
        """Declare the publishers before the first tick (Zenoh drops the first puts of
        a publisher declared on the spot while its routes are being set up)."""
        declare = getattr(self.bus, "declare_publisher", None)
        if declare is not None:
            for key in self.out_keys():
                declare(key)

    def subscribe(self) -> None:
        for key, kind, src in self.link_keys():
            counter = wire.RejectCounter()
            self.counters[f"{kind}_{src}"] = counter
            self._subs.append(self.bus.subscribe(key, self._handler(kind, src, counter)))

    def _handler(self, kind: str, src: int, counter: wire.RejectCounter):
        kinds = (kind,)
        senders = {src: 1}
        dims = self.model.dims

        def on_message(key: str, payload: bytes) -> None:
            arrived = self.clock.now_ns()
            try:
                env = wire.decode(payload, run=self.run, kinds=kinds, senders=senders, dims=dims,
                                  now_ns=arrived)
            except WireError as err:
                with self._lock:
                    counter.reject(err)
                return
            except Exception:                       # never let a message kill the thread
                with self._lock:
                    counter.rejected["not_msgpack"] = counter.rejected.get("not_msgpack", 0) + 1
                return
            with self._lock:
                counter.accepted += 1
                self._inbox.append((arrived, env))

        return on_message

    def take_inbox(self, t_ns: int | None = None) -> list:
        """Messages that arrived by scenario time ``t_ns`` (all when None).

        A late tick (nominal time ``t_k``, running after it) must not see what
        arrived after ``t_k``: that would use samples before netem's release
        time; they wait for the tick they arrived in.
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
        if later is not None:
            self.held_back += len(later)
        return [env for _, env in box]

    # -- the loop -----------------------------------------------------------

    def t_ns(self, k: int) -> int:
        return int(round(k * self.dt_ns))

    def publish(self, t_ns: int, outbox) -> None:
        run, i = self.run, self.id
        for ob in outbox:
            kind = ob.kind
            key = wire.tel_key(run, i) if kind == "tel" else wire.raw_key(run, kind, i)
            # lists of Python floats: wire.pack converts element by element, which is
            # several times slower on numpy arrays
            aux = {k: v.tolist() for k, v in ob.aux.items()} if ob.aux else None
            payload = wire.pack(run, kind, i, self.seq[kind], t_ns, ob.x.tolist(), aux)
            self.seq[kind] += 1
            try:
                self.bus.publish(key, payload)
            except Exception:
                self.publish_errors += 1

    def fast_forward(self) -> None:
        """Bring a late-started model to the current tick (open loop, nothing published)."""
        now = self.clock.now_ns()
        if now <= 0:
            return
        k_now = int(now // self.dt_ns)
        while self.k < k_now:
            self.state, _ = self.model.step(self.k * self.dt, self.state, ())
            self.k += 1
            self.catch_up_ticks += 1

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
            "ctr_lateness_ms": np.array([0.0 if lateness_ns is None else lateness_ns / 1e6]),
        }

    def tick(self, k: int, lateness_ns: int | None = None) -> None:
        """Step the model at tick ``k`` with the inbox, publish, log."""
        t = k * self.dt
        t_ns = self.t_ns(k)
        inbox = self.take_inbox(t_ns)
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
        """Run ticks on absolute wall-clock deadlines until stopped or ``duration``."""
        clock = self.clock
        wall = clock.wall_ns
        self.started_wall_ns = wall()
        self.cpu0 = os.times()
        self.fast_forward()
        ticks = 0
        while not self.stop_requested.is_set():
            k = self.k
            t_ns = self.t_ns(k)
            if duration is not None and t_ns >= duration * 1e9 - 1:
                break
            if max_ticks is not None and ticks >= max_ticks:
                break
            deadline = clock.wall_of(t_ns)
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
            self.tick(k, late)
            self.k = k + 1
            ticks += 1
            if wall() > clock.wall_of(self.t_ns(k + 1)):
                self.overruns += 1

    def close(self) -> None:
        for s in self._subs:
            try:
                s.close()
            except Exception:
                pass
        self._subs.clear()

    # -- reporting ----------------------------------------------------------

    def stats(self) -> dict:
        t1 = os.times()
        wall_s = max(1e-9, (self.clock.wall_ns() - self.started_wall_ns) * 1e-9) \
            if self.started_wall_ns else 0.0
        cpu_s = (t1.user - self.cpu0.user) + (t1.system - self.cpu0.system)
        with self._lock:
            links = {name: c.as_dict() for name, c in self.counters.items()}
        accepted = sum(c["accepted"] for c in links.values())
        rejected: dict[str, int] = {}
        for c in links.values():
            for r, n in c["rejected"].items():
                rejected[r] = rejected.get(r, 0) + n
        st = self.state
        out = {
            "agent": self.id,
            "run": self.run,
            "ticks": self.k,
            "scenario_time": self.k * self.dt,
            "catch_up_ticks": self.catch_up_ticks,
            "overruns": self.overruns,
            "lateness_ms": percentiles_ms(self.lateness_ns),
            "published": dict(self.seq),
            "publish_errors": self.publish_errors,
            "held_back": self.held_back,
            "wire": {"accepted": accepted, "rejected": rejected,
                     "total_rejected": sum(rejected.values()), "links": links},
            "model": {"stale": dict(st.stale), "unexpected": st.unexpected},
            "wall_seconds": wall_s,
            "cpu_seconds": cpu_s,
            "cpu_fraction": cpu_s / wall_s if wall_s else None,
            # CPU the hypervisor stole from the whole host while the loop ran (None: unknown)
            "host_steal_fraction": _finite(steal_fraction(self.steal0, host_steal())),
            "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        }
        if self.logger is not None:
            lg = self.logger.stats()
            lg["loop_us_per_publish_tick"] = (self.log_submit_ns / 1e3 / self.log_submits
                                              if self.log_submits else 0.0)
            out["rerun"] = lg
        return out


def _finite(v: float) -> float | None:
    return v if v == v else None


def summary_line(s: dict) -> str:
    lat = s["lateness_ms"]

    def f(v):
        return "n/a" if v is None else f"{v:.3f}"

    rej = ", ".join(f"{r} {n}" for r, n in s["wire"]["rejected"].items() if n) or "none"
    line = (f"agent {s['agent']}: {s['ticks']} ticks to t={s['scenario_time']:.3f} s, "
            f"{s['overruns']} overruns, lateness ms p50 {f(lat['p50'])} p99 {f(lat['p99'])} "
            f"max {f(lat['max'])}; published obs {s['published']['obs']} act "
            f"{s['published']['act']} tel {s['published']['tel']}; accepted "
            f"{s['wire']['accepted']}, rejected {s['wire']['total_rejected']} ({rej}); "
            f"stale {sum(s['model']['stale'].values())}; cpu {100 * (s['cpu_fraction'] or 0):.2f} %; "
            f"rss {s['max_rss_mb']:.0f} MB")
    if s.get("host_steal_fraction") is not None:
        line += f"; host steal {100 * s['host_steal_fraction']:.1f} %"
    if "rerun" in s:
        r = s["rerun"]
        line += (f"; rerun {r['records']} records ({r['dropped']} dropped), loop "
                 f"{r['loop_us_per_publish_tick']:.1f} us, thread {r['thread_us_per_record']:.1f} us per record")
    return line


def main(cfg: RunConfig, out=sys.stdout) -> int:
    """``agentd run``: returns the exit code (2 for refused input)."""
    cfg.check()
    scn, model, dt = load_agent(cfg)
    # Zenoh's callback threads must not hold the loop off for CPython's default 5 ms.
    sys.setswitchinterval(SWITCH_INTERVAL)

    if cfg.rt_priority:
        # Before the session opens: Zenoh's threads inherit the policy, so a thread
        # holding the GIL is not preempted by the host's load while the loop waits for
        # it (priority inversion).  The Rerun thread lowers itself back (rrlog).
        err = set_realtime(cfg.rt_priority)
        if err:
            print(f"agent {cfg.agent}: --rt-priority {cfg.rt_priority}: not applied ({err}); "
                  "running at normal priority", file=sys.stderr, flush=True)
    stop = StopRequest()       # not threading.Event: see mascore.stop
    old = {s: signal.signal(s, stop.handler) for s in (signal.SIGINT, signal.SIGTERM)}
    rec = None
    logger = None
    rt = None
    try:
        if cfg.rerun_url or cfg.rerun_save:
            rec = rrlog.open_recording(cfg.recording_id or cfg.run_id, cfg.rerun_url,
                                       cfg.rerun_save)
            logger = rrlog.BackgroundLogger(rec)
        with open_bus(cfg.connect, cfg.mode, cfg.listen) as bus:
            epoch = cfg.epoch_ns
            if epoch is None:
                print(f"agent {cfg.agent}: ready, waiting for the epoch in {cfg.epoch_file}",
                      file=out, flush=True)
                epoch = wait_for_epoch(cfg.epoch_file, stop)
                if epoch is None:
                    print(f"agent {cfg.agent}: stopped before the epoch was given", file=out,
                          flush=True)
                    return 0
            clock = ScenarioClock(epoch, cfg.time_scale)
            rt = AgentRuntime(model, bus, clock, cfg.run_id, dt, logger)
            rt.stop_requested = stop
            try:
                bus.declare_token(wire.alive_key(cfg.run_id, cfg.agent))
                rt.declare_publishers()
                rt.subscribe()
                kind = "leader" if cfg.agent == 0 else "follower"
                print(f"agent {cfg.agent}: up ({kind} of {scn.name!r}, run {cfg.run_id}, "
                      f"tick {1 / (dt / cfg.time_scale):g} Hz, dt {dt:g} s scenario, publish "
                      f"every {model.publish_every} ticks, in-links {list(model.in_links)})",
                      file=out, flush=True)
                gc.collect()
                gc.freeze()          # the set-up's objects are never scanned again
                late = clock.now()
                if late > 0:
                    print(f"agent {cfg.agent}: started {late:.3f} s (scenario) after the epoch: "
                          f"the model is fast-forwarded open loop from t = 0", file=sys.stderr,
                          flush=True)
                rt.run_loop(cfg.duration)
            finally:
                rt.close()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if logger is not None:
            logger.close()
    stats = rt.stats()
    print(summary_line(stats), file=out, flush=True)
    if cfg.stats:
        Path(cfg.stats).write_text(json.dumps(stats, indent=1) + "\n")
    return 0
