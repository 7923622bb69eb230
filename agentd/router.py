"""The run's Zenoh router, started from Python (Zenoh's router mode; nothing downloaded).

Every other process of a run is a Zenoh *client* of this router
(``--connect tcp/127.0.0.1:7447``).  Multicast scouting is off, so the router
only talks on the endpoints it is given; the default listens on loopback
only.  For several hosts, give it a routable address
(``--listen tcp/192.0.2.10:7447``) or run one router per site and point them at
each other with ``--connect`` (see docs/deploy.md).

Secure mode (``--tls-dir DIR --access-control DIR/access_control.json``, what
``deploy/run_cluster.sh`` starts by default): ``tls/`` endpoints only, every
client authenticated by a certificate of the run's CA, and every message
checked against the run's rules (``mascore.security.router_access_control``,
docs/security.md).
"""

from __future__ import annotations

import signal
import sys
import threading
from typing import Sequence

from mascore.bus import open_router
from mascore.errors import ConfigError
from mascore.logfmt import NodeLog
from mascore.security import ROUTER, read_access_control, security_options
from mascore.status import NodeStatus, open_status
from mascore.stop import StopRequest

DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)


def parse_endpoint(ep: str) -> str:
    """Validate a Zenoh TCP/UDP endpoint ``proto/host:port``; return it unchanged.

    Raises
    ------
    ConfigError
        With a one-line message naming the endpoint.
    """
    proto, sep, addr = ep.partition("/")
    if not sep or proto not in ("tcp", "udp", "tls", "quic"):
        raise ConfigError(f"endpoint {ep!r}: expected proto/host:port, e.g. tcp/127.0.0.1:7447")
    host, sep, port = addr.rpartition(":")
    if not sep or not host:
        raise ConfigError(f"endpoint {ep!r}: missing host:port")
    try:
        p = int(port)
    except ValueError:
        raise ConfigError(f"endpoint {ep!r}: port {port!r} is not an integer") from None
    if not 0 < p < 65536:
        raise ConfigError(f"endpoint {ep!r}: port {p} out of range 1..65535")
    return ep


def main(
    listen: Sequence[str] = DEFAULT_LISTEN,
    connect: Sequence[str] = (),
    stop: threading.Event | None = None,
    tls_dir: str | None = None,
    identity: str | None = None,
    access_control: str | None = None,
    status: str | None = None,
) -> int:
    """Run a Zenoh router until SIGINT/SIGTERM (or until ``stop`` is set).

    Parameters
    ----------
    listen : sequence of str
        Endpoints to listen on (default loopback only).
    connect : sequence of str
        Other routers to connect to (one router per site, docs/deploy.md).
    stop : threading.Event, optional
        Set it to stop the router (tests); signals set it too.
    tls_dir, identity : str, optional
        The run's certificates and the router's identity in them (default
        ``router``): TLS with mutual authentication on every link.
    access_control : str, optional
        The access-control JSON (``agentd certs`` writes it); needs ``tls_dir``.
    status : str, optional
        The status file for the supervisor (:mod:`mascore.status`): phases
        ``config``, ``listening``, ``done``, and ``FILE.beat``, advanced by the
        main thread's wait every 0.1 s.

    Returns
    -------
    int
        Exit code: 0 after a clean stop.
    """
    listen = [parse_endpoint(e) for e in listen]
    connect = [parse_endpoint(e) for e in connect]
    security = security_options(tls_dir, identity, ROUTER)
    if access_control is not None and security is None:
        raise ConfigError("--access-control: needs --tls-dir (the rules' subjects are "
                          "certificate common names)")
    acl = read_access_control(access_control) if access_control is not None else None
    node = open_status(status, "router")
    try:
        return _serve(listen, connect, stop, security, acl, access_control, node)
    finally:
        node.close()


def _serve(listen, connect, stop, security, acl, access_control, node: NodeStatus) -> int:
    """:func:`main` once its options are read: run the router, ``node`` its status file."""
    node.phase("config")
    say = NodeLog("router")       # its log lines (mascore.logfmt)
    # Signals set a StopRequest, never an Event (Event.set deadlocks in a handler
    # that interrupts Event.wait: see mascore.stop); ``stop`` is polled beside it.
    own = StopRequest(slice_s=0.1)
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, own.handler)

    # ConfigError: the address is taken or invalid, a TLS file unreadable
    router = open_router(listen, connect, security=security, access_control=acl)
    try:
        if security is None:
            mode = "insecure: plain TCP, no authentication, no access control"
        elif acl is None:
            mode = f"TLS, mutual authentication as {security.identity}, no access control"
        else:
            mode = (f"TLS, mutual authentication as {security.identity}, access control "
                    f"{access_control} ({len(acl['rules'])} rules, default deny)")
        node.phase("listening")
        say(f"zid {router.zid} listening on {', '.join(listen)}"
            + (f", connected to {', '.join(connect)}" if connect else "") + f"; {mode}")
        beat = node.beat
        while not (own.wait(0.1) or (stop is not None and stop.is_set())):
            beat()
    finally:
        router.close()
    say("stopped")
    node.phase("done")
    return 0


if __name__ == "__main__":  # pragma: no cover - ``agentd router`` is the entry point
    sys.exit(main())
