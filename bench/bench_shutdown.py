"""How reliably and how fast ``agentd run`` stops on SIGTERM while it waits for the epoch.

A router in this process; then, ``--cycles`` times: start ``agentd run`` for the
leader with an ``--epoch-file`` that never appears, wait for its "waiting for
the epoch" line, send SIGTERM, and time its exit.  A process that has not exited
after 20 s is sent SIGABRT (``PYTHONFAULTHANDLER`` prints every thread's stack)
and the run stops there, printing those stacks: that is how a signal handler
blocking on ``Event.set`` inside ``Event.wait`` was found (see mascore.stop).

    .venv/bin/python bench/bench_shutdown.py [--cycles 60]
"""

from __future__ import annotations

import argparse
import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mascore.bus import open_router  # noqa: E402
from netem.stress import free_port  # noqa: E402

AGENTD = pathlib.Path(sys.executable).parent / "agentd"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=60)
    a = ap.parse_args()
    ep = f"tcp/127.0.0.1:{free_port()}"
    env = dict(os.environ, PYTHONFAULTHANDLER="1", OPENBLAS_NUM_THREADS="1")
    router = open_router([ep])
    times: list[float] = []
    try:
        with tempfile.TemporaryDirectory() as d:
            for i in range(a.cycles):
                p = subprocess.Popen(
                    [str(AGENTD), "run", str(ROOT / "deploy/scenarios/paper_a.toml"), "--agent",
                     "0", "--run-id", "shutdown", "--epoch-file", str(pathlib.Path(d) / "never"),
                     "--connect", ep], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                    env=env)
                line = p.stdout.readline()
                if "waiting for the epoch" not in line:
                    print(f"cycle {i}: did not start: {line}{p.communicate()[1][-2000:]}")
                    return 1
                t0 = time.monotonic()
                p.send_signal(signal.SIGTERM)
                try:
                    out, err = p.communicate(timeout=20)
                except subprocess.TimeoutExpired:
                    p.send_signal(signal.SIGABRT)
                    out, err = p.communicate()
                    print(f"cycle {i}: HUNG after SIGTERM; thread stacks:\n{err[-6000:]}")
                    return 1
                times.append(time.monotonic() - t0)
                if p.returncode != 0 or "stopped before the epoch" not in out:
                    print(f"cycle {i}: exit {p.returncode}: {out[-500:]}{err[-2000:]}")
                    return 1
    finally:
        router.close()
    times.sort()
    print(f"{len(times)} of {a.cycles} cycles exited cleanly on SIGTERM; exit time "
          f"median {times[len(times) // 2] * 1e3:.0f} ms, max {times[-1] * 1e3:.0f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
