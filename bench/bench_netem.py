"""Benchmark of the delay proxy; prints its figures (recorded in docs/netem.md).

    .venv/bin/python bench/bench_netem.py                 # everything (~4 minutes)
    .venv/bin/python bench/bench_netem.py --scheduler-only
    .venv/bin/python bench/bench_netem.py --skip-ceiling  # no ceiling search

Figures:

1. the scheduler alone: the paper's 400 s run at 100 Hz on its ten links
   (400k messages) in virtual time;
2. end-to-end release error (receiver time minus target) at 5,000 msg/s over
   real Zenoh, one proxy process (targets p50 <= 0.3 ms, p99 <= 1 ms);
3. the throughput ceiling of one proxy process, and of two shards: the highest
   rate of the ladder at which p99 <= 1 ms with no loss;
4. added latency at zero delay: the proxy with ``constant:0`` against a direct
   Zenoh pub/sub in the same run (both pass through the same router);
5. peak memory (VmHWM) of a proxy holding 11 s of traffic at the ceiling rate.

Every Zenoh figure comes from :func:`netem.stress.run_stress`, i.e. the same
processes as ``netem stress``.  The host's load average is printed with each.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time
import tomllib

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from netem.links import parse_links  # noqa: E402
from netem.scheduler import Scheduler  # noqa: E402
from netem.stress import run_stress  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parents[1]


def bench_scheduler(repeat: int = 3) -> None:
    data = tomllib.loads((REPO / "deploy/scenarios/paper_a.toml").read_text())
    links = parse_links(data["links"], base_dir=None, seed=data["seed"])
    names = [l.name for l in links]
    best = float("inf")
    for _ in range(repeat):
        s = Scheduler(links, rate_hz=100.0)
        offer, due = s.offer, s.due
        t0 = time.perf_counter()
        for k in range(40000):
            now = k * 10_000_000
            for nm in names:
                offer(nm, None, now, now)
            due(now)
        due(10**15)
        best = min(best, time.perf_counter() - t0)
    st = s.stats()
    print(f"[scheduler] paper run, 400k messages (offer + release) in virtual time: "
          f"{best:.3f} s best of {repeat}, {best / 400000 * 1e6:.2f} us/msg; "
          f"reordered on obs/2/4: {st['obs/2/4']['reordered']}, obs/2/3: "
          f"{st['obs/2/3']['reordered']}, obs/3/2: {st['obs/3/2']['reordered']}")


def line(tag: str, r) -> None:
    print(f"[{tag}] rate {r.rate:g} msg/s, {r.links} links, shards {r.shards}: "
          f"received {r.received}/{r.sent} (lost {r.lost}), throughput {r.throughput:.0f} msg/s, "
          f"error p50 {r.p50_ms:.3f} ms, p99 {r.p99_ms:.3f} ms, max {r.max_ms:.3f} ms"
          + (f", peak RSS {max(r.rss_peak_kb) / 1024:.1f} MiB" if r.rss_peak_kb else "")
          + f"; load {r.load[0]:.2f}", flush=True)


def ceiling(shards: int, ladder: list[float], duration: float, links: int) -> float:
    best = 0.0
    for rate in ladder:
        r = run_stress(links=links, rate=rate, duration=duration, shards=shards,
                       profile="sin:0.05,0.02,3")
        line(f"ceiling/{shards}", r)
        if r.ok(1.0):
            best = rate
        else:
            break
    print(f"[ceiling/{shards}] highest rate with p99 <= 1 ms and no loss: "
          f"{best:g} msg/s ({shards} proxy process{'es' if shards > 1 else ''})", flush=True)
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scheduler-only", action="store_true")
    ap.add_argument("--skip-ceiling", action="store_true")
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per stress run")
    ap.add_argument("--links", type=int, default=10)
    ap.add_argument("--ladder", default="2000,5000,8000,12000,16000,20000,25000,30000",
                    help="rates tried for the ceiling (msg/s)")
    args = ap.parse_args()
    print(f"# bench_netem on {os.cpu_count()} cores, load average at start "
          f"{' '.join(f'{v:.2f}' for v in os.getloadavg())}", flush=True)
    bench_scheduler()
    if args.scheduler_only:
        return 0
    r = run_stress(links=args.links, rate=5000.0, duration=args.duration,
                   profile="sin:0.05,0.02,3")
    line("5k", r)
    print(f"[5k] targets p50 <= 0.3 ms: {'met' if r.p50_ms <= 0.3 else 'MISSED'}, "
          f"p99 <= 1 ms: {'met' if r.p99_ms <= 1.0 else 'MISSED'}", flush=True)

    d = run_stress(links=args.links, rate=1000.0, duration=args.duration, direct=True)
    line("zero/direct", d)
    z = run_stress(links=args.links, rate=1000.0, duration=args.duration, profile="constant:0")
    line("zero/netem", z)
    print(f"[zero] latency at zero delay, netem / direct Zenoh: p50 {z.p50_ms / d.p50_ms:.2f}x "
          f"({z.p50_ms:.3f} / {d.p50_ms:.3f} ms), p99 {z.p99_ms / d.p99_ms:.2f}x "
          f"({z.p99_ms:.3f} / {d.p99_ms:.3f} ms)", flush=True)

    ceil1 = ceil2 = 0.0
    if not args.skip_ceiling:
        ladder = [float(v) for v in args.ladder.split(",")]
        ceil1 = ceiling(1, ladder, args.duration, args.links)
        ceil2 = ceiling(2, ladder, args.duration, args.links)
    rate = ceil1 or 5000.0
    m = run_stress(links=args.links, rate=rate, duration=max(args.duration, 15.0),
                   profile="constant:11")
    line("memory", m)
    held = rate * 11.0
    print(f"[memory] 11 s delays at {rate:g} msg/s (about {held:.0f} messages held): peak RSS "
          f"{max(m.rss_peak_kb) / 1024:.1f} MiB", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
