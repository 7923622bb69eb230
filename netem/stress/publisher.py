"""The publisher process of a ``netem stress`` run (a ``multiprocessing`` spawn child)."""

from __future__ import annotations

import gc
import os
import sys
import time

from mascore import wire

__all__ = ["publish", "set_fifo"]


def set_fifo(priority: int) -> int | None:
    """SCHED_FIFO for the calling thread; returns the previous policy (None if refused)."""
    try:
        old = os.sched_getscheduler(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return old
    except (AttributeError, OSError) as exc:
        print(f"netem stress: SCHED_FIFO {priority} not applied ({exc})", file=sys.stderr)
        return None


def publish(paths: dict[str, tuple[str, str]], epoch_ns: int, srcs: list[int], rate: float,
            start_wall_ns: int, schedule: list[tuple[str, float, float]], n_floats: int, q,
            rt_priority: int = 0, nice: int = 0) -> None:
    """Send ``rate`` msg/s round-robin over ``srcs`` on each segment's path; report the counts.

    Parameters
    ----------
    paths : dict
        ``path -> (endpoint, run id)``: one Zenoh session per path.
    epoch_ns : int
        Wall clock of scenario time 0 (every message carries its send time).
    srcs : list of int
        The senders (one raw key each).
    rate : float
        Messages per second, all senders together, while a segment lasts.
    start_wall_ns : int
        Wall clock of the traffic's start.
    schedule : list of (path, start, end)
        Segments, seconds after the start (:func:`netem.stress.schedule.segments`).
    n_floats : int
        Length of each message's vector.
    q : multiprocessing.Queue
        Receives ``{path: {"sent": n, "per_src": {src: n}}}`` at the end.
    rt_priority, nice : int
        The process' scheduling (0: unchanged).
    """
    if rt_priority:
        set_fifo(rt_priority)
    if nice:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
        except OSError:
            pass
    from mascore.bus import ZenohBus
    from mascore.clock import ScenarioClock

    clock = ScenarioClock(epoch_ns=epoch_ns, scale=1.0)
    vec = [0.5] * n_floats
    n = len(srcs)
    buses = {p: ZenohBus(connect=(ep,)) for p, (ep, _) in paths.items()}
    try:
        puts = {p: [buses[p].declare_publisher(wire.raw_key(run, "obs", s), block=True).put
                    for s in srcs] for p, (_, run) in paths.items()}
        gc.collect()
        gc.disable()    # a collection would hold the sends up (this process lives briefly)
        seqs = {p: [0] * n for p in paths}
        sent = {p: 0 for p in paths}
        pack = wire.pack
        period_ns = 1e9 / rate
        for path, a, b in schedule:
            run = paths[path][1]
            put, seq = puts[path], seqs[path]
            seg_start = start_wall_ns + int(a * 1e9)
            total = int(round(rate * (b - a)))
            while time.time_ns() < seg_start - 2_000_000:
                time.sleep(0.001)
            k = 0
            while k < total:
                now = time.time_ns()
                due = min(total, int((now - seg_start) / period_ns) + 1) if now >= seg_start \
                    else 0
                while k < due:
                    j = sent[path] % n
                    put[j](pack(run, "obs", srcs[j], seq[j], clock.now_ns(), vec))
                    seq[j] += 1
                    sent[path] += 1
                    k += 1
                dt = (seg_start + k * period_ns - time.time_ns()) * 1e-9
                if dt > 0:
                    time.sleep(dt)
        time.sleep(0.2)
    finally:
        for bus in buses.values():
            bus.close()
    q.put({p: {"sent": sent[p], "per_src": dict(zip(srcs, seqs[p]))} for p in paths})
