"""The transport seam: one small bus interface, two implementations.

:class:`MemoryBus` delivers synchronously inside one process (tests, offline
simulation); :class:`ZenohBus` is a real Zenoh session.  Logic written against
:class:`Bus` is tested without a network, and the network is tested without
mocks (cf. httpx's ``BaseTransport`` / ``MockTransport``).
"""

from __future__ import annotations

import json
import threading
from typing import Callable, Protocol, Sequence

from mascore.errors import ConfigError

Callback = Callable[[str, bytes], None]


class Subscription(Protocol):
    def close(self) -> None: ...


class Bus(Protocol):
    """What agents, netem and the monitor need from a network."""

    def publish(self, key: str, payload: bytes) -> None: ...

    def subscribe(self, key_expr: str, callback: Callback) -> Subscription: ...

    def close(self) -> None: ...


def key_matches(expr: str, key: str) -> bool:
    """Zenoh key-expression match for ``*`` (one chunk) and ``**`` (any chunks)."""
    e, k = expr.split("/"), key.split("/")

    def rec(i: int, j: int) -> bool:
        if i == len(e):
            return j == len(k)
        if e[i] == "**":
            return any(rec(i + 1, jj) for jj in range(j, len(k) + 1))
        if j == len(k):
            return False
        if e[i] == "*" or e[i] == k[j]:
            return rec(i + 1, j + 1)
        return False

    return rec(0, 0)


class _MemSub:
    def __init__(self, bus: "MemoryBus", expr: str, cb: Callback) -> None:
        self.bus, self.expr, self.cb = bus, expr, cb

    def close(self) -> None:
        with self.bus._lock:
            if self in self.bus._subs:
                self.bus._subs.remove(self)


class MemoryBus:
    """In-process bus: ``publish`` calls every matching callback before it returns."""

    def __init__(self) -> None:
        self._subs: list[_MemSub] = []
        self._lock = threading.Lock()
        self.published = 0

    def publish(self, key: str, payload: bytes) -> None:
        self.published += 1
        with self._lock:
            subs = [s for s in self._subs if key_matches(s.expr, key)]
        for s in subs:
            s.cb(key, bytes(payload))

    def subscribe(self, key_expr: str, callback: Callback) -> _MemSub:
        sub = _MemSub(self, key_expr, callback)
        with self._lock:
            self._subs.append(sub)
        return sub

    def close(self) -> None:
        with self._lock:
            self._subs.clear()

    def __enter__(self) -> "MemoryBus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def zenoh_config(
    mode: str = "client",
    connect: Sequence[str] = ("tcp/127.0.0.1:7447",),
    listen: Sequence[str] = (),
    multicast_scouting: bool = False,
):
    """A Zenoh config that stays on the given endpoints (no scouting by default)."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(multicast_scouting))
    if mode != "router":
        conf.insert_json5("scouting/gossip/enabled", "false")
    return conf


class ZenohSubscription:
    def __init__(self, sub) -> None:
        self._sub = sub

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:
            pass


class ZenohBus:
    """A real Zenoh session.  Use as a context manager.

    Parameters
    ----------
    connect : sequence of str
        Router endpoints (default the local router on loopback).
    mode : str
        ``client`` (default; talks through a router) or ``peer``.
    listen : sequence of str
        Endpoints to listen on (peers and routers only).
    """

    def __init__(
        self,
        connect: Sequence[str] = ("tcp/127.0.0.1:7447",),
        mode: str = "client",
        listen: Sequence[str] = (),
    ) -> None:
        import zenoh

        self._zenoh = zenoh
        self.session = zenoh.open(zenoh_config(mode, connect, listen))
        self._pubs: dict[str, object] = {}
        self._subs: list[ZenohSubscription] = []
        self._tokens: list[object] = []

    def declare_publisher(self, key: str):
        """Declare (once) the publisher of ``key``; ``publish`` declares on first use."""
        pub = self._pubs.get(key)
        if pub is None:
            z = self._zenoh
            pub = self.session.declare_publisher(
                key, congestion_control=z.CongestionControl.DROP,
                priority=z.Priority.REAL_TIME, express=True,
            )
            self._pubs[key] = pub
        return pub

    def publish(self, key: str, payload: bytes) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            pub = self.declare_publisher(key)
        pub.put(payload)

    def subscribe(self, key_expr: str, callback: Callback) -> ZenohSubscription:
        def handler(sample) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes())

        sub = ZenohSubscription(self.session.declare_subscriber(key_expr, handler))
        self._subs.append(sub)
        return sub

    def declare_token(self, key: str):
        """A liveliness token: others see ``key`` alive while this bus is open."""
        tok = self.session.liveliness().declare_token(key)
        self._tokens.append(tok)
        return tok

    def close(self) -> None:
        for s in self._subs:
            s.close()
        for p in self._pubs.values():
            try:
                p.undeclare()
            except Exception:
                pass
        for t in self._tokens:
            try:
                t.undeclare()
            except Exception:
                pass
        self._subs.clear()
        self._pubs.clear()
        self._tokens.clear()
        try:
            self.session.close()
        except Exception:
            pass

    def __enter__(self) -> "ZenohBus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_router(listen: Sequence[str] = ("tcp/127.0.0.1:7447",)):
    """Open a Zenoh session in router mode (what ``deploy`` starts; nothing downloaded)."""
    import zenoh

    return zenoh.open(zenoh_config("router", connect=(), listen=listen))


def open_bus(connect: Sequence[str], mode: str = "client", listen: Sequence[str] = ()):
    """A :class:`mascore.bus.ZenohBus`; an unreachable router is one line (ConfigError)."""
    try:
        return ZenohBus(connect=connect, mode=mode, listen=listen)
    except Exception as e:                 # zenoh.ZError: nothing listens there, bad endpoint
        msg = str(e).split(" at /", 1)[0].strip()
        raise ConfigError(f"--connect: cannot open a Zenoh {mode} session with "
                          f"{', '.join(connect) or 'no endpoint'} ({msg})") from None
