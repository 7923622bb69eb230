"""The transport seam: one small bus interface, two implementations.

:class:`Bus` is everything agents, netem and the monitor ask of a network:
publications (:meth:`~Bus.publish`, or a :meth:`~Bus.declare_publisher` declared
up front), subscriptions, liveliness tokens and their subscriptions, and
queryables with the matching client call :meth:`~Bus.query`.

:class:`MemoryBus` delivers synchronously inside one process: ``publish``,
``query`` and a token's declaration call every matching callback before they
return, so a whole cluster (agents, proxy, monitor) can run in one process in
tests without a network.  :class:`ZenohBus` is a real Zenoh session; it is the
only code of the project that imports ``zenoh`` (``tests/test_layers.py``
enforces it), so logic written against :class:`Bus` is tested without a
network, and the network is tested without mocks (cf. httpx's
``BaseTransport`` / ``MockTransport``).

Threads (ZenohBus): subscriber and liveliness callbacks run on Zenoh's own
threads.  They must return quickly and never block: no :meth:`Bus.query`, no
sleeping, no lock held for long by another thread.  What may block runs on a
Python thread of the bus instead: queryable handlers always (the proxy's admin
handler reads trace files and takes the scheduler lock), and subscriptions
declared with ``channel=N`` (samples queue in a Zenoh FIFO channel of ``N``
samples that one Python thread drains).  An exception escaping a callback is
logged (once per subscription) and counted in :attr:`ZenohBus.callback_errors`;
it never reaches Zenoh's threads.

Size: over 400 lines because the protocol and its two implementations stay
side by side, operation by operation, so that they are read (and kept) alike.
"""

from __future__ import annotations

import json
import logging
import threading
from typing import TYPE_CHECKING, Callable, Protocol, Sequence

from mascore.errors import ConfigError

if TYPE_CHECKING:
    from mascore.security import Security

__all__ = [
    "Bus", "Publisher", "Subscription", "Callback", "LivenessCallback", "QueryHandler",
    "MemoryBus", "ZenohBus", "Router", "key_matches", "open_bus", "open_router",
    "zenoh_config",
]

log = logging.getLogger("mascore.bus")

#: ``callback(key, payload)`` of a subscription.
Callback = Callable[[str, bytes], None]
#: ``callback(key, alive)`` of a liveliness subscription: True when a token appears.
LivenessCallback = Callable[[str, bool], None]
#: ``handler(payload) -> reply`` of a queryable (empty payload for a query without
#: one; None: no reply from this queryable).
QueryHandler = Callable[[bytes], "bytes | None"]


class Subscription(Protocol):
    """Anything declared on a bus: ``close`` undeclares it (idempotent)."""

    def close(self) -> None: ...


class Publisher(Protocol):
    """A declared publisher of one key."""

    def put(self, payload: bytes) -> None: ...

    def close(self) -> None: ...


class Bus(Protocol):
    """What agents, netem and the monitor need from a network."""

    def publish(self, key: str, payload: bytes) -> None:
        """Publish once on ``key`` (declares the key's publisher on first use)."""

    def declare_publisher(self, key: str, *, block: bool = False) -> Publisher:
        """Declare the publisher of ``key`` now (before the first ``put``).

        ``block``: under congestion, wait instead of dropping (netem's link
        keys: the proxy must not add losses the scenario did not ask for).
        """

    def subscribe(self, key_expr: str, callback: Callback, *,
                  channel: int | None = None) -> Subscription:
        """Call ``callback(key, payload)`` for each publication matching ``key_expr``.

        ``channel``: queue up to that many samples and deliver them on a
        thread of the bus (not the transport's); None delivers on the
        transport's threads.
        """

    def declare_token(self, key: str) -> Subscription:
        """A liveliness token: ``key`` is alive until it is closed or the bus closes."""

    def subscribe_liveliness(self, key_expr: str, callback: LivenessCallback, *,
                             history: bool = True) -> Subscription:
        """Call ``callback(key, alive)`` when a token matching ``key_expr`` appears or goes.

        ``history``: report the tokens already alive at the declaration too.
        """

    def declare_queryable(self, key: str, handler: QueryHandler) -> Subscription:
        """Answer queries on ``key`` with ``handler(payload)`` (None: no reply)."""

    def query(self, key_expr: str, payload: bytes = b"", timeout: float = 5.0) -> list[bytes]:
        """Every reply to one query (each queryable's own; empty after ``timeout`` s)."""

    def close(self) -> None:
        """Undeclare everything and close."""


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


# --------------------------------------------------------------------------- memory


class _MemDecl:
    """One declaration on a :class:`MemoryBus` (subscription, token, queryable...)."""

    def __init__(self, bus: "MemoryBus", table: list, expr: str, fn, on_close=None) -> None:
        self.bus, self.table, self.expr, self.fn, self._on_close = bus, table, expr, fn, on_close

    def close(self) -> None:
        with self.bus._lock:
            if self not in self.table:
                return
            self.table.remove(self)
        if self._on_close is not None:
            self._on_close()


class _MemPublisher:
    def __init__(self, bus: "MemoryBus", key: str) -> None:
        self.bus, self.key = bus, key

    def put(self, payload: bytes) -> None:
        self.bus.publish(self.key, payload)

    def close(self) -> None:
        pass


class MemoryBus:
    """In-process bus: every operation calls the matching callbacks before it returns.

    ``channel`` and ``block`` are accepted and ignored (delivery is always
    synchronous, on the publisher's thread); an exception of a callback
    propagates to the publisher, so that tests see their bugs.  ``published``
    counts the publications.
    """

    def __init__(self) -> None:
        self._subs: list[_MemDecl] = []
        self._tokens: list[_MemDecl] = []
        self._live: list[_MemDecl] = []
        self._queryables: list[_MemDecl] = []
        self._pubs: dict[str, _MemPublisher] = {}
        self._lock = threading.Lock()
        self.published = 0

    def publish(self, key: str, payload: bytes) -> None:
        self.published += 1
        with self._lock:
            subs = [s for s in self._subs if key_matches(s.expr, key)]
        for s in subs:
            s.fn(key, bytes(payload))

    def declare_publisher(self, key: str, *, block: bool = False) -> _MemPublisher:
        with self._lock:
            pub = self._pubs.get(key)
            if pub is None:
                pub = self._pubs[key] = _MemPublisher(self, key)
        return pub

    def subscribe(self, key_expr: str, callback: Callback, *,
                  channel: int | None = None) -> _MemDecl:
        sub = _MemDecl(self, self._subs, key_expr, callback)
        with self._lock:
            self._subs.append(sub)
        return sub

    def _liveliness(self, key: str, alive: bool) -> None:
        with self._lock:
            subs = [s for s in self._live if key_matches(s.expr, key)]
        for s in subs:
            s.fn(key, alive)

    def declare_token(self, key: str) -> _MemDecl:
        tok = _MemDecl(self, self._tokens, key, None,
                       on_close=lambda: self._liveliness(key, False))
        with self._lock:
            self._tokens.append(tok)
        self._liveliness(key, True)
        return tok

    def subscribe_liveliness(self, key_expr: str, callback: LivenessCallback, *,
                             history: bool = True) -> _MemDecl:
        sub = _MemDecl(self, self._live, key_expr, callback)
        with self._lock:
            self._live.append(sub)
            alive = [t.expr for t in self._tokens if key_matches(key_expr, t.expr)]
        if history:
            for key in alive:
                callback(key, True)
        return sub

    def declare_queryable(self, key: str, handler: QueryHandler) -> _MemDecl:
        q = _MemDecl(self, self._queryables, key, handler)
        with self._lock:
            self._queryables.append(q)
        return q

    def query(self, key_expr: str, payload: bytes = b"", timeout: float = 5.0) -> list[bytes]:
        with self._lock:
            qs = [q for q in self._queryables if key_matches(key_expr, q.expr)]
        replies = [q.fn(bytes(payload)) for q in qs]
        return [bytes(r) for r in replies if r is not None]

    def close(self) -> None:
        with self._lock:
            tokens = list(self._tokens)
        for t in tokens:
            t.close()
        with self._lock:
            self._subs.clear()
            self._live.clear()
            self._queryables.clear()

    def __enter__(self) -> "MemoryBus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------- zenoh


#: Zenoh's runtime: the receive and accept workers hand each message over to the
#: application's thread instead of waking a second one (about a fifth less CPU per
#: received message, docs/agentd.md); ``tx`` is left alone (handing it over stalled a
#: chain of processes).  Read by Zenoh when the first session opens; an explicit
#: ``ZENOH_RUNTIME`` in the environment wins.
ZENOH_RUNTIME = "(rx: (handover: app), acc: (handover: app))"
#: Batches queued per link for the real-time priority (Zenoh's default is 2): bursts of
#: express messages no longer overflow it.
TX_QUEUE_REAL_TIME = 16


def _zenoh():
    import os

    os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)
    import zenoh

    return zenoh


def _check_secure_endpoints(endpoints: Sequence[str], option: str) -> None:
    for ep in endpoints:
        if not ep.startswith("tls/"):
            raise ConfigError(f"{option} {ep}: with TLS every endpoint must be tls/HOST:PORT "
                              f"(plain tcp would bypass the certificates)")


#: Zenoh's ``connect/retry``: reconnection to a router that went away (docs/faults.md).
CONNECT_RETRY = {"period_init_ms": 50, "period_max_ms": 100, "period_increase_factor": 1.5}


def zenoh_config(
    mode: str = "client",
    connect: Sequence[str] = ("tcp/127.0.0.1:7447",),
    listen: Sequence[str] = (),
    multicast_scouting: bool = False,
    security: "Security | None" = None,
    access_control: dict | None = None,
):
    """A Zenoh config that stays on the given endpoints (no scouting by default).

    Parameters
    ----------
    mode : str
        ``client``, ``peer`` or ``router``.
    connect, listen : sequence of str
        Endpoints.  With ``security`` every one must be ``tls/...``.
    multicast_scouting : bool
        Multicast scouting (off by default: only the given endpoints).
    security : mascore.security.Security, optional
        TLS with mutual authentication: only the ``tls`` link protocol,
        ``transport/link/tls/root_ca_certificate`` the run's CA (the only
        authority trusted, both ways), ``enable_mtls``, the process's
        certificate and key as ``connect_certificate`` / ``connect_private_key``
        (and, for routers and listening peers, ``listen_certificate`` /
        ``listen_private_key``), and ``verify_name_on_connect``: a client checks
        that the router's certificate names the address it dialled.
    access_control : dict, optional
        The ``access_control`` object (routers:
        :func:`mascore.security.router_access_control`).

    Raises
    ------
    ConfigError
        A ``tcp/`` endpoint with ``security``, or access control without it
        (certificate common names are the ACL's subjects).
    """
    zenoh = _zenoh()

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(multicast_scouting))
    if mode != "router":
        conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("transport/link/tx/queue/size/real_time", str(TX_QUEUE_REAL_TIME))
    # A session whose router goes away keeps retrying (Zenoh's default for an
    # established client session); retry after 50 ms, backing off to 0.1 s, so
    # that a restarted router is found within 0.1 s (docs/faults.md).
    conf.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
    if security is not None:
        _check_secure_endpoints(connect, "--connect")
        _check_secure_endpoints(listen, "--listen")
        tls = {"root_ca_certificate": str(security.ca), "enable_mtls": True,
               "verify_name_on_connect": True,
               "connect_certificate": str(security.cert),
               "connect_private_key": str(security.key)}
        if mode == "router" or listen:
            tls["listen_certificate"] = str(security.cert)
            tls["listen_private_key"] = str(security.key)
        conf.insert_json5("transport/link/protocols", json.dumps(["tls"]))
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    if access_control is not None:
        if security is None:
            raise ConfigError("--access-control: needs TLS (--tls-dir): the rules' subjects "
                              "are certificate common names")
        conf.insert_json5("access_control", json.dumps(access_control))
    return conf


def _undeclare(obj) -> None:
    try:
        obj.undeclare()
    except Exception:  # already undeclared, or the session is closing
        pass


class _Guard:
    """Runs user callbacks: an exception is logged once and counted, never propagated."""

    def __init__(self, bus: "ZenohBus", what: str) -> None:
        self.bus, self.what, self.logged = bus, what, False

    def failed(self) -> None:
        with self.bus._lock:
            self.bus.callback_errors += 1
        if not self.logged:
            self.logged = True
            log.exception("callback of %s failed (further failures only counted)", self.what)


class ZenohDecl:
    """A Zenoh declaration (subscriber, token, queryable); ``close`` undeclares it.

    With a draining thread (channel subscriptions, queryables), ``close`` also
    waits for the thread: the channel closes with the undeclaration.
    """

    def __init__(self, decl, thread: threading.Thread | None = None) -> None:
        self._decl = decl
        self._thread = thread

    def close(self) -> None:
        if self._decl is None:
            return
        decl, self._decl = self._decl, None
        _undeclare(decl)
        th = self._thread
        if th is not None and th is not threading.current_thread():
            th.join(timeout=5.0)


class ZenohPublisher:
    """A declared Zenoh publisher; ``put`` is the Zenoh publisher's own ``put``."""

    def __init__(self, pub) -> None:
        self._pub = pub
        self.put = pub.put

    def close(self) -> None:
        _undeclare(self._pub)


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
    security : mascore.security.Security, optional
        TLS with mutual authentication (:func:`zenoh_config`).

    Attributes
    ----------
    callback_errors : int
        Exceptions that escaped a callback or handler (logged once each).
    """

    def __init__(
        self,
        connect: Sequence[str] = ("tcp/127.0.0.1:7447",),
        mode: str = "client",
        listen: Sequence[str] = (),
        security: "Security | None" = None,
        access_control: dict | None = None,
    ) -> None:
        zenoh = _zenoh()

        self._z = zenoh
        self._session = zenoh.open(zenoh_config(mode, connect, listen, security=security,
                                                access_control=access_control))
        self._lock = threading.Lock()
        self._pubs: dict[tuple[str, bool], ZenohPublisher] = {}
        self._decls: list[ZenohDecl] = []
        self.callback_errors = 0

    # -- publications -----------------------------------------------------

    def declare_publisher(self, key: str, *, block: bool = False) -> ZenohPublisher:
        """Declare (once per key and congestion mode) the publisher of ``key``."""
        with self._lock:
            pub = self._pubs.get((key, block))
        if pub is None:
            z = self._z
            cc = z.CongestionControl.BLOCK if block else z.CongestionControl.DROP
            pub = ZenohPublisher(self._session.declare_publisher(
                key, congestion_control=cc, priority=z.Priority.REAL_TIME, express=True))
            with self._lock:
                self._pubs[(key, block)] = pub
        return pub

    def publish(self, key: str, payload: bytes) -> None:
        pub = self._pubs.get((key, False)) or self._pubs.get((key, True))
        if pub is None:
            pub = self.declare_publisher(key)
        pub.put(payload)

    # -- subscriptions ----------------------------------------------------

    def _keep(self, decl: ZenohDecl) -> ZenohDecl:
        with self._lock:
            self._decls.append(decl)
        return decl

    def subscribe(self, key_expr: str, callback: Callback, *,
                  channel: int | None = None) -> ZenohDecl:
        guard = _Guard(self, f"subscription {key_expr}")
        if channel is None:
            def on_sample(sample) -> None:
                try:
                    callback(str(sample.key_expr), sample.payload.to_bytes())
                except Exception:
                    guard.failed()

            return self._keep(ZenohDecl(self._session.declare_subscriber(key_expr, on_sample)))
        sub = self._session.declare_subscriber(key_expr, self._z.handlers.FifoChannel(channel))

        def drain() -> None:
            recv = sub.handler.recv
            while True:
                try:
                    sample = recv()
                except Exception:  # ZError: the channel closed with the undeclaration
                    return
                try:
                    callback(str(sample.key_expr), sample.payload.to_bytes())
                except Exception:
                    guard.failed()

        th = threading.Thread(target=drain, name=f"bus-rx {key_expr}", daemon=True)
        th.start()
        return self._keep(ZenohDecl(sub, th))

    def declare_token(self, key: str) -> ZenohDecl:
        return self._keep(ZenohDecl(self._session.liveliness().declare_token(key)))

    def subscribe_liveliness(self, key_expr: str, callback: LivenessCallback, *,
                             history: bool = True) -> ZenohDecl:
        guard = _Guard(self, f"liveliness {key_expr}")
        put = self._z.SampleKind.PUT

        def on_token(sample) -> None:
            try:
                callback(str(sample.key_expr), sample.kind == put)
            except Exception:
                guard.failed()

        return self._keep(ZenohDecl(self._session.liveliness().declare_subscriber(
            key_expr, on_token, history=history)))

    # -- queries ----------------------------------------------------------

    def declare_queryable(self, key: str, handler: QueryHandler) -> ZenohDecl:
        """Answer queries on ``key``; ``handler`` runs on a thread of this bus."""
        guard = _Guard(self, f"queryable {key}")
        qbl = self._session.declare_queryable(key, self._z.handlers.FifoChannel(64))

        def serve() -> None:
            recv = qbl.handler.recv
            while True:
                try:
                    query = recv()
                except Exception:  # ZError: closed with the undeclaration
                    return
                try:
                    p = query.payload
                    reply = handler(p.to_bytes() if p is not None else b"")
                    if reply is not None:
                        query.reply(key, bytes(reply))
                except Exception:
                    guard.failed()
                finally:
                    query.drop()    # the query ends now, not when Python collects it

        th = threading.Thread(target=serve, name=f"bus-query {key}", daemon=True)
        th.start()
        return self._keep(ZenohDecl(qbl, th))

    def query(self, key_expr: str, payload: bytes = b"", timeout: float = 5.0) -> list[bytes]:
        """Every queryable's reply (no consolidation: several shards answer on one key).

        Blocks up to ``timeout`` seconds: never call it from a callback.
        """
        z = self._z
        replies = self._session.get(key_expr, payload=payload or None, timeout=timeout,
                                    consolidation=z.ConsolidationMode.NONE)
        return [r.ok.payload.to_bytes() for r in replies if r.ok is not None]

    # -- lifecycle --------------------------------------------------------

    def close(self) -> None:
        with self._lock:
            decls, self._decls = self._decls, []
            pubs, self._pubs = list(self._pubs.values()), {}
        for d in decls:
            d.close()
        for p in pubs:
            p.close()
        try:
            self._session.close()
        except Exception:  # already closed
            pass

    def __enter__(self) -> "ZenohBus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Router:
    """A Zenoh session in router mode (:func:`open_router`).  Use as a context manager."""

    def __init__(self, session) -> None:
        self._session = session
        self.zid = str(session.info.zid())

    def close(self) -> None:
        try:
            self._session.close()
        except Exception:  # already closed
            pass

    def __enter__(self) -> "Router":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _first_line(exc: BaseException) -> str:
    return str(exc).split(" at /", 1)[0].strip().splitlines()[0] if str(exc) else repr(exc)


def open_router(listen: Sequence[str] = ("tcp/127.0.0.1:7447",),
                connect: Sequence[str] = (), security: "Security | None" = None,
                access_control: dict | None = None) -> Router:
    """Open a Zenoh router (what ``deploy`` starts; nothing downloaded).

    Parameters
    ----------
    listen, connect : sequence of str
        Endpoints (``tls/...`` with ``security``).
    security : mascore.security.Security, optional
        The router's certificate: TLS with mutual authentication on every link.
    access_control : dict, optional
        Zenoh's ``access_control`` object
        (:func:`mascore.security.router_access_control`); needs ``security``.

    Raises
    ------
    ConfigError
        One line naming the endpoints, when the address is taken or invalid
        (or the TLS files cannot be loaded).
    """
    zenoh = _zenoh()

    conf = zenoh_config("router", connect=connect, listen=listen, security=security,
                        access_control=access_control)
    try:
        session = zenoh.open(conf)
    except Exception as e:  # zenoh.ZError: the address is taken or invalid
        raise ConfigError(f"--listen {','.join(listen)}: cannot open the router: "
                          f"{_first_line(e)}") from None
    return Router(session)


def open_bus(connect: Sequence[str], mode: str = "client", listen: Sequence[str] = (),
             security: "Security | None" = None,
             access_control: dict | None = None) -> ZenohBus:
    """A :class:`ZenohBus`; an unreachable router is one line (ConfigError).

    With ``security``, a router that refuses this process's certificate (another
    run's CA, or none) is the same one line.
    """
    if security is not None:
        _check_secure_endpoints(connect, "--connect")
        _check_secure_endpoints(listen, "--listen")
    try:
        return ZenohBus(connect=connect, mode=mode, listen=listen, security=security,
                        access_control=access_control)
    except Exception as e:                 # zenoh.ZError: nothing listens there, bad endpoint
        opt, eps = ("--listen", listen) if mode == "router" else ("--connect", connect)
        raise ConfigError(f"{opt}: cannot open a Zenoh {mode} session with "
                          f"{', '.join(eps) or 'no endpoint'} ({_first_line(e)})") from None
