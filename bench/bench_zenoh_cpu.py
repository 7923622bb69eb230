"""CPU cost of Python-Zenoh messaging alone: the floor under an agent's CPU figure.

Three processes on loopback, as in a run: a Zenoh router
(``mascore.bus.open_router``); a feeder publishing 100-byte messages at ``R``
msg/s; and an agent-shaped process with no control code: a 200 Hz loop on
absolute deadlines that publishes three 100-byte messages every second tick
(obs, act and tel at 100 Hz, as a follower at the defaults) and receives the
feeder's messages through a :class:`mascore.bus.ZenohBus` callback, as agentd
does.  For each ``R`` it prints the agent-shaped process' CPU (``os.times``)
as a percentage of one core, and how it splits over threads (Zenoh's ``rx-*``
receive workers, the Python callback thread, the loop).  The slope over ``R``
is the CPU cost of receiving one message; with it, the floor of each paper
agent at the defaults (what it receives: 100 Hz per in-link, plus its own
delayed command) is printed next to the 3 % target.

    .venv/bin/python bench/bench_zenoh_cpu.py [--rates 0,100,200,300] [--seconds 10]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PAYLOAD = bytes(100)


def _router(ep: str, stop) -> None:
    from mascore.bus import open_router

    r = open_router((ep,))
    stop.wait()
    r.close()


def _feeder(ep: str, rate: float, seconds: float, go) -> None:
    from mascore.bus import ZenohBus

    with ZenohBus((ep,)) as bus:
        bus.declare_publisher("bench/in/x")
        go.wait()
        if rate <= 0:
            time.sleep(seconds)
            return
        nxt = time.monotonic()
        end = nxt + seconds
        while nxt < end:
            bus.publish("bench/in/x", PAYLOAD)
            nxt += 1.0 / rate
            time.sleep(max(0.0, nxt - time.monotonic()))


def _threads() -> dict[str, float]:
    """CPU seconds per thread name of this process (names merged: rx-0 + rx-1 -> rx)."""
    out: dict[str, float] = {}
    tck = os.sysconf("SC_CLK_TCK")
    main = str(os.getpid())
    for t in os.listdir("/proc/self/task"):
        try:
            f = open(f"/proc/self/task/{t}/stat").read().rsplit(")", 1)[1].split()
            name = open(f"/proc/self/task/{t}/comm").read().strip()
        except OSError:
            continue
        name = "loop" if t == main else name.split("-")[0]
        name = "callback" if name == "python" else name
        out[name] = out.get(name, 0.0) + (int(f[11]) + int(f[12])) / tck
    return out


def _agent(ep: str, seconds: float, go, q) -> None:
    from mascore.bus import ZenohBus

    got = [0]
    with ZenohBus((ep,)) as bus:
        keys = [f"bench/out/{k}" for k in ("obs", "act", "tel")]
        for k in keys:
            bus.declare_publisher(k)
        bus.subscribe("bench/in/**", lambda key, payload: got.__setitem__(0, got[0] + 1))
        time.sleep(1.0)
        go.set()
        time.sleep(0.5)
        th0, t0, w0 = _threads(), os.times(), time.monotonic()
        n0 = got[0]        # what arrived before the window is not the window's
        k = 0
        while True:
            k += 1
            deadline = w0 + k * 0.005
            if deadline > w0 + seconds:
                break
            time.sleep(max(0.0, deadline - time.monotonic()))
            if k % 2 == 0:
                for key in keys:
                    bus.publish(key, PAYLOAD)
        t1, th1, w1 = os.times(), _threads(), time.monotonic()
        n = got[0] - n0
    cpu = (t1.user - t0.user + t1.system - t0.system) / (w1 - w0)
    threads = {name: (th1[name] - th0.get(name, 0.0)) / (w1 - w0) for name in th1}
    q.put((100.0 * cpu, n / (w1 - w0), {k: 100.0 * v for k, v in threads.items()}))


def measure(rate: float, seconds: float, port: int) -> tuple[float, float, dict]:
    ctx = mp.get_context("spawn")
    ep = f"tcp/127.0.0.1:{port}"
    stop, go, q = ctx.Event(), ctx.Event(), ctx.Queue()
    router = ctx.Process(target=_router, args=(ep, stop))
    router.start()
    time.sleep(1.0)
    try:
        agent = ctx.Process(target=_agent, args=(ep, seconds, go, q))
        feeder = ctx.Process(target=_feeder, args=(ep, rate, seconds + 2.0, go))
        agent.start()
        feeder.start()
        res = q.get(timeout=seconds + 60.0)
        agent.join(10.0)
        feeder.join(seconds + 10.0)
        return res
    finally:
        stop.set()
        router.join(10.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", default="0,100,200,300",
                    help="messages per second the agent-shaped process receives")
    ap.add_argument("--seconds", type=float, default=10.0)
    a = ap.parse_args()
    rates = [float(v) for v in a.rates.split(",")]
    from netem.stress import free_port
    print(f"# bench_zenoh_cpu on {os.cpu_count()} cores, load average at start "
          f"{os.getloadavg()[0]:.2f}", flush=True)
    xs, ys = [], []
    for rate in rates:
        cpu, got, th = measure(rate, a.seconds, free_port())
        split = ", ".join(f"{k} {v:.2f} %" for k, v in sorted(th.items(), key=lambda kv: -kv[1])
                          if v >= 0.05)
        print(f"[receive {rate:g}/s] 200 Hz loop + 300 msg/s published, {got:.0f} msg/s "
              f"received: {cpu:.2f} % of a core ({split})", flush=True)
        xs.append(got), ys.append(cpu)
    if len(xs) < 2:
        return
    n = len(xs)
    mx, my = sum(xs) / n, sum(ys) / n
    slope = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sum((x - mx) ** 2 for x in xs)
    base = my - slope * mx
    us = slope / 100.0 * 1e6
    print(f"[fit] CPU = {base:.2f} % + {us:.0f} us per received message", flush=True)

    from scenario import load_scenario

    scn = load_scenario(ROOT / "deploy" / "scenarios" / "paper_a.toml")
    hz = scn.runtime.publish_hz
    for i in (0, *scn.ids):
        recv = hz * len(scn.in_neighbors(i)) + (hz if i else 0.0)
        floor = base + slope * recv
        print(f"[floor] agent {i}: receives {recv:.0f} msg/s at the defaults -> transport "
              f"floor {floor:.2f} % of a core (target 3 %)", flush=True)


if __name__ == "__main__":
    main()
