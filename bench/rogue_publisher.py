"""A rogue publisher: floods a live run's keys with garbage and well-formed-but-wrong messages.

    .venv/bin/python bench/rogue_publisher.py SCENARIO --run-id ID --connect EP
        [--tls-dir DIR --identity NAME] [--rate 5000] [--duration 10]
        [--epoch-ns NS --time-scale S] [--forge-as AGENT] [--forge-only]

It publishes, round robin, on every key an agent or netem listens to: every
agent's in-links (``link/<kind>/<src>/<dst>`` and ``link/in/<dst>``) and every
raw key (``raw/obs/<i>``, ``raw/act/<i>``), at up to ``--rate`` messages per
second, cycling through payloads that each fail one of the receivers' checks
(random bytes, not msgpack, a list, missing fields, wrong version, another run,
a sender the key does not carry, a wrong dimension, NaN, a send time in the
future or far in the past, oversize).  ``--forge-as A`` adds well-formed
messages claiming to be agent ``A`` on ``raw/obs/A`` with the run's current
scenario time (``--epoch-ns``, ``--time-scale``) and increasing sequence
numbers: what a receiver cannot tell from the real thing, which only the
router's access control stops.  ``--forge-only`` sends nothing else.

In secure mode give it a certificate of the run (``--tls-dir``, ``--identity``):
its own valid one without rights, or a follower's, to check that the router
drops everything.  It must never crash: a refused session is one line, exit 2.

Prints one JSON line: messages sent, wall seconds, achieved rate, own CPU %.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def payloads(run: str, src: int, dim: int) -> list[bytes]:
    """One payload per way to be wrong (each fails one check of :func:`mascore.wire.decode`)."""
    import msgpack

    from mascore import wire

    def env(**over):
        d = {"v": wire.VERSION, "run": run, "k": "obs", "src": src, "seq": 1, "t": 0,
             "x": [0.0] * dim}
        d.update(over)
        return msgpack.packb({k: v for k, v in d.items() if v is not None}, use_bin_type=True)

    return [
        os.urandom(48),                                   # not_msgpack (mostly)
        b"\xc1\xc1\xc1",                                  # never valid msgpack
        msgpack.packb([1, 2, 3]),                         # not_map
        env(x=None),                                      # missing_field
        env(v=99),                                        # bad_version
        env(run="another-run"),                           # wrong_run
        env(src=97),                                      # bad_sender
        env(x=[0.0] * (dim + 3)),                         # bad_dimension
        env(x=[float("nan")] * dim),                      # non_finite
        env(t=10**18),                                    # future_time
        env(seq=-1),                                      # bad_seq
        b"\x00" * (wire.MAX_PAYLOAD + 1),                 # oversize
    ]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario")
    ap.add_argument("--run-id", required=True)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--tls-dir")
    ap.add_argument("--identity")
    ap.add_argument("--rate", type=float, default=5000.0, help="messages per second (max)")
    ap.add_argument("--duration", type=float, default=10.0, help="wall seconds")
    ap.add_argument("--epoch-ns", type=int, default=None)
    ap.add_argument("--time-scale", type=float, default=1.0)
    ap.add_argument("--forge-as", type=int, default=None)
    ap.add_argument("--forge-only", action="store_true")
    a = ap.parse_args(argv)

    from scenario import load_scenario
    from mascore import wire
    from mascore.bus import open_bus
    from mascore.errors import ConfigError
    from mascore.security import security_options

    scn = load_scenario(a.scenario)
    run = a.run_id
    agents = (0, *scn.ids)
    keys = [wire.raw_key(run, k, i) for i in agents for k in ("obs", "act")]
    keys += [wire.link_key(run, lk.kind, lk.src, lk.dst) for lk in scn.links]
    keys += [wire.in_key(run, i) for i in agents]
    bad = payloads(run, 0, 2)
    try:
        bus = open_bus((a.connect,), security=security_options(a.tls_dir, a.identity, "rogue"))
    except ConfigError as e:
        print(f"rogue: {e}", file=sys.stderr, flush=True)
        return 2
    pubs = [bus.declare_publisher(k) for k in keys]
    forge = None
    if a.forge_as is not None:
        forge = bus.declare_publisher(wire.raw_key(run, "obs", a.forge_as))
    dt = 1.0 / a.rate
    sent, seq = 0, 10**9
    cpu0, t0 = os.times(), time.monotonic()
    end = t0 + a.duration
    nxt = t0
    with bus:
        while True:
            now = time.monotonic()
            if now >= end:
                break
            if now < nxt:
                time.sleep(min(nxt - now, 0.002))
                continue
            nxt += dt
            if forge is not None and (a.forge_only or sent % 2 == 0):
                epoch = a.epoch_ns or time.time_ns()
                t_ns = int((time.time_ns() - epoch) * a.time_scale)
                forge.put(wire.pack(run, "obs", a.forge_as, seq, t_ns, [5.0, 5.0]))
                seq += 1
            else:
                pubs[sent % len(pubs)].put(bad[(sent // len(pubs)) % len(bad)])
            sent += 1
        wall = time.monotonic() - t0
        cpu1 = os.times()
    cpu = 100.0 * ((cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)) / wall
    print(json.dumps({"sent": sent, "wall_s": round(wall, 3), "rate": round(sent / wall, 1),
                      "cpu_percent": round(cpu, 1), "keys": len(keys),
                      "identity": a.identity if a.tls_dir else None}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
