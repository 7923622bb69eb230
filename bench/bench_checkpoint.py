"""The cost of an agent's checkpoint (prints it; not a test).

For the largest agent of the paper scenario (follower 3: 18 state entries):

1. on the agent's tick, what a checkpoint tick adds: the runtime's counters and
   :meth:`agentd.checkpoint.CheckpointWriter.submit` (a copy of the state);
2. on the writer's thread: :func:`agentd.checkpoint.encode` and
   :func:`agentd.checkpoint.write_checkpoint` (temp file, fsync, rotation,
   rename, fsync of the directory) into ``--dir`` (default: a directory in
   the current one, so on the disk the runs use; ``/tmp`` may be memory);
3. :func:`agentd.checkpoint.decode` (once, at a restart).

Usage::

    .venv/bin/python bench/bench_checkpoint.py [--writes 200] [--dir DIR]

(``--dir``: kept; the default temp directory is removed.)
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "agentd"))

import numpy as np  # noqa: E402

from agentd.checkpoint import CheckpointWriter, Identity, decode, encode, write_checkpoint  # noqa: E402
from agentd.model import build_agent  # noqa: E402
from agentd.runtime import AgentRuntime  # noqa: E402
from agentd_testlib import PAPER_A, agent_wiring, paper_gains_a  # noqa: E402
from scenario import load_scenario  # noqa: E402
from mascore.bus import MemoryBus  # noqa: E402
from mascore.clock import ScenarioClock  # noqa: E402


def _us(f, n: int) -> float:
    c0 = time.perf_counter_ns()
    for _ in range(n):
        f()
    return (time.perf_counter_ns() - c0) / n / 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--writes", type=int, default=200)
    ap.add_argument("--dir", help="where the checkpoints go (default: a temp dir in .)")
    a = ap.parse_args()
    scn = load_scenario(PAPER_A)
    dt = 0.005
    model = build_agent(scn, 3, paper_gains_a(), dt)
    st = model.initial_state()
    for k in range(400):
        st, _ = model.step(k * dt, st, ())
    ident = Identity("bench", 1, 3, scn.hash, 5_000_000)
    d = Path(a.dir) if a.dir else Path(tempfile.mkdtemp(prefix="bench-ckpt-", dir="."))
    d.mkdir(parents=True, exist_ok=True)
    rt = AgentRuntime(model, MemoryBus(), ScenarioClock(0, 1.0), agent_wiring(scn, "bench", dt))
    rt.subscribe()
    w = CheckpointWriter(d / "thread", ident, fsync=False)
    w.submit(st)
    w.flush()

    def hot():
        w.submit(st, rt.runtime_counters())

    hot_us = _us(hot, 2000)
    w.flush()
    w.close()
    data = encode(ident, st, rt.runtime_counters())
    enc_us = _us(lambda: encode(ident, st, rt.runtime_counters()), 2000)
    dec_us = _us(lambda: decode(data), 2000)
    ns = []
    for _ in range(a.writes):
        c0 = time.perf_counter_ns()
        write_checkpoint(d, 3, encode(ident, st, rt.runtime_counters()))
        ns.append(time.perf_counter_ns() - c0)
    ms = np.asarray(ns) / 1e6
    print(f"checkpoint of agent 3 ({st.layout.size} state entries): {len(data)} bytes")
    print(f"  on the tick (counters + submit, a copy):  {hot_us:.1f} us")
    print(f"  encode (msgpack + sha256):                {enc_us:.1f} us")
    print(f"  encode + atomic write with fsync ({a.writes}, {d}):")
    print(f"      p50 {np.percentile(ms, 50):.3f} ms, p99 {np.percentile(ms, 99):.3f} ms, "
          f"max {ms.max():.3f} ms")
    print(f"  decode and check (at a restart):          {dec_us:.1f} us")
    if not a.dir:
        shutil.rmtree(d)


if __name__ == "__main__":
    main()
