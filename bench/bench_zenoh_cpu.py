"""CPU cost of Python-Zenoh messaging alone, the floor under an agent's CPU figure.

One process: a Zenoh router (``netem.bus.open_router``) and two client sessions
(``netem.bus.ZenohBus``) on loopback; for 8 s the first publishes 100-byte
messages at 300 Hz (what a follower sends at the defaults: obs, act and tel at
100 Hz) and the second receives them through a callback.  Prints the process's
CPU (``os.times``) as a percentage of one core, idle and publishing.

    .venv/bin/python bench/bench_zenoh_cpu.py [--rate 300] [--seconds 8]
"""

from __future__ import annotations

import argparse
import os
import time

from netem.bus import ZenohBus, open_router


def measure(publish: bool, rate: float, seconds: float, port: int) -> tuple[float, int]:
    ep = f"tcp/127.0.0.1:{port}"
    router = open_router((ep,))
    try:
        with ZenohBus((ep,)) as a, ZenohBus((ep,)) as b:
            got = [0]
            b.subscribe("bench/**", lambda k, p: got.__setitem__(0, got[0] + 1))
            time.sleep(1.0)
            t0, w0 = os.times(), time.time()
            nxt, end = w0, w0 + seconds
            while time.time() < end:
                if publish:
                    a.publish("bench/x", b"x" * 100)
                nxt += 1.0 / rate
                time.sleep(max(0.0, nxt - time.time()))
            t1 = os.times()
            cpu = (t1.user - t0.user + t1.system - t0.system) / (time.time() - w0)
            return 100.0 * cpu, got[0]
    finally:
        router.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=300.0)
    ap.add_argument("--seconds", type=float, default=8.0)
    a = ap.parse_args()
    port = 21000 + os.getpid() % 20000
    print(f"load average at start: {os.getloadavg()[0]:.2f}")
    for publish in (False, True):
        cpu, n = measure(publish, a.rate, a.seconds, port)
        what = f"publishing and receiving {a.rate:.0f} msg/s" if publish else "idle"
        print(f"router + 2 sessions, {what}: {cpu:.1f} % of a core ({n} received)")


if __name__ == "__main__":
    main()
