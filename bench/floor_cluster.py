"""The transport floor of a run: its message pattern over Zenoh, with no work.

    .venv/bin/python bench/floor_cluster.py SCENARIO [--seconds 40] [--warmup 3]

The same processes as ``deploy/run_cluster.sh`` starts (the forwarder in netem's place,
the run's router as netem is, the leader and every follower, the monitor), each a plain
:class:`mascore.bus.ZenohBus` session that does only what the transport needs:

- every agent wakes on the deadline of each publish tick (on its own phase when the
  scenario's publications are staggered), as the runtime's loop does, records how late
  it woke (the **floor of tick lateness**: what the host adds to a loop with no work),
  and publishes what the runtime publishes: one period bundle of its obs and act (keys
  and payload sizes from :func:`netem.wiring.build_wiring` and the agent's real
  dimensions) and a telemetry message every ``TEL_BATCH`` publications, of as many rows;
  it receives its in-links (counted, not decoded);
- the forwarder receives every raw message and, at every instant of the release grid
  (the publication period, wall clock, timed as netem's release thread times it: a
  sleep, then a short spin), sends each receiver one bundle of the latest sample of
  each of its in-links (what netem sends on paper-semantics links; no scheduling, no
  validation);
- the monitor receives the telemetry (counted);
- a probe subscribed to the bundles records each one's arrival minus the grid instant
  it was sent for: the **floor of the delivered-delay error** (what the bare transport
  and the host add to a release that is exactly on time), beside which the bench
  judges netem's.

It prints one JSON line: CPU % of one core per role (whole process tree, from
``/proc``), the total, steal, the message counts, the probe's percentiles
(``delivery_floor``) and those of every agent's wake lateness (``lateness_floor``).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import pathlib
import socket
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _forwarder(scenario: str, run: str, ep: str, ready, stop, counts) -> None:
    from scenario import load_scenario
    from mascore import wire
    from mascore.bus import ZenohBus
    from netem.wiring import build_wiring

    import threading

    scn = load_scenario(scenario)
    w = build_wiring(run, scn.links)
    period = 1.0 / scn.runtime.publish_hz
    # the forwarder is the router, as netem is in run_cluster.sh
    with ZenohBus(connect=(), mode="router", listen=(ep,)) as bus:
        # what netem publishes: one bundle per receiver per release instant (the grid)
        latest: dict[str, bytes] = {}
        lock = threading.Lock()
        dsts = sorted({r.dst for r in w.routes})
        pubs = {d: bus.declare_publisher(wire.in_key(run, d), block=True) for d in dsts}
        ins = {d: [(r.kind, r.src, (r.kind, r.src)) for r in w.in_links(d)] for d in dsts}
        n = [0]

        def on(key: str, payload: bytes) -> None:
            # a period bundle is taken apart, as netem does (no validation of the items)
            n[0] += 1
            items = wire.unpack_bundle(payload)
            with lock:
                for kind, src, item in items:
                    latest[(kind, src)] = item

        bus.subscribe(wire.raw_expr(run), on)
        ready.set()
        p_ns = int(round(period * 1e9))
        nxt = (time.time_ns() // p_ns + 1) * p_ns        # wall-clock grid instants
        while not stop.is_set():
            nxt += p_ns
            left = nxt - time.time_ns()
            if left > SPIN_NS:
                time.sleep((left - SPIN_NS) * 1e-9)
            while time.time_ns() < nxt:                 # as netem: spin the last bit
                time.sleep(0)
            with lock:
                snap = dict(latest)
            for d in dsts:
                items = [(k, s, snap[key]) for k, s, key in ins[d] if key in snap]
                if items:
                    pubs[d].put(wire.pack_bundle(items))
        counts["forwarder"] = n[0]


#: How long before a grid instant the forwarder stops sleeping and spins (netem adapts
#: its window between 20 and 100 us).
SPIN_NS = 100_000


def _probe(scenario: str, run: str, ep: str, ready, stop, out) -> None:
    """Arrival of every bundle minus the grid instant it was sent for (wall ms)."""
    import numpy as np

    from scenario import load_scenario
    from mascore import wire
    from mascore.bus import ZenohBus

    scn = load_scenario(scenario)
    p_ns = int(round(1e9 / scn.runtime.publish_hz))
    lat: list[float] = []
    measuring = [False]

    def on(key: str, payload: bytes) -> None:
        now = time.time_ns()
        if measuring[0]:
            lat.append((now % p_ns) * 1e-6)       # since the latest grid instant
    with ZenohBus(connect=(ep,)) as bus:
        bus.subscribe(wire.link_expr(run), on)
        ready.set()
        while not stop.wait(0.05):
            if not measuring[0] and out.get("measure"):
                measuring[0] = True
        a = np.asarray(lat, dtype=float)
        out["probe"] = ({"count": int(a.size), "p50_ms": float(np.percentile(a, 50)),
                         "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max())}
                        if a.size else {"count": 0})


def _agent(scenario: str, run: str, ep: str, i: int, ready, go, stop, counts,
           warmup: float) -> None:
    import numpy as np

    from scenario import load_scenario
    from mascore import wire
    from mascore.bus import ZenohBus
    from netem.wiring import build_wiring, time_grid

    scn = load_scenario(scenario)
    rt = scn.runtime
    grid = time_grid(rt.tick_hz, rt.publish_hz)
    w = build_wiring(run, scn.links, grid)
    n0 = scn.leader.n
    if i == 0:
        out = {"obs": np.zeros(n0)}
        tel = {"x": np.zeros(n0), "y": np.zeros(scn.leader.C.shape[0])}
    else:
        f = scn.follower(i)
        p = f.B.shape[1]
        out = {"obs": np.zeros(n0), "act": np.zeros(p)}
        tel = {"x": np.zeros(f.n), "y": np.zeros(f.C.shape[0]), "xi": np.zeros(n0),
               "u": np.zeros(p), "u_applied": np.zeros(p)}
        tel.update({f"{key}_{lk.src}": np.zeros(1) for lk in scn.links
                    if lk.dst == i and lk.kind == "obs" for key in ("age", "stale")})
        tel["age_act"] = np.zeros(1)
    from agentd.model import publish_phase
    from agentd.runtime import TEL_BATCH

    with ZenohBus((ep,)) as bus:
        pub = bus.declare_publisher(wire.out_key(run, i))
        tel_pub = bus.declare_publisher(wire.tel_key(run, i))
        got = [0]
        bus.subscribe(wire.in_key(run, i), lambda key, payload: got.__setitem__(0, got[0] + 1))
        ready.set()
        go.wait()
        period = grid.dt_ns * grid.publish_every
        phase = publish_phase(scn, i, grid.publish_every)    # staggered: ticks i mod every
        t_go = time.monotonic()
        nxt = t_go + phase * grid.dt_ns * 1e-9
        measure_from = t_go + warmup
        late: list[float] = []
        k = seq = 0
        rows = []
        while not stop.is_set():
            time.sleep(max(0.0, nxt - time.monotonic()))
            now = time.monotonic()
            if now >= measure_from:
                late.append(now - nxt)
            t_ns = k * period + phase * grid.dt_ns
            pub.put(wire.pack_bundle([(kind, i, wire.pack(run, kind, i, seq, t_ns, v))
                                      for kind, v in out.items()]))
            rows.append(("tel", i, wire.pack(run, "tel", i, seq, t_ns, out["obs"], tel)))
            if len(rows) == TEL_BATCH:
                tel_pub.put(wire.pack_bundle(rows))
                rows = []
            seq += 1
            k += 1
            nxt += period * 1e-9
        counts[f"agent{i}"] = got[0]
        counts[f"lateness{i}"] = late


def _monitor(run: str, ep: str, ready, stop, counts) -> None:
    from mascore import wire
    from mascore.bus import ZenohBus

    with ZenohBus((ep,)) as bus:
        n = [0]
        bus.subscribe(wire.tel_expr(run), lambda key, payload: n.__setitem__(0, n[0] + 1))
        ready.set()
        stop.wait()
        counts["monitor"] = n[0]


def main(argv: list[str] | None = None) -> int:
    import numpy as np

    from bench_footprint import CpuSampler
    from scenario import load_scenario

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario")
    ap.add_argument("--seconds", type=float, default=40.0)
    ap.add_argument("--warmup", type=float, default=3.0)
    args = ap.parse_args(argv)
    scn = load_scenario(args.scenario)
    ctx = mp.get_context("spawn")
    ep = f"tcp/127.0.0.1:{free_port()}"
    run = "floor"
    stop, go = ctx.Event(), ctx.Event()
    counts = ctx.Manager().dict()
    procs: dict[str, mp.Process] = {}
    readies = []

    ev = ctx.Event()
    readies.append(ev)
    procs["netem"] = ctx.Process(target=_forwarder, args=(args.scenario, run, ep, ev, stop, counts),
                                 daemon=True)
    ev = ctx.Event()
    readies.append(ev)
    procs["monitor"] = ctx.Process(target=_monitor, args=(run, ep, ev, stop, counts), daemon=True)
    ev = ctx.Event()
    readies.append(ev)
    probe = ctx.Process(target=_probe, args=(args.scenario, run, ep, ev, stop, counts),
                        daemon=True)
    for i in (0, *scn.ids):
        ev = ctx.Event()
        readies.append(ev)
        procs[f"agent{i}"] = ctx.Process(target=_agent,
                                         args=(args.scenario, run, ep, i, ev, go, stop, counts,
                                               args.warmup),
                                         daemon=True)
    procs["netem"].start()
    if not readies[0].wait(120):
        raise SystemExit("floor_cluster: the forwarder (the router) did not start")
    for r, p in procs.items():
        if r != "netem":
            p.start()
    probe.start()
    for ev in readies:
        if not ev.wait(120):
            raise SystemExit("floor_cluster: a process did not get ready")
    go.set()
    time.sleep(args.warmup)
    counts["measure"] = True
    sampler = CpuSampler({r: p.pid for r, p in procs.items()})
    sampler.start()
    time.sleep(args.seconds)
    out = sampler.stop()
    stop.set()
    for p in (*procs.values(), probe):
        p.join(10)
        if p.is_alive():
            p.kill()
    got = dict(counts)
    out["delivery_floor"] = got.pop("probe", {"count": 0})
    got.pop("measure", None)
    late = [v for i in (0, *scn.ids) for v in got.pop(f"lateness{i}", [])]
    out["lateness_floor"] = ({"count": len(late),
                              "p50_ms": float(np.percentile(late, 50)) * 1e3,
                              "p99_ms": float(np.percentile(late, 99)) * 1e3,
                              "max_ms": float(max(late)) * 1e3} if late else {"count": 0})
    out["received"] = got
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
