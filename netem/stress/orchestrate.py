"""The processes of a ``netem stress`` run: router, proxies, publisher, receiver.

:func:`run_stress` starts them (see :mod:`netem.stress` for what runs),
collects the arrivals and the proxies' stats, stops everything and hands the
observations to :func:`netem.stress.analyse.analyse`.
"""

from __future__ import annotations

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



def run_stress(config: StressConfig) -> StressResult:
    """Run one stress experiment and return its measurements (see :mod:`netem.stress`).

    Parameters
    ----------
    config : StressConfig
        The run (validated when it was built).

    Returns
    -------
    StressResult
    """
    from mascore.bus import open_router

    cfg = config
    links, rate, duration, shards = cfg.links, cfg.rate, cfg.duration, cfg.shards
    direct, nice, rt_priority = cfg.direct, cfg.nice, cfg.rt_priority
    prof, imp, n_floats = cfg.profile, cfg.impairments, cfg.n_floats
    port = cfg.port or free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    run_id = f"stress{os.getpid()}x{port}"
    epoch_ns = time.time_ns()
    srcs = list(range(links))
    max_delay = cfg.max_delay

    arrivals: list[tuple[int, bytes]] = []
    seen_shards: dict[str, dict] = {}
    procs: list[subprocess.Popen] = []
    logs: list = []
    tmp = tempfile.TemporaryDirectory(prefix="netem-stress-")
    old_policy = None
    old_nice = os.getpriority(os.PRIO_PROCESS, 0)
    if nice:
        # The router's and the receiver's threads (this process) inherit it.
        try:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
        except OSError as exc:
            print(f"netem stress: --nice {nice} not applied ({exc})", file=sys.stderr)
    if rt_priority:
        # The router and the receiver (this process) and the publisher run under
        # SCHED_FIFO too, as the agents would with agentd --rt-priority.
        old_policy = _set_fifo(rt_priority)
    router = open_router(listen=(endpoint,))
    try:
        from mascore.bus import ZenohBus

        bus = ZenohBus(connect=(endpoint,))

        def on_arrival(key: str, payload: bytes) -> None:
            t = time.time_ns()
            if direct:
                arrivals.append((t, payload))
                return
            try:   # netem's bundles: each item as it was released
                arrivals.extend((t, item) for _, _, _, item in wire.deliveries(key, payload))
            except WireError:
                arrivals.append((t, payload))   # counted as undecodable by the analysis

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
        if not direct:
            scn = pathlib.Path(tmp.name) / "stress.toml"
            scn.write_text(scenario_toml(links, prof, rate / links, duration, imp.to_table()))
            for k in range(shards):
                log_f = open(pathlib.Path(tmp.name) / f"proxy{k}.log", "w+")
                logs.append(log_f)
                cmd = [sys.executable, "-m", "netem.cli", "run", str(scn), "--run-id", run_id,
                       "--epoch-ns", str(epoch_ns), "--time-scale", "1", "--connect", endpoint,
                       "--shard", f"{k}/{shards}", "--stats-period", "0.5"]
                if rt_priority:
                    cmd += ["--rt-priority", str(rt_priority)]
                if nice:
                    cmd += ["--nice", str(nice)]
                if cfg.spin_us is not None:
                    cmd += ["--spin-us", str(cfg.spin_us)]
                if cfg.receive is not None:
                    cmd += ["--receive", cfg.receive]
                procs.append(subprocess.Popen(cmd, stdout=log_f, stderr=subprocess.STDOUT))
            deadline = time.monotonic() + cfg.ready_timeout
            want = {f"{k}/{shards}" for k in range(shards)}
            while not want <= set(seen_shards):
                for p, lf in zip(procs, logs):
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
                                                   start_wall, duration, n_floats, q,
                                                   rt_priority, nice))
        pub.start()
        st0 = host_steal()
        pub_result = q.get(timeout=duration + 60.0)
        st1 = host_steal()
        pub.join(timeout=10.0)
        time.sleep(max_delay + 0.5)  # drain: the last messages are still held
        for _ in range(120):  # ... and, behind a backlog, still coming: wait for quiet
            n = len(arrivals)
            time.sleep(0.5)
            if len(arrivals) == n:
                break
        rss = tuple(v for v in (_read_hwm_kb(p.pid) for p in procs) if v is not None)
        cpu1 = [_read_cpu_s(p.pid) for p in procs]
        cpu_s = sum(b - a for a, b in zip(cpu0, cpu1) if a is not None and b is not None)
        sub.close()
        for p in procs:
            p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=15.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        # Each proxy publishes its final stats as it stops; the loss accounting uses them.
        deadline = time.monotonic() + 3.0
        while (not all(d.get("final") for d in seen_shards.values())
               and time.monotonic() < deadline):
            time.sleep(0.05)
        stats_sub.close()
        bus.close()
        if cfg.verbose:
            for lf in logs:
                lf.seek(0)
                sys.stdout.write(lf.read())
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        for lf in logs:
            lf.close()
        router.close()
        tmp.cleanup()
        if nice:
            try:
                os.setpriority(os.PRIO_PROCESS, 0, old_nice)
            except OSError:
                pass
        if old_policy is not None:
            try:
                os.sched_setscheduler(0, old_policy, os.sched_param(0))
            except OSError:
                pass

    warm_ns = int(cfg.warmup * 1e9) + (start_wall - epoch_ns)
    readings = RunReadings(epoch_ns=epoch_ns, warm_ns=warm_ns, rss_peak_kb=rss,
                           cpu_s=cpu_s if procs else None, load=os.getloadavg(),
                           steal=steal_fraction(st0, st1))
    return analyse(arrivals, pub_result, seen_shards, cfg, readings)
