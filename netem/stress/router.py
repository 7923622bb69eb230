"""The stress run's standalone router: ``python -m netem.stress.router ENDPOINT``.

A Python process holding one Zenoh session in router mode, opened by the same
call as ``netem run --listen`` (:func:`mascore.bus.open_bus` with
``mode="router"``) and doing nothing else: the bare transport's router of
the floor (``pub -> router -> receiver``), and the router between the shards
when there are several (one router must route between processes that each
serve only some links).  It runs until SIGINT or SIGTERM.
"""

from __future__ import annotations

import signal
import sys

from mascore.bus import open_bus
from mascore.errors import ConfigError
from mascore.stop import StopRequest

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Listen on ``argv[0]`` until SIGINT/SIGTERM; exit 1 (one line) if the port is taken."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m netem.stress.router ENDPOINT", file=sys.stderr)
        return 2
    stop = StopRequest(slice_s=0.1)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop.handler)
    try:
        bus = open_bus((), mode="router", listen=(args[0],))
    except ConfigError as exc:
        print(f"netem stress router: {exc}", file=sys.stderr, flush=True)
        return 1
    print(f"netem stress router: listening on {args[0]}", flush=True)
    try:
        stop.wait()
    finally:
        bus.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
