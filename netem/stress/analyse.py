"""A ``netem stress`` run's raw observations turned into a :class:`~netem.stress.report.StressResult`.

Pure: the arrivals (receiver time and payload), the publisher's counts and
the proxies' stats in, the accounting and the release-error percentiles out
(see :mod:`netem.stress` for what is counted and against which target).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mascore import wire
from netem.stress.report import StressResult
from netem.stress.spec import StressConfig

__all__ = ["RunReadings", "analyse"]


@dataclass(frozen=True)
class RunReadings:
    """What the orchestration read besides the arrivals, for :func:`analyse`.

    Attributes
    ----------
    epoch_ns : int
        Wall clock of scenario time 0 (time scale 1).
    warm_ns : int
        Scenario ns before which messages are left out of the receiver's error.
    rss_peak_kb : tuple of int
        The proxies' peak resident memory.
    cpu_s : float or None
        CPU seconds the proxies spent while traffic ran; None without proxies.
    load : tuple of float
        The host's load averages at the end.
    steal : float
        Fraction of the host's CPU stolen by the hypervisor while traffic ran (NaN: unknown).
    cpu_share : float
        CPU of the busiest process carrying the traffic (a proxy; the router of a
        direct run) while traffic ran, as a fraction of one core (NaN: unknown).
    traffic_s : float
        Seconds this path sent (its segments together; 0: unknown, the
        throughput is then over the arrivals' span).
    due_by_ns : int
        Wall clock by which the path's last message was due at the receiver (its
        last segment's end plus the largest delay); arrivals after it stretch the
        time the path needed, i.e. lower its throughput (a backlog).
    """

    epoch_ns: int = 0
    warm_ns: int = 0
    rss_peak_kb: tuple[int, ...] = ()
    cpu_s: float | None = None
    load: tuple[float, float, float] = (0.0, 0.0, 0.0)
    steal: float = math.nan
    cpu_share: float = math.nan
    traffic_s: float = 0.0
    due_by_ns: int = 0


def analyse(arrivals: list[tuple[int, bytes]], pub_result: dict, proxy_stats: dict[str, dict],
            config: StressConfig, readings: RunReadings = RunReadings()) -> StressResult:
    """Turn a stress run's raw observations into a :class:`StressResult`.

    Parameters
    ----------
    arrivals : list of (int, bytes)
        Receiver wall-clock ns and the payload of every arrival, copies included.
    pub_result : dict
        The publisher's ``{"sent": n, "per_src": {src: messages sent}}``.
    proxy_stats : dict
        Each shard's last stats map (``mas/<run>/netem/stats/<K>``) by shard name.
    config : StressConfig
        The run: the links' delay profile (all links share it), the impairments
        on top of it, whether the proxy was skipped (``direct``: the target is
        the send time), and the figures copied into the result.
    readings : RunReadings
        Clock origin, warmup and the host's and proxies' readings.

    Returns
    -------
    StressResult
    """
    impairments, profile, direct = config.impairments, config.profile, config.direct
    epoch_ns, warm_ns = readings.epoch_ns, readings.warm_ns
    fifo = impairments.ordering == "fifo" and not direct
    seen: dict[tuple[int, int], int] = {}
    max_seq: dict[int, int] = {}
    firsts: list[tuple[int, int, int, int]] = []  # (src, seq, send ns, receiver wall ns)
    reordered = 0
    first = last = None
    for t_recv, data in arrivals:
        try:
            env = wire.decode(data)
        except Exception:
            continue
        key = (env.src, env.seq)
        seen[key] = seen.get(key, 0) + 1
        if seen[key] > 1:
            continue
        if env.seq < max_seq.get(env.src, -1):
            reordered += 1
        else:
            max_seq[env.src] = env.seq
        firsts.append((env.src, env.seq, env.t_ns, t_recv))
        first = t_recv if first is None else min(first, t_recv)
        last = t_recv if last is None else max(last, t_recv)

    # Proxy-side accounting (all shards, their last stats).
    tot = {k: sum(int(st[k]) for d in proxy_stats.values() for st in d["links"].values())
           for k in ("in", "dropped_loss", "duplicated")}
    error_source = "proxy" if (impairments.jitter is not None and not direct) else "receiver"
    if error_source == "receiver":
        errs: list[int] = []
        if fifo:  # offer order is seq order per sender; a fifo target is the running maximum
            firsts.sort()
        prev: dict[int, int] = {}
        for src, _seq, t_ns, t_recv in firsts:
            target = t_ns if direct else t_ns + int(profile.tau(t_ns * 1e-9) * 1e9)
            if fifo:
                target = prev[src] = max(target, prev.get(src, target))
            if t_ns >= warm_ns:
                errs.append(t_recv - (epoch_ns + target))
        e = np.asarray(errs, dtype=float) * 1e-6
        measured = int(e.size)
        p50 = float(np.percentile(e, 50)) if e.size else math.nan
        p99 = float(np.percentile(e, 99)) if e.size else math.nan
        mx = float(e.max()) if e.size else math.nan
        mn = float(e.min()) if e.size else math.nan
        mean = float(e.mean()) if e.size else math.nan
    else:
        errs_by_link = [st["error"] for d in proxy_stats.values() for st in d["links"].values()
                        if st["error"]["count"]]
        measured = sum(int(x["count"]) for x in errs_by_link)
        if measured:
            p50 = max(x["p50_ns"] for x in errs_by_link) * 1e-6
            p99 = max(x["p99_ns"] for x in errs_by_link) * 1e-6
            mx = max(x["max_ns"] for x in errs_by_link) * 1e-6
            mn = min(x["min_ns"] for x in errs_by_link) * 1e-6
            mean = sum(x["mean_ns"] * x["count"] for x in errs_by_link) / measured * 1e-6
        else:
            p50 = p99 = mx = mn = mean = math.nan

    received = len(seen)
    missing = tuple((src, q) for src, n in sorted(pub_result["per_src"].items())
                    for q in range(n) if (src, q) not in seen)
    dups = sum(v - 1 for v in seen.values())
    sent = pub_result["sent"]
    if readings.traffic_s > 0:
        span = readings.traffic_s + (max(0, last - readings.due_by_ns) * 1e-9 if received else 0)
    else:
        span = ((last - first) * 1e-9) if received > 1 else math.nan
    return StressResult(
        links=config.links, rate=config.rate, shards=0 if direct else config.shards,
        duration=config.duration, direct=direct, payload_bytes=config.payload_bytes, sent=sent,
        received=received,
        lost=sent - received - tot["dropped_loss"], duplicates=dups, reordered=reordered,
        throughput=(received / span) if span and span > 0 else math.nan,
        p50_ms=p50, p99_ms=p99, max_ms=mx, mean_ms=mean, measured=measured,
        min_ms=mn, rss_peak_kb=readings.rss_peak_kb, proxy_stats=proxy_stats, load=readings.load,
        missing=missing[:50],
        cpu_us_per_msg=(readings.cpu_s / received * 1e6)
        if (readings.cpu_s is not None and received) else math.nan,
        impairments=impairments.to_table(),
        loss_configured=impairments.loss.mean_rate if impairments.loss is not None else 0.0,
        proxy_in=tot["in"], dropped_loss=tot["dropped_loss"],
        proxy_duplicated=tot["duplicated"], error_source=error_source, steal=readings.steal,
        topology=config.topology, hops=config.hops, cpu_share=readings.cpu_share,
    )
