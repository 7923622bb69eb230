"""The processes of a ``netem stress`` run: router, proxies, publisher, receiver.

:func:`run_stress` starts them (see :mod:`netem.stress` for what runs and in
which topology), collects the arrivals and the proxies' stats, stops
everything and hands the observations to :func:`netem.stress.analyse.analyse`.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import pathlib
import signal
import socket
import subprocess
import sys
import tempfile
import time

from mascore import wire
from mascore.errors import WireError
from mascore.host import host_steal, steal_fraction
from netem.stress.analyse import RunReadings, analyse
from netem.stress.report import StressResult
from netem.stress.scenario import scenario_toml
from netem.stress.spec import StressConfig

__all__ = ["run_stress", "free_port"]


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


def _set_fifo(priority: int) -> int | None:
    """SCHED_FIFO for the calling thread; returns the previous policy (None if refused)."""
    try:
        old = os.sched_getscheduler(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return old
    except (AttributeError, OSError) as exc:
        print(f"netem stress: SCHED_FIFO {priority} not applied ({exc})", file=sys.stderr)
        return None


def _read_cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a process so far."""
    try:
        fields = pathlib.Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _publisher(connect: str, run_id: str, epoch_ns: int, srcs: list[int], rate: float,
               start_wall_ns: int, duration: float, n_floats: int, q,
               rt_priority: int = 0, nice: int = 0) -> None:
    """Child process: send ``rate`` msg/s round-robin over ``srcs`` for ``duration`` s."""
    if rt_priority:
        _set_fifo(rt_priority)
    if nice:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
        except OSError:
            pass
    from mascore.bus import ZenohBus
    from mascore.clock import ScenarioClock

    clock = ScenarioClock(epoch_ns=epoch_ns, scale=1.0)
    keys = [wire.raw_key(run_id, "obs", s) for s in srcs]
    vec = [0.5] * n_floats
    seqs = [0] * len(srcs)
    sent = 0
    total = int(rate * duration)
    period_ns = 1e9 / rate
    with ZenohBus(connect=(connect,)) as bus:
        pubs = [bus.declare_publisher(k, block=True) for k in keys]
        puts = [p.put for p in pubs]
        while time.time_ns() < start_wall_ns:
            time.sleep(0.001)
        pack = wire.pack
        n = len(srcs)
        while sent < total:
            now = time.time_ns()
            due = min(total, int((now - start_wall_ns) / period_ns) + 1)
            while sent < due:
                j = sent % n
                puts[j](pack(run_id, "obs", srcs[j], seqs[j], clock.now_ns(), vec))
                seqs[j] += 1
                sent += 1
            nxt = start_wall_ns + sent * period_ns
            dt = (nxt - time.time_ns()) * 1e-9
            if dt > 0:
                time.sleep(dt)
        time.sleep(0.2)
    q.put({"sent": sent, "per_src": dict(zip(srcs, seqs))})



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


def _set_own_scheduling(cfg: StressConfig) -> tuple[int, int | None]:
    """nice and SCHED_FIFO for this process (the receiver), inherited by the children."""
    old_nice = os.getpriority(os.PRIO_PROCESS, 0)
    if cfg.nice:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, cfg.nice)
        except OSError as exc:
            print(f"netem stress: --nice {cfg.nice} not applied ({exc})", file=sys.stderr)
    old_policy = _set_fifo(cfg.rt_priority) if cfg.rt_priority else None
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
    """Run one stress experiment and return its measurements (see :mod:`netem.stress`).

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
    from mascore.bus import ZenohBus

    cfg = config
    links, rate, duration, shards, direct = cfg.links, cfg.rate, cfg.duration, cfg.shards, \
        cfg.direct
    port = cfg.port or free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    run_id = f"stress{os.getpid()}x{port}"
    epoch_ns = time.time_ns()
    srcs = list(range(links))

    arrivals: list[tuple[int, str, bytes]] = []
    seen_shards: dict[str, dict] = {}
    procs: list[subprocess.Popen] = []      # the proxies
    proxy_logs: list = []
    serving: list[subprocess.Popen] = []    # the processes that carry the traffic
    children: list[subprocess.Popen] = []   # every process to stop, the router last
    logs: list = []
    tmp = tempfile.TemporaryDirectory(prefix="netem-stress-")
    bus = None
    # This process (the receiver) first: the router and proxies inherit the scheduling.
    old_nice, old_policy = _set_own_scheduling(cfg)

    def spawn(cmd: list[str], name: str) -> tuple[subprocess.Popen, object]:
        log_f = open(pathlib.Path(tmp.name) / f"{name}.log", "w+")
        logs.append(log_f)
        p = subprocess.Popen(cmd, stdout=log_f, stderr=subprocess.STDOUT)
        children.append(p)
        return p, log_f

    try:
        if cfg.topology != "proxy-router":
            router, rlog = spawn([sys.executable, "-m", "netem.stress.router", endpoint],
                                 "router")
            _wait_listening(port, router, rlog, "the stress router", cfg.ready_timeout)
            if direct:
                serving.append(router)
        if not direct:
            scn = pathlib.Path(tmp.name) / "stress.toml"
            scn.write_text(scenario_toml(links, cfg.profile, rate / links, duration,
                                         cfg.impairments.to_table()))
            for k in range(shards):
                p, plog = spawn(_proxy_command(cfg, scn, run_id, epoch_ns, endpoint, k),
                                f"proxy{k}")
                procs.append(p)
                proxy_logs.append(plog)
            serving.extend(procs)
            if shards == 1:
                _wait_listening(port, procs[0], plog, "netem run --listen",
                                cfg.ready_timeout)
        bus = ZenohBus(connect=(endpoint,))

        def on_arrival(key: str, payload: bytes) -> None:
            # The same in every topology: the time first, the decoding after the run.
            arrivals.append((time.time_ns(), key, payload))

        def on_stats(key: str, payload: bytes) -> None:
            import msgpack

            try:
                d = msgpack.unpackb(payload, raw=False)
                seen_shards[str(d["shard"])] = d
            except (ValueError, TypeError, KeyError, msgpack.UnpackException):
                pass

        # Every raw obs key, or every delayed copy obs/<src>/<dst>; every shard's stats.
        sub_key = wire.raw_key(run_id, "obs", "*") if direct else wire.link_expr(run_id)
        sub = bus.subscribe(sub_key, on_arrival)
        stats_sub = bus.subscribe(wire.stats_expr(run_id), on_stats)
        deadline = time.monotonic() + cfg.ready_timeout
        want = {f"{k}/{shards}" for k in range(shards)} if not direct else set()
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
        time.sleep(0.5)  # let the subscriptions propagate through the router
        cpu0 = [_read_cpu_s(p.pid) for p in procs]

        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        start_wall = time.time_ns() + int(1.5e9)  # the child needs time to import and connect
        pub = ctx.Process(target=_publisher, args=(endpoint, run_id, epoch_ns, srcs, rate,
                                                   start_wall, duration, cfg.n_floats, q,
                                                   cfg.rt_priority, cfg.nice))
        pub.start()
        # The traffic window, for the steal and the serving processes' CPU share.
        _sleep_until(start_wall)
        st0, w0 = host_steal(), time.monotonic()
        busy0 = [_read_cpu_s(p.pid) for p in serving]
        _sleep_until(start_wall + int(duration * 1e9))
        st1, w1 = host_steal(), time.monotonic()
        busy1 = [_read_cpu_s(p.pid) for p in serving]
        shares = [(b - a) / (w1 - w0) for a, b in zip(busy0, busy1)
                  if a is not None and b is not None and w1 > w0]
        pub_result = q.get(timeout=duration + 60.0)
        pub.join(timeout=10.0)
        time.sleep(cfg.max_delay + 0.5)  # drain: the last messages are still held
        for _ in range(120):  # ... and, behind a backlog, still coming: wait for quiet
            n = len(arrivals)
            time.sleep(0.5)
            if len(arrivals) == n:
                break
        rss = tuple(v for v in (_read_hwm_kb(p.pid) for p in procs) if v is not None)
        cpu1 = [_read_cpu_s(p.pid) for p in procs]
        cpu_s = sum(b - a for a, b in zip(cpu0, cpu1) if a is not None and b is not None)
        sub.close()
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
        stats_sub.close()
        if cfg.verbose:
            for lf in logs:
                lf.seek(0)
                sys.stdout.write(lf.read())
    finally:
        if bus is not None:
            bus.close()
        for p in reversed(children):     # the router last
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

    warm_ns = int(cfg.warmup * 1e9) + (start_wall - epoch_ns)
    readings = RunReadings(epoch_ns=epoch_ns, warm_ns=warm_ns, rss_peak_kb=rss,
                           cpu_s=cpu_s if procs else None, load=os.getloadavg(),
                           steal=steal_fraction(st0, st1),
                           cpu_share=max(shares) if shares else math.nan)
    return analyse(_deliveries(arrivals), pub_result, seen_shards, cfg, readings)
