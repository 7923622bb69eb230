"""How long a Zenoh client takes to get its router back: Zenoh's default retry against ours.

    .venv/bin/python bench/bench_reconnect.py [--runs N]

A publisher at 100 Hz and a subscriber, both clients of a real ``agentd router`` on
loopback; the router is killed with SIGKILL and started again 0.5 s later.  Printed per
setting: when the messages that were lost were sent, relative to the restart (the
resumption of delivery), with the default ``connect/retry`` and with
``mascore.bus.CONNECT_RETRY`` (docs/faults.md, "Reconnection").
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from unittest import mock

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mascore import bus as mbus  # noqa: E402
from netem.stress import free_port  # noqa: E402

AGENTD = str(Path(sys.executable).with_name("agentd"))
DEFAULT_RETRY = {"period_init_ms": 1000, "period_max_ms": 4000, "period_increase_factor": 2}


def _router(ep: str) -> subprocess.Popen:
    p = subprocess.Popen([AGENTD, "router", "--listen", ep], stdout=subprocess.PIPE, text=True)
    p.stdout.readline()
    return p


def one(ep: str) -> float:
    """Seconds from the router's restart to the first message delivered again."""
    r = _router(ep)
    got: set[int] = set()
    sent: list[tuple[float, int]] = []
    with mbus.open_bus([ep]) as sub, mbus.open_bus([ep]) as pub:
        sub.subscribe("bench/x", lambda k, p: got.add(int(p)))
        pb = pub.declare_publisher("bench/x")
        t0 = time.monotonic()
        stop = threading.Event()

        def send() -> None:
            i = 0
            while not stop.is_set():
                pb.put(str(i).encode())
                sent.append((time.monotonic(), i))
                i += 1
                time.sleep(0.01)

        th = threading.Thread(target=send)
        th.start()
        time.sleep(1.5)
        r.send_signal(signal.SIGKILL)
        r.wait()
        time.sleep(0.5)
        t_restart = time.monotonic()
        r = _router(ep)
        time.sleep(6.0)
        stop.set()
        th.join()
    r.kill()
    r.wait()
    lost = [t for t, i in sent if i not in got and t > t0 + 1.0]
    return (max(lost) - t_restart) if lost else float("nan")


def main(runs: int) -> int:
    ep = f"tcp/127.0.0.1:{free_port()}"
    for name, retry in (("Zenoh default", DEFAULT_RETRY), ("CONNECT_RETRY", mbus.CONNECT_RETRY)):
        with mock.patch.object(mbus, "CONNECT_RETRY", retry):
            res = [one(ep) for _ in range(runs)]
        print(f"{name:14s} {retry}: delivery resumed "
              + ", ".join(f"{v:.2f}" for v in res) + " s after the restart")
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2)
    raise SystemExit(main(ap.parse_args().runs))
