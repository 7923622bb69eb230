"""The transport seam: every Bus operation, on the in-memory bus and on a real Zenoh bus.

The Zenoh cases run two ZenohBus clients through a router opened in this
process (:func:`mascore.bus.open_router`) on a free loopback port: no mocks.
Zenoh delivers on its own threads, so the checks wait (bounded) for what the
MemoryBus delivers before the call returns.
"""

from __future__ import annotations

import socket
import threading
import time

import pytest

from mascore.bus import MemoryBus, ZenohBus, key_matches, open_bus, open_router
from mascore.errors import ConfigError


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


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Pair:
    """Two buses that see each other: ``a`` and ``b`` (the same MemoryBus, or two
    Zenoh clients of one router)."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self.router = None
        self._barriers = 0
        if kind == "memory":
            self.a = self.b = MemoryBus()
        else:
            ep = f"tcp/127.0.0.1:{_free_port()}"
            self.router = open_router((ep,))
            self.a, self.b = ZenohBus((ep,)), ZenohBus((ep,))

    def settle(self) -> None:
        """Let declarations propagate (Zenoh: through the router; memory: at once).

        Zenoh: a barrier each way rather than a fixed sleep (0.4 s was not enough on a
        loaded host): one side subscribes to a fresh key and the other publishes to it
        until a sample arrives.  A session's declarations reach the router in order, so
        once the barrier's subscription is known there, the ones before it are too."""
        if self.kind != "zenoh":
            return
        for src, dst in ((self.a, self.b), (self.b, self.a)):
            self._barriers += 1
            key = f"mas/t/settle/{self._barriers}"
            got = threading.Event()
            sub = dst.subscribe(key, lambda *_: got.set())
            end = time.monotonic() + 30
            while not got.is_set():
                assert time.monotonic() < end, "declarations did not propagate within 30 s"
                src.publish(key, b"")
                got.wait(0.02)
            sub.close()

    def close(self) -> None:
        self.a.close()
        if self.b is not self.a:
            self.b.close()
        if self.router is not None:
            self.router.close()


@pytest.fixture(params=["memory", pytest.param("zenoh", marks=pytest.mark.multiprocess)])
def pair(request):
    p = Pair(request.param)
    yield p
    p.close()


def wait_for(pred, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


class Inbox:
    def __init__(self) -> None:
        self.got: list = []
        self.lock = threading.Lock()

    def __call__(self, *item) -> None:
        with self.lock:
            self.got.append(item)

    def items(self) -> list:
        with self.lock:
            return list(self.got)


def test_publish_subscribe_and_close(pair):
    inbox, other = Inbox(), Inbox()
    sub = pair.b.subscribe("mas/t/raw/**", inbox)
    pair.b.subscribe("mas/t/other/**", other)
    # block: a default publisher drops when Zenoh's queue is full (CongestionControl.DROP),
    # and 50 puts in a row on a loaded host filled it (25 of 50 arrived); blocking ones
    # deliver all, in order, which is what this checks
    pubs = [pair.a.declare_publisher(f"mas/t/raw/obs/{i}", block=True) for i in range(3)]
    pair.settle()
    for i in range(50):
        pubs[i % 3].put(b"m%d" % i)
    pair.a.publish("mas/t/raw/act/9", b"direct")        # declared on first use
    assert wait_for(lambda: len(inbox.items()) >= 50), f"{len(inbox.items())} of 50"
    got = inbox.items()
    assert [p for _, p in got[:50]] == [b"m%d" % i for i in range(50)]   # in order
    assert [k for k, _ in got[:3]] == [f"mas/t/raw/obs/{i}" for i in range(3)]
    assert other.items() == []
    sub.close()
    sub.close()                                           # idempotent
    pair.settle()
    n = len(inbox.items())
    pubs[0].put(b"after close")
    time.sleep(0.2 if pair.kind == "zenoh" else 0)
    assert len(inbox.items()) == n


def test_blocking_publisher_and_channel_subscription(pair):
    inbox = Inbox()
    caller = []

    def on(k, p):
        caller.append(threading.current_thread().name)
        inbox(k, p)

    pair.b.subscribe("mas/t/link/**", on, channel=256)
    pub = pair.a.declare_publisher("mas/t/link/obs/1/2", block=True)
    assert pair.a.declare_publisher("mas/t/link/obs/1/2", block=True) is pub   # declared once
    pair.settle()
    for i in range(100):
        pub.put(b"%d" % i)
    assert wait_for(lambda: len(inbox.items()) == 100)
    assert [p for _, p in inbox.items()] == [b"%d" % i for i in range(100)]
    if pair.kind == "zenoh":             # drained by the bus' own Python thread
        assert set(caller) == {"bus-rx mas/t/link/**"}
    else:                                # memory: synchronous, on the publisher's thread
        assert set(caller) == {threading.current_thread().name}


def test_liveliness_tokens(pair):
    seen = Inbox()
    tok1 = pair.a.declare_token("mas/t/alive/1")
    pair.settle()
    live = pair.b.subscribe_liveliness("mas/t/alive/*", seen)      # history: 1 already alive
    assert wait_for(lambda: ("mas/t/alive/1", True) in seen.items())
    tok2 = pair.a.declare_token("mas/t/alive/2")
    pair.a.declare_token("mas/t/elsewhere/3")
    assert wait_for(lambda: ("mas/t/alive/2", True) in seen.items())
    tok1.close()
    assert wait_for(lambda: ("mas/t/alive/1", False) in seen.items())
    live.close()
    pair.settle()
    tok2.close()
    time.sleep(0.2 if pair.kind == "zenoh" else 0)
    assert ("mas/t/alive/2", False) not in seen.items()          # closed: no more news
    assert all(k.startswith("mas/t/alive/") for k, _ in seen.items())
    # without history, a token already alive is not reported
    quiet = Inbox()
    pair.a.declare_token("mas/t/alive/4")
    pair.settle()
    pair.b.subscribe_liveliness("mas/t/alive/*", quiet, history=False)
    time.sleep(0.2 if pair.kind == "zenoh" else 0)
    assert quiet.items() == []


def test_queryable_and_query(pair):
    asked = Inbox()
    handler_threads = []

    def echo(payload: bytes) -> bytes:
        handler_threads.append(threading.current_thread().name)
        asked(payload)
        return b"echo:" + payload

    def silent(payload: bytes):
        asked(b"silent " + payload)
        return None                         # no reply from this one

    q1 = pair.a.declare_queryable("mas/t/netem/admin", echo)
    pair.a.declare_queryable("mas/t/netem/admin", silent)
    pair.a.declare_queryable("mas/t/other", lambda p: b"other")
    pair.settle()
    assert pair.b.query("mas/t/netem/admin", b'{"op": "get"}') == [b'echo:{"op": "get"}']
    assert pair.b.query("mas/t/netem/admin") == [b"echo:"]        # no payload: empty bytes
    assert sorted(asked.items()) == sorted([(b'{"op": "get"}',), (b"silent " + b'{"op": "get"}',),
                                            (b"",), (b"silent ",)])
    # several queryables that answer: every reply comes back (no consolidation)
    pair.b.declare_queryable("mas/t/netem/admin", lambda p: b"second")
    pair.settle()
    assert sorted(pair.a.query("mas/t/netem/admin", b"x")) == [b"echo:x", b"second"]
    if pair.kind == "zenoh":               # handlers run on the bus' thread, not Zenoh's
        assert set(handler_threads) == {"bus-query mas/t/netem/admin"}
    q1.close()
    pair.settle()
    assert pair.b.query("mas/t/nothing/here", b"x", timeout=0.5) == []


def test_a_failing_callback_is_contained(pair, caplog):
    inbox = Inbox()

    def bad(k, p):
        raise RuntimeError("bug in a callback")

    pair.b.subscribe("mas/t/x/*", bad)
    pair.b.subscribe("mas/t/x/*", inbox)
    pub = pair.a.declare_publisher("mas/t/x/1")
    pair.settle()
    if pair.kind == "memory":
        # synchronous: the exception reaches the publisher (tests see their bugs)
        with pytest.raises(RuntimeError):
            pub.put(b"1")
        return
    with caplog.at_level("ERROR", logger="mascore.bus"):
        for i in range(5):
            pub.put(b"%d" % i)
        assert wait_for(lambda: len(inbox.items()) == 5)
        assert wait_for(lambda: pair.b.callback_errors == 5)
    assert sum("callback of subscription mas/t/x/* failed" in r.message
               for r in caplog.records) == 1                  # logged once, counted each time


@pytest.mark.multiprocess
def test_open_bus_and_router_refusals_are_one_line():
    port = _free_port()
    with pytest.raises(ConfigError, match=r"^--connect: cannot open a Zenoh client session "
                                          rf"with tcp/127\.0\.0\.1:{port} \(") as e:
        open_bus((f"tcp/127.0.0.1:{port}",))
    assert "\n" not in str(e.value)
    ep = f"tcp/127.0.0.1:{_free_port()}"
    with open_router((ep,)) as r:
        assert r.zid
        with pytest.raises(ConfigError, match=rf"^--listen {ep}: cannot open the router: "):
            open_router((ep,))
