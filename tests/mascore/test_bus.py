"""The transport seam: the in-memory bus and the real Zenoh bus behave alike."""

from __future__ import annotations

import os
import threading
import time

import pytest

from mascore.bus import MemoryBus, ZenohBus, key_matches, open_router


@pytest.mark.parametrize("expr,key,ok", [
    ("mas/r/raw/obs/1", "mas/r/raw/obs/1", True),
    ("mas/r/raw/*/1", "mas/r/raw/act/1", True),
    ("mas/r/raw/*", "mas/r/raw/obs/1", False),
    ("mas/r/**", "mas/r/raw/obs/1", True),
    ("mas/r/**", "mas/r", True),
    ("mas/**/1", "mas/r/link/obs/0/1", True),
    ("mas/**/2", "mas/r/link/obs/0/1", False),
    ("mas/q/**", "mas/r/raw/obs/1", False),
])
def test_key_matches(expr, key, ok):
    assert key_matches(expr, key) is ok


def test_memory_bus_delivers_to_matching_subscribers_only():
    got_a, got_b = [], []
    with MemoryBus() as bus:
        sub = bus.subscribe("mas/r/link/obs/*/2", lambda k, p: got_a.append((k, p)))
        bus.subscribe("mas/r/tel/*", lambda k, p: got_b.append((k, p)))
        bus.publish("mas/r/link/obs/1/2", b"x")
        bus.publish("mas/r/link/obs/1/3", b"y")
        bus.publish("mas/r/tel/4", b"z")
        sub.close()
        bus.publish("mas/r/link/obs/3/2", b"w")
    assert got_a == [("mas/r/link/obs/1/2", b"x")]
    assert got_b == [("mas/r/tel/4", b"z")]


@pytest.mark.multiprocess
def test_zenoh_bus_through_a_router():
    port = 20000 + os.getpid() % 20000
    ep = f"tcp/127.0.0.1:{port}"
    router = open_router((ep,))
    try:
        got, done = [], threading.Event()

        def cb(k, p):
            got.append((k, p))
            if len(got) == 50:
                done.set()

        with ZenohBus((ep,)) as a, ZenohBus((ep,)) as b:
            b.subscribe("mas/t/raw/**", cb)
            b.subscribe("mas/t/other/**", lambda k, p: got.append(("wrong", p)))
            time.sleep(0.5)
            for i in range(50):
                a.publish(f"mas/t/raw/obs/{i % 3}", b"m%d" % i)
            assert done.wait(5.0), f"only {len(got)} of 50 delivered"
        assert [p for _, p in got] == [b"m%d" % i for i in range(50)]
        assert all(k.startswith("mas/t/raw/obs/") for k, _ in got)
    finally:
        router.close()
