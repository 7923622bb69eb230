"""The processes of a ``netem stress`` run: routers, proxies, publisher, receiver.

:func:`run_stress` runs one path (the proxy, or the floor alone with
``--direct``); :func:`run_paired` runs both, the publisher alternating between
them (:mod:`netem.stress.schedule`).  Both start the processes (see
:mod:`netem.stress` for the topologies), collect the arrivals and the proxies'
stats, read the serving processes' CPU and the host's steal over each path's
segments, stop everything and hand each path's observations to
:func:`netem.stress.analyse.analyse`.
"""

from __future__ import annotations

import gc
import math
import multiprocessing as mp
import os
import pathlib
import queue
import signal
import socket
import subprocess
import sys
import tempfile
import time

from mascore import wire
from mascore.errors import WireError
from mascore.host import host_steal
from netem.stress.analyse import RunReadings, analyse
from netem.stress.paired import Paired, floor_config
from netem.stress.publisher import publish, set_fifo
from netem.stress.report import StressResult
from netem.stress.scenario import scenario_toml
from netem.stress.schedule import segments, warm_offset
from netem.stress.spec import StressConfig

__all__ = ["run_stress", "run_paired", "free_port"]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _read_hwm_kb(pid: int) -> int | None:
    try:
        for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _read_cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a process so far."""
    try:
        fields = pathlib.Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _wait_listening(port: int, proc: subprocess.Popen, log_f, what: str,
                    timeout: float) -> None:
    """Until ``proc`` accepts TCP connections on ``port`` (RuntimeError if it exits first)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            log_f.seek(0)
            raise RuntimeError(f"{what} exited with {proc.returncode} before listening on "
                               f"port {port}: {log_f.read()[-2000:]}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"{what}: not listening on port {port} after {timeout:g} s")


def _proxy_command(cfg: StressConfig, scn: pathlib.Path, run_id: str, epoch_ns: int,
                   endpoint: str, k: int) -> list[str]:
    """``netem run`` for shard ``k``: the router itself (one shard) or a client of it."""
    cmd = [sys.executable, "-m", "netem.cli", "run", str(scn), "--run-id", run_id,
           "--epoch-ns", str(epoch_ns), "--time-scale", "1", "--stats-period", "0.5"]
    if cfg.shards == 1:
        cmd += ["--listen", endpoint]
    else:
        cmd += ["--connect", endpoint, "--shard", f"{k}/{cfg.shards}"]
    if cfg.rt_priority:
        cmd += ["--rt-priority", str(cfg.rt_priority)]
    if cfg.nice:
        cmd += ["--nice", str(cfg.nice)]
    if cfg.spin_us is not None:
        cmd += ["--spin-us", str(cfg.spin_us)]
    if cfg.receive is not None:
        cmd += ["--receive", cfg.receive]
    return cmd


def _sleep_until(wall_ns: int) -> None:
    dt = (wall_ns - time.time_ns()) * 1e-9
    if dt > 0:
        time.sleep(dt)


def _deliveries(arrivals: list[tuple[int, str, bytes]]) -> list[tuple[int, bytes]]:
    """Each arrival's items: a netem bundle's, one by one; a raw message as it came."""
    out: list[tuple[int, bytes]] = []
    for t, key, payload in arrivals:
        try:
            out.extend((t, item) for _, _, _, item in wire.deliveries(key, payload))
        except WireError:
            out.append((t, payload))   # a raw key (the floor); undecodable ones are counted
    return out


class _Usage:
    """CPU of one path's serving processes and the host's steal, over that path's segments."""

    def __init__(self, procs: list[subprocess.Popen]) -> None:
        self.procs = procs
        self.cpu = [0.0] * len(procs)
        self.steal = [0, 0]
        self.seconds = 0.0
        self._at: tuple | None = None

    def begin(self) -> None:
        self._at = ([_read_cpu_s(p.pid) for p in self.procs], host_steal())

    def end(self, seconds: float) -> None:
        """Close the window opened by :meth:`begin`; it carried ``seconds`` of traffic."""
        cpu0, st0 = self._at
        for i, (a, b) in enumerate(zip(cpu0, (_read_cpu_s(p.pid) for p in self.procs))):
            if a is not None and b is not None:
                self.cpu[i] += b - a
        st1 = host_steal()
        if st0 is not None and st1 is not None:
            self.steal[0] += st1[0] - st0[0]
            self.steal[1] += st1[1] - st0[1]
        self.seconds += seconds

    @property
    def share(self) -> float:
        """The busiest process' CPU per second of traffic, fraction of one core."""
        return max(self.cpu) / self.seconds if self.procs and self.seconds > 0 else math.nan

    @property
    def steal_fraction(self) -> float:
        return self.steal[0] / self.steal[1] if self.steal[1] > 0 else math.nan


def _set_own_scheduling(cfg: StressConfig) -> tuple[int, int | None]:
    """nice and SCHED_FIFO for this process (the receiver), inherited by the children."""
    old_nice = os.getpriority(os.PRIO_PROCESS, 0)
    if cfg.nice:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, cfg.nice)
        except OSError as exc:
            print(f"netem stress: --nice {cfg.nice} not applied ({exc})", file=sys.stderr)
    old_policy = set_fifo(cfg.rt_priority) if cfg.rt_priority else None
    return old_nice, old_policy


def _restore_scheduling(cfg: StressConfig, old_nice: int, old_policy: int | None) -> None:
    if cfg.nice:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, old_nice)
        except OSError:
            pass
    if old_policy is not None:
        try:
            os.sched_setscheduler(0, old_policy, os.sched_param(0))
        except OSError:
            pass


def run_stress(config: StressConfig) -> StressResult:
    """Run one stress experiment, one path, and return its measurements.

    The topology follows the config (:attr:`StressConfig.topology`): ``--direct``
    is ``publisher -> router -> receiver`` through a standalone router process
    (:mod:`netem.stress.router`); one shard is ``publisher -> proxy -> receiver``
    with the proxy as the run's router (``netem run --listen``, as in
    ``deploy/run_cluster.sh``); several shards are clients of a standalone router.

    Parameters
    ----------
    config : StressConfig
        The run (validated when it was built).

    Returns
    -------
    StressResult
    """
    path = "floor" if config.direct else "proxy"
    return _run(config, (path,))[path]


def run_paired(config: StressConfig) -> Paired:
    """The proxy and its floor in one run, the publisher alternating between them.

    Parameters
    ----------
    config : StressConfig
        The proxy's run (not ``direct``); the floor is :func:`floor_config` of it.

    Returns
    -------
    Paired
    """
    if config.direct:
        raise ValueError("run_paired: the config is the proxy's, not direct")
    res = _run(config, ("floor", "proxy"))
    return Paired(floor=res["floor"], proxy=res["proxy"])


def _run(cfg: StressConfig, paths: tuple[str, ...]) -> dict[str, StressResult]:
    """The processes of ``paths`` (``floor``, ``proxy``), the traffic, the analysis."""
    from mascore.bus import ZenohBus

    links, rate, duration, shards = cfg.links, cfg.rate, cfg.duration, cfg.shards
    ports = {p: (cfg.port if cfg.port and p == paths[-1] else free_port()) for p in paths}
    endpoints = {p: f"tcp/127.0.0.1:{ports[p]}" for p in paths}
    run_ids = {p: f"stress{os.getpid()}x{ports[p]}" for p in paths}
    epoch_ns = time.time_ns()
    srcs = list(range(links))
    schedule = segments(paths, duration, cfg.segment, cfg.max_delay)

    arrivals: dict[str, list[tuple[int, str, bytes]]] = {p: [] for p in paths}
    seen_shards: dict[str, dict] = {}
    procs: list[subprocess.Popen] = []      # the proxies
    proxy_logs: list = []
    serving: dict[str, list[subprocess.Popen]] = {p: [] for p in paths}
    children: list[subprocess.Popen] = []   # every process to stop, routers first in it
    logs: list = []
    buses: list = []
    tmp = tempfile.TemporaryDirectory(prefix="netem-stress-")
    # This process (the receiver) first: the routers and proxies inherit the scheduling.
    old_nice, old_policy = _set_own_scheduling(cfg)

    def spawn(cmd: list[str], name: str) -> tuple[subprocess.Popen, object]:
        log_f = open(pathlib.Path(tmp.name) / f"{name}.log", "w+")
        logs.append(log_f)
        p = subprocess.Popen(cmd, stdout=log_f, stderr=subprocess.STDOUT)
        children.append(p)
        return p, log_f

    def router(path: str) -> subprocess.Popen:
        p, lf = spawn([sys.executable, "-m", "netem.stress.router", endpoints[path]],
                      f"router-{path}")
        _wait_listening(ports[path], p, lf, "the stress router", cfg.ready_timeout)
        return p

    try:
        if "floor" in paths:
            serving["floor"].append(router("floor"))
        if "proxy" in paths:
            if shards > 1:
                router("proxy")
            scn = pathlib.Path(tmp.name) / "stress.toml"
            scn.write_text(scenario_toml(links, cfg.profile, rate / links, duration,
                                         cfg.impairments.to_table()))
            for k in range(shards):
                p, plog = spawn(_proxy_command(cfg, scn, run_ids["proxy"], epoch_ns,
                                               endpoints["proxy"], k), f"proxy{k}")
                procs.append(p)
                proxy_logs.append(plog)
            serving["proxy"] = procs
            if shards == 1:
                _wait_listening(ports["proxy"], procs[0], proxy_logs[0], "netem run --listen",
                                cfg.ready_timeout)

        def on_stats(key: str, payload: bytes) -> None:
            import msgpack

            try:
                d = msgpack.unpackb(payload, raw=False)
                seen_shards[str(d["shard"])] = d
            except (ValueError, TypeError, KeyError, msgpack.UnpackException):
                pass

        subs = []
        for path in paths:
            bus = ZenohBus(connect=(endpoints[path],))
            buses.append(bus)
            got = arrivals[path]

            def on_arrival(key: str, payload: bytes, got=got) -> None:
                # The same on every path: the time first, the decoding after the run.
                got.append((time.time_ns(), key, payload))

            # The raw obs keys (the floor), or every delayed copy netem publishes.
            expr = (wire.raw_key(run_ids[path], "obs", "*") if path == "floor"
                    else wire.link_expr(run_ids[path]))
            subs.append(bus.subscribe(expr, on_arrival))
            if path == "proxy":
                stats_sub = bus.subscribe(wire.stats_expr(run_ids[path]), on_stats)
        deadline = time.monotonic() + cfg.ready_timeout
        want = {f"{k}/{shards}" for k in range(shards)} if "proxy" in paths else set()
        while not want <= set(seen_shards):
            for p, lf in zip(procs, proxy_logs):
                if p.poll() is not None:
                    lf.seek(0)
                    raise RuntimeError(f"netem run exited with {p.returncode}: "
                                       f"{lf.read()[-2000:]}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"proxies not ready after {cfg.ready_timeout} s "
                                   f"(seen {sorted(seen_shards)})")
            time.sleep(0.05)
        time.sleep(0.5)  # let the subscriptions propagate through the routers

        # The receiver keeps every arrival: a full collection over them held its
        # callbacks up for ~10 ms at a time, on whichever path was sending.
        gc.collect()
        gc.disable()
        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        start_wall = time.time_ns() + int(1.5e9)  # the child needs time to import and connect
        pub = ctx.Process(target=publish, args=(
            {p: (endpoints[p], run_ids[p]) for p in paths}, epoch_ns, srcs, rate, start_wall,
            [(s.path, s.start, s.end) for s in schedule], cfg.n_floats, q, cfg.rt_priority,
            cfg.nice))
        pub.start()
        usage = {p: _Usage(serving[p]) for p in paths}
        for i, seg in enumerate(schedule):
            # A proxy segment's work ends max_delay after its last message was sent.
            tail = cfg.max_delay if seg.path == "proxy" else 0.0
            nxt = schedule[i + 1].start if i + 1 < len(schedule) else math.inf
            _sleep_until(start_wall + int(seg.start * 1e9))
            usage[seg.path].begin()
            _sleep_until(start_wall + int(min(seg.end + tail, nxt) * 1e9))
            usage[seg.path].end(seg.length)
        pub_result = None
        while pub_result is None:
            try:
                pub_result = q.get(timeout=0.5)
            except queue.Empty:
                if not pub.is_alive():
                    raise RuntimeError(f"the publisher exited with {pub.exitcode} "
                                       "before reporting") from None
        pub.join(timeout=10.0)
        time.sleep(cfg.max_delay + 0.5)  # drain: the last messages are still held
        for _ in range(120):  # ... and, behind a backlog, still coming: wait for quiet
            n = sum(len(a) for a in arrivals.values())
            time.sleep(0.5)
            if sum(len(a) for a in arrivals.values()) == n:
                break
        rss = tuple(v for v in (_read_hwm_kb(p.pid) for p in procs) if v is not None)
        for s in subs:
            s.close()
        # The proxies publish their final stats as they stop (the loss accounting uses
        # them); a proxy that is the router delivers them before its session closes.
        for p in procs:
            p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=15.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        deadline = time.monotonic() + 3.0
        while (not all(d.get("final") for d in seen_shards.values())
               and time.monotonic() < deadline):
            time.sleep(0.05)
        if "proxy" in paths:
            stats_sub.close()
        if cfg.verbose:
            for lf in logs:
                lf.seek(0)
                sys.stdout.write(lf.read())
    finally:
        gc.enable()
        for bus in buses:
            bus.close()
        for p in reversed(children):     # the proxies, then the routers
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=10.0)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        for lf in logs:
            lf.close()
        tmp.cleanup()
        _restore_scheduling(cfg, old_nice, old_policy)

    out = {}
    load = os.getloadavg()
    for path in paths:
        warm_ns = int(warm_offset(schedule, path, cfg.warmup) * 1e9) + (start_wall - epoch_ns)
        proxy = path == "proxy"
        u = usage[path]
        last_end = max(s.end for s in schedule if s.path == path)
        due_by = start_wall + int((last_end + (cfg.max_delay if proxy else 0.0)) * 1e9)
        readings = RunReadings(epoch_ns=epoch_ns, warm_ns=warm_ns,
                               rss_peak_kb=rss if proxy else (),
                               cpu_s=sum(u.cpu) if proxy else None, load=load,
                               steal=u.steal_fraction, cpu_share=u.share,
                               traffic_s=sum(s.length for s in schedule if s.path == path),
                               due_by_ns=due_by)
        out[path] = analyse(_deliveries(arrivals[path]), pub_result[path],
                            seen_shards if proxy else {},
                            cfg if proxy or cfg.direct else floor_config(cfg), readings)
    return out
