"""Figures of the agent daemon (prints them; not a test).

1. The model's cost per tick (pure, in this process), per agent of the paper
   scenario, with the message pattern of a run (one sample per in-link and one
   command every second tick).
2. The real daemons at the defaults (200 Hz ticks, 100 Hz publication, time
   scale 1): a Zenoh router, ``netem run`` and the leader plus the paper's four
   followers as separate processes on loopback for ``--seconds`` of wall clock.
   Per agent: tick lateness p50 / p99 / max, overruns, CPU (the child's
   ``os.times`` over its loop, and /proc/<pid>/stat from outside), peak RSS.
3. The same with Rerun logging on (each agent saving its own .rrd): the cost
   of logging in the loop (per publish tick) and on the logging thread (per
   record), and what it does to lateness, CPU and RSS.

Usage::

    .venv/bin/python bench/bench_agentd.py [--seconds 20] [--no-rerun] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "agentd"))
BIN = Path(sys.executable).parent
SCENARIO = ROOT / "deploy" / "scenarios" / "paper_a.toml"

from mascore.host import host_steal, steal_fraction  # noqa: E402
from netem.stress import free_port  # noqa: E402


def model_cost(ticks: int = 20000) -> dict:
    from agentd.model import build_agent
    from agentd_testlib import paper_gains_a
    from scenario import load_scenario
    from mascore.wire import Envelope

    scn = load_scenario(SCENARIO)
    g = paper_gains_a()
    dt = 1.0 / scn.runtime.tick_hz
    out = {}
    for i in (0, *scn.ids):
        a = build_agent(scn, i, g, dt)
        inboxes = []
        for k in range(ticks):
            t = k * dt
            box = []
            if k % 2 == 0 and k > 1300:
                box = [Envelope("bench", "obs", s, k, round((t - 6.0) * 1e9), (0.1, 0.2))
                       for s in a.in_links]
                if i:
                    box.append(Envelope("bench", "act", i, k, round((t - 0.5) * 1e9), (0.0,) * a.p))
            inboxes.append(box)
        st = a.initial_state()
        t0 = time.perf_counter()
        for k in range(ticks):
            st, _ = a.step(k * dt, st, inboxes[k])
        out[i] = (time.perf_counter() - t0) / ticks * 1e6
    return out


def agent_work(seconds: float = 10.0) -> dict:
    """CPU of one agent's own work per second of run, transport excluded: the
    ticks, packing what it publishes, unbundling, decoding and validating what it
    receives (netem's bundle of its in-links and its command at 100 Hz), the inbox
    hand-over.  In-process,
    single thread, a fake clock; the bus is a no-op."""
    from agentd.daemon import AgentRuntime
    from agentd.model import build_agent
    from agentd_testlib import agent_wiring, paper_gains_a
    from scenario import load_scenario
    from mascore import wire
    from mascore.clock import ScenarioClock

    class Wall:
        ns = 10 ** 18

        def __call__(self):
            return self.ns

    class NullBus:
        def publish(self, key, payload):
            pass

        def subscribe(self, key, cb):
            handlers[key] = cb
            return self

        def close(self):
            pass

    scn = load_scenario(SCENARIO)
    dt = 1.0 / scn.runtime.tick_hz
    out = {}
    for i in (0, *scn.ids):
        handlers: dict = {}
        w = Wall()
        clock = ScenarioClock(w.ns - 10 ** 9, 1.0, w)
        model = build_agent(scn, i, paper_gains_a(), dt)
        rt = AgentRuntime(model, NullBus(), clock, agent_wiring(scn, "w", dt))
        rt.subscribe()
        ticks = int(seconds / dt)
        # netem bundles per receiver: one message on link/in/<i> per release, carrying
        # every in-link's sample (decoded and validated item by item on arrival)
        in_key = wire.in_key("w", i)
        on_bundle = handlers[in_key]
        msgs = []
        for k in range(0, ticks, 2):
            t = k * int(dt * 1e9)
            items = []
            for r in rt.wiring.in_links(i):
                age = 6_000_000_000 if r.kind == "obs" else 500_000_000
                n = model.dims[(r.kind, r.src)]
                items.append((r.kind, r.src,
                              wire.pack("w", r.kind, r.src, k, max(0, t - age), [0.1] * n)))
            msgs.append(wire.pack_bundle(items))
        c0 = time.process_time()
        for k in range(ticks):
            w.ns = clock.epoch_ns + k * int(dt * 1e9) + 1000
            if k % 2 == 0:
                on_bundle(in_key, msgs[k // 2])
            rt.tick(k, 1000)
        out[i] = (time.process_time() - c0) / seconds
    return out


def _proc_cpu(pid: int) -> float:
    f = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def _proc_rss_mb(pid: int) -> float:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def cluster(seconds: float, rerun: bool, port: int, tmp: Path, rt: int = 0,
            start_delay: float = 5.0) -> dict:
    from design.gains import save_gains
    from scenario import load_scenario
    from agentd_testlib import paper_gains_record, stop_all
    from mascore.bus import open_router

    scn = load_scenario(SCENARIO)
    gains = tmp / "gains.json"
    save_gains(paper_gains_record(scn), gains)
    ep = f"tcp/127.0.0.1:{port}"
    run = f"b{os.getpid()}{int(rerun)}"
    router = open_router([ep])
    procs: dict[str, subprocess.Popen] = {}
    try:
        # start barrier: agents import, load and connect, then wait for the epoch file;
        # netem starts last with the epoch the file then announces
        epoch_file = tmp / "epoch"
        net = ["--run-id", run, "--time-scale", "1", "--connect", ep]
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
        for i in (0, *scn.ids):
            extra = ["--rerun-save", str(tmp / f"agent{i}.rrd"), "--recording-id", run] if rerun else []
            if rt:
                extra += ["--rt-priority", str(rt)]
            procs[i] = subprocess.Popen(
                [str(BIN / "agentd"), "run", str(SCENARIO), "--agent", str(i), "--gains",
                 str(gains), *net, "--epoch-file", str(epoch_file), "--duration", str(seconds),
                 "--stats", str(tmp / f"stats{i}.json"), *extra],
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True)
        for i in (0, *scn.ids):
            line = procs[i].stdout.readline()
            if "waiting for the epoch" not in line:
                raise RuntimeError(f"agent {i} did not start: {line}{procs[i].stdout.read()}")
        epoch = time.time_ns() + int(start_delay * 1e9)
        procs["netem"] = subprocess.Popen(
            [str(BIN / "netem"), "run", str(SCENARIO), *net, "--epoch-ns", str(epoch),
             *(["--rt-priority", str(rt)] if rt else [])],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        (tmp / "epoch.tmp").write_text(f"{epoch}\n")
        os.replace(tmp / "epoch.tmp", epoch_file)
        # CPU from outside over the middle of the run (after start-up, before exit)
        time.sleep(max(0.0, (epoch - time.time_ns()) / 1e9) + 1.0)
        c0 = {i: _proc_cpu(p.pid) for i, p in procs.items() if i != "netem"}
        w0 = time.monotonic()
        time.sleep(max(1.0, seconds - 3.0))
        c1 = {i: _proc_cpu(p.pid) for i, p in procs.items() if i != "netem"}
        rss = {i: _proc_rss_mb(p.pid) for i, p in procs.items() if i != "netem"}
        w1 = time.monotonic()
        for i, p in procs.items():
            if i != "netem":
                p.wait(timeout=seconds + 60)
    finally:
        stop_all(procs.values())
        router.close()
    res = {}
    for i in (0, *scn.ids):
        s = json.loads((tmp / f"stats{i}.json").read_text())
        res[i] = {
            "lateness_ms": s["lateness_ms"], "overruns": s["overruns"], "ticks": s["ticks"],
            "catch_up_ticks": s["catch_up_ticks"],
            "cpu_self": s["cpu_fraction"] or 0.0, "cpu_proc": (c1[i] - c0[i]) / (w1 - w0),
            "rss_mb": rss[i], "max_rss_mb": s["max_rss_mb"], "rerun": s.get("rerun"),
            "steal": s.get("host_steal_fraction"),
        }
    return res


def _fmt(res: dict, title: str) -> str:
    lines = [title,
             "agent  late p50   p99    max (ms)  overruns/ticks  cpu self  cpu /proc  rss MB (peak)"
             "  steal"
             + ("  log loop us/tick  log thread us/rec" if any(r["rerun"] for r in res.values()) else "")]
    for i, r in res.items():
        lat = {k: (float("nan") if v is None else v) for k, v in r["lateness_ms"].items()}
        steal = "  n/a" if r["steal"] is None else f"{100 * r['steal']:4.1f} %"
        line = (f"{i:>5}  {lat['p50']:8.3f} {lat['p99']:6.3f} {lat['max']:7.3f}  "
                f"{r['overruns']:>6}/{r['ticks']:<7}  {100 * r['cpu_self']:7.2f} %  "
                f"{100 * r['cpu_proc']:7.2f} %  {r['rss_mb']:6.1f} ({r['max_rss_mb']:.1f})"
                f"  {steal}")
        if r["rerun"]:
            line += (f"  {r['rerun']['loop_us_per_publish_tick']:16.1f}"
                     f"  {r['rerun']['thread_us_per_record']:17.1f}")
        if r["catch_up_ticks"]:
            line += f"  (started late: {r['catch_up_ticks']} ticks fast-forwarded)"
        lines.append(line)
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="wall seconds per cluster run")
    ap.add_argument("--no-rerun", action="store_true", help="skip the run with Rerun logging")
    ap.add_argument("--json", help="also write the figures as JSON here")
    ap.add_argument("--start-delay", type=float, default=5.0,
                    help="wall seconds from launching netem (last, the agents are ready) to the epoch")
    ap.add_argument("--rt-priority", type=int, default=0,
                    help="pass --rt-priority to the agents (SCHED_FIFO; needs CAP_SYS_NICE)")
    a = ap.parse_args()
    load = os.getloadavg()
    st0 = host_steal()
    print(f"host: {os.cpu_count()} cores, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    mc = model_cost()
    print("model step (us per tick, in-process): "
          + ", ".join(f"agent {i} {v:.1f}" for i, v in mc.items()))
    out = {"model_us_per_tick": mc, "load_before": load}
    aw = agent_work()
    print("agent's own work, transport excluded (fraction of a core): "
          + ", ".join(f"agent {i} {100 * v:.2f} %" for i, v in aw.items()))
    out["agent_work_fraction"] = aw
    with tempfile.TemporaryDirectory() as d:
        res = cluster(a.seconds, False, free_port(), Path(d), a.rt_priority, a.start_delay)
    rt = f", --rt-priority {a.rt_priority}" if a.rt_priority else ""
    print(_fmt(res, f"\ndaemons at the defaults (200 Hz, 100 Hz publication, time scale 1{rt}), "
                    f"{a.seconds:g} s, no Rerun:"))
    out["no_rerun"] = res
    if not a.no_rerun:
        with tempfile.TemporaryDirectory() as d:
            res = cluster(a.seconds, True, free_port(), Path(d), a.rt_priority, a.start_delay)
        print(_fmt(res, "\nthe same with Rerun logging (each agent saving an .rrd):"))
        out["rerun"] = res
    load = os.getloadavg()
    steal = steal_fraction(st0, host_steal())
    print(f"\nload average after: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; "
          f"CPU stolen by the hypervisor during the runs: {100 * steal:.1f} %")
    out["steal_fraction"] = steal
    out["load_after"] = load
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
