"""Benchmark of the delay proxy; prints its figures (recorded in docs/netem.md).

    .venv/bin/python bench/bench_netem.py                 # everything (~6 minutes)
    .venv/bin/python bench/bench_netem.py --scheduler-only
    .venv/bin/python bench/bench_netem.py --skip-ceiling  # no ceiling search

Figures:

1. the scheduler alone: the paper's 400 s run at 100 Hz on its ten links
   (400k messages) in virtual time;
2. end-to-end release error (receiver time minus target) at 5,000 msg/s over
   real Zenoh, one proxy process (the run's router), beside its floor (the
   bare transport at the same rate in the same run, the publisher alternating
   between the two paths): p50 / p99 of both and the ratio proxy / floor
   (target p99 ratio <= 1.5), median of ``--pairs`` runs;
3. added latency at zero delay: the same at 1,000 msg/s with ``constant:0``;
4. the ceiling of one proxy process (:func:`netem.stress.search_ceiling`,
   what ``netem stress --ceiling`` runs): the highest rate sustained (no
   loss, >= 97 % throughput, p99 <= 20 ms, proxy CPU < 95 % of one core)
   and why it stopped;
5. peak memory (VmHWM) of a proxy holding 11 s of traffic at 5,000 msg/s.

Every Zenoh figure comes from :func:`netem.stress.run_paired` or
:func:`netem.stress.run_stress`, i.e. the same processes as ``netem stress``.
The host's load average and the hypervisor's steal are printed with each.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import scenario  # noqa: E402
from scenario import load_scenario  # noqa: E402
from netem.scheduler import Scheduler  # noqa: E402
from netem.stress import StressConfig, run_paired, run_stress, search_ceiling  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parents[1]


def bench_scheduler(repeat: int = 3) -> None:
    # the paper's links with network semantics: messages released one by one
    links = scenario.replace(load_scenario(REPO / "deploy/scenarios/paper_a.toml"),
                             "semantics", "network").links
    names = [l.name for l in links]
    best = best_cpu = float("inf")
    for _ in range(repeat):
        s = Scheduler(links, rate_hz=100.0)
        offer, due = s.offer, s.due
        t0, c0 = time.perf_counter(), time.process_time()
        for k in range(40000):
            now = k * 10_000_000
            for nm in names:
                offer(nm, None, now, now)
            due(now)
        due(10**15)
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    st = s.stats()
    print(f"[scheduler] paper run, 400k messages (offer + release) in virtual time: "
          f"{best:.3f} s wall, {best_cpu:.3f} s CPU (best of {repeat}), "
          f"{best_cpu / 400000 * 1e6:.2f} us/msg CPU; "
          f"reordered on obs/2/4: {st['obs/2/4']['reordered']}, obs/2/3: "
          f"{st['obs/2/3']['reordered']}, obs/3/2: {st['obs/3/2']['reordered']}")


def bench_fifo_2_4() -> None:
    """What fifo does to the paper's link 2 -> 4 (6 + 4 sin 2t) at 100 Hz over 400 s."""
    import numpy as np

    from scenario.links import parse_link

    for ordering in ("exact", "fifo"):
        spec = parse_link({"kind": "obs", "src": 2, "dst": 4, "ordering": ordering,
                           "profile": {"kind": "sin", "offset": 6.0, "amp": 4.0, "omega": 2.0}})
        s = Scheduler([spec], rate_hz=100.0)
        extra = np.empty(40000)
        for k in range(40000):
            t = k * 10_000_000
            (r,) = s.offer("obs/2/4", None, t, t)
            s.due(t)
            extra[k] = (r.release_ns - t - int(spec.profile.tau(t * 1e-9) * 1e9)) * 1e-9
        st = s.stats()["obs/2/4"]
        print(f"[2->4 {ordering}] delay beyond tau(t_s): mean {extra.mean():.3f} s, "
              f"max {extra.max():.3f} s, messages held back > 1 ms: "
              f"{100 * np.mean(extra > 1e-3):.1f} %, reordered {st['reordered']}", flush=True)


def bench_oversleep(n: int = 2000, wait_s: float = 0.0007) -> None:
    """How late an Event wait ends on this host, with the release thread's 1 us timer slack."""
    import threading

    import numpy as np

    from netem.proxy import _set_timer_slack

    _set_timer_slack(1000)
    ev = threading.Event()
    late = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter_ns()
        ev.wait(wait_s)
        late[i] = (time.perf_counter_ns() - t0) * 1e-3 - wait_s * 1e6
    q = np.percentile(late, [50, 75, 90, 99, 100])
    print(f"[oversleep] Event.wait({wait_s * 1e3:g} ms) x {n}, late by: p50 {q[0]:.0f} us, "
          f"p75 {q[1]:.0f} us, p90 {q[2]:.0f} us, p99 {q[3]:.0f} us, max {q[4]:.0f} us",
          flush=True)


def line(tag: str, r) -> None:
    cpu = (f", proxy CPU {r.cpu_us_per_msg:.0f} us/msg, {100 * r.cpu_share:.0f} % of a core"
           if r.cpu_us_per_msg == r.cpu_us_per_msg else
           f", router CPU {100 * r.cpu_share:.0f} % of a core")
    print(f"[{tag}] rate {r.rate:g} msg/s, {r.links} links, {r.path}: "
          f"received {r.received}/{r.sent} (lost {r.lost}), throughput {r.throughput:.0f} msg/s, "
          f"error p50 {r.p50_ms:.3f} ms, p99 {r.p99_ms:.3f} ms, max {r.max_ms:.3f} ms{cpu}"
          + (f", peak RSS {max(r.rss_peak_kb) / 1024:.1f} MiB" if r.rss_peak_kb else "")
          + f"; load {r.load[0]:.2f}, steal {100 * r.steal:.1f} %", flush=True)


def median(xs: list[float]) -> float:
    xs = sorted(xs)
    return xs[len(xs) // 2]


def paired(tag: str, pairs: int, **kw) -> None:
    """``pairs`` runs of the proxy beside its floor; each run's lines, then the medians."""
    rows = []
    for _ in range(pairs):
        pr = run_paired(StressConfig(**kw))
        line(f"{tag}/floor", pr.floor)
        line(f"{tag}/proxy", pr.proxy)
        print(f"[{tag}] ratio proxy / floor: p50 {pr.ratio_p50:.2f}x, p99 {pr.ratio_p99:.2f}x",
              flush=True)
        rows.append((pr.floor.p50_ms, pr.floor.p99_ms, pr.proxy.p50_ms, pr.proxy.p99_ms,
                     pr.ratio_p50, pr.ratio_p99))
    m = [median([r[i] for r in rows]) for i in range(6)]
    print(f"[{tag}] median of {pairs}: floor p50 {m[0]:.3f} ms, p99 {m[1]:.3f} ms; proxy p50 "
          f"{m[2]:.3f} ms, p99 {m[3]:.3f} ms; ratio p50 {m[4]:.2f}x, p99 {m[5]:.2f}x "
          f"(runs: {', '.join(f'{r[5]:.2f}x' for r in rows)})", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scheduler-only", action="store_true")
    ap.add_argument("--skip-ceiling", action="store_true")
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per stress run")
    ap.add_argument("--links", type=int, default=10)
    ap.add_argument("--pairs", type=int, default=3,
                    help="runs of the proxy beside its floor per figure (medians)")
    ap.add_argument("--ceiling-duration", type=float, default=3.0,
                    help="seconds of traffic per path at each rate of the ceiling search")
    args = ap.parse_args()
    print(f"# bench_netem on {os.cpu_count()} cores, load average at start "
          f"{' '.join(f'{v:.2f}' for v in os.getloadavg())}", flush=True)
    bench_scheduler()
    bench_fifo_2_4()
    bench_oversleep()
    if args.scheduler_only:
        return 0
    paired("5k", args.pairs, links=args.links, rate=5000.0, duration=args.duration,
           profile="sin:0.05,0.02,3")
    paired("zero", args.pairs, links=args.links, rate=1000.0, duration=args.duration,
           profile="constant:0")
    if not args.skip_ceiling:
        found = search_ceiling(StressConfig(links=args.links, duration=args.ceiling_duration),
                               on_step=lambda st: print(st.line(), flush=True))
        print(f"[ceiling] {found.report()}", flush=True)
    rate = 5000.0
    m = run_stress(StressConfig(links=args.links, rate=rate, duration=max(args.duration, 15.0),
                                profile="constant:11"))
    line("memory", m)
    held = rate * 11.0
    print(f"[memory] 11 s delays at {rate:g} msg/s (about {held:.0f} messages held at the peak): "
          f"peak RSS {max(m.rss_peak_kb) / 1024:.1f} MiB", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
