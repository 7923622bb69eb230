"""The secure mode's policy: a per-run certificate authority, one certificate per
process, and the router's access-control rules (which identity may do what).

Pure policy: nothing here imports ``zenoh``.  :func:`make_run_pki` writes the
files, :func:`load_identity` finds one process's, and
:func:`router_access_control` is the ``access_control`` object any session in
router mode inserts into its Zenoh config (``agentd router`` today); the Zenoh
configuration itself is built in :mod:`mascore.bus` from a :class:`Security`.

Identities are certificate common names::

    router          the Zenoh router (server side; its certificate names its hosts)
    agent<i>        agent i (agent0 is the leader)
    netem           the delay proxy
    monitor         the monitor
    viewer          the Rerun sink (subscribe rights only; it has no Zenoh session today)
    operator        a person changing links live (``netem admin``)

A run directory's ``tls/`` holds ``ca.crt`` and ``<identity>.crt`` /
``<identity>.key`` for each identity, every file mode 0600 in a 0700 directory.
The CA's private key is never written: nobody can issue a certificate for the
run after its launch, and a new run has a new CA (revocation = a new CA, see
docs/security.md).

ACL semantics (Zenoh 1.x, ``default_permission: deny``): a rule allows a
message type on the key expressions it lists, in one *flow* seen from the
router: ``ingress`` is what a session sends to the router, ``egress`` what the
router sends to it.  A message is allowed when a rule's key expression
*includes* the message's (a subscription to ``mas/<run>/**`` is not included
in ``mas/<run>/link/*/*/3``).  A certificate whose common name is in no subject
has no rights at all.

Length: over the project's ~400-line guide because certificate making, loading
and the access-control rules are one policy: who a process is and what it may do;
splitting it would put the identities in one file and their rights in another.
"""

from __future__ import annotations

import datetime as _dt
import ipaddress
import json
import os
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

from mascore import wire
from mascore.errors import ConfigError

__all__ = [
    "Security", "ROUTER", "NETEM", "MONITOR", "VIEWER", "OPERATOR", "PROBE", "agent_identity",
    "run_identities", "make_run_pki", "load_identity", "router_access_control",
    "write_private", "write_access_control", "read_access_control", "DEFAULT_ROUTER_HOSTS",
    "security_options", "default_connect", "DEFAULT_CONNECT", "DEFAULT_TLS_CONNECT",
]

ROUTER = "router"
NETEM = "netem"
MONITOR = "monitor"
VIEWER = "viewer"
OPERATOR = "operator"
#: The transport probe's identity (``agentd probe``): its own keys only, both ways.
PROBE = "prober"
CA_FILE = "ca.crt"
#: Names the router's certificate carries by default (loopback runs).
DEFAULT_ROUTER_HOSTS = ("127.0.0.1", "::1", "localhost")
#: Validity of a run's certificates (a run lasts minutes; a new run has a new CA).
DEFAULT_DAYS = 7


def agent_identity(agent: int) -> str:
    """The certificate common name of agent ``agent`` (``agent0`` is the leader)."""
    return f"agent{int(agent)}"


def run_identities(agent_ids: Iterable[int]) -> tuple[str, ...]:
    """Every identity of a run with these agents (router first, operator last)."""
    return (ROUTER, *(agent_identity(i) for i in sorted(set(agent_ids))), NETEM, MONITOR,
            VIEWER, PROBE, OPERATOR)


@dataclass(frozen=True)
class Security:
    """One process's TLS material: what :mod:`mascore.bus` puts in the Zenoh config.

    Attributes
    ----------
    ca : Path
        The run's CA certificate (PEM): the only authority trusted, both ways.
    cert : Path
        This process's certificate (PEM); its common name is its identity.
    key : Path
        Its private key (PEM, PKCS#8), mode 0600.
    identity : str
        The common name, for messages (never the key's content).
    """

    ca: Path
    cert: Path
    key: Path
    identity: str = ""


# --------------------------------------------------------------------------- files


def write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` created mode 0600 (never readable by others, not even
    for an instant), replacing an existing file."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.unlink()
    except FileNotFoundError:
        pass
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)
    os.replace(tmp, path)


def _check_private(path: Path, option: str) -> None:
    mode = stat.S_IMODE(path.stat().st_mode)
    if mode & 0o077:
        raise ConfigError(f"{option}: {path} is readable by others (mode {mode:o}); "
                          f"chmod 600 it")


def load_identity(tls_dir: str | os.PathLike, identity: str) -> Security:
    """The :class:`Security` of ``identity`` in ``tls_dir`` (as :func:`make_run_pki` wrote it).

    Raises
    ------
    ConfigError
        One line naming ``--tls-dir`` or ``--identity``: a missing file, or a
        private key readable by others.
    """
    d = Path(tls_dir)
    if not d.is_dir():
        raise ConfigError(f"--tls-dir: {d}: no such directory")
    if not identity or "/" in identity or identity.startswith("."):
        raise ConfigError(f"--identity: expected a name such as agent1 or operator, got {identity!r}")
    ca, cert, key = d / CA_FILE, d / f"{identity}.crt", d / f"{identity}.key"
    if not ca.is_file():
        raise ConfigError(f"--tls-dir: {ca}: no such file (the run's CA certificate)")
    for p in (cert, key):
        if not p.is_file():
            raise ConfigError(f"--identity {identity}: {p}: no such file in --tls-dir")
    _check_private(key, f"--identity {identity}")
    return Security(ca=ca.resolve(), cert=cert.resolve(), key=key.resolve(), identity=identity)


# --------------------------------------------------------------------------- certificates


def _name(cn: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "mas-delay"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _san(hosts: Sequence[str]):
    from cryptography import x509

    names = []
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    return x509.SubjectAlternativeName(names)


def _pem_cert(cert) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)


def _pem_key(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def make_run_pki(tls_dir: str | os.PathLike, identities: Iterable[str], *,
                 router_hosts: Sequence[str] = DEFAULT_ROUTER_HOSTS, run_id: str = "",
                 days: int = DEFAULT_DAYS) -> dict[str, Security]:
    """Create a run's CA and one certificate per identity in ``tls_dir``.

    ECDSA P-256 keys.  The CA certificate is ``ca.crt``; its private key stays
    in memory and is gone when this returns.  Each identity's certificate has
    its name as common name and may authenticate a client (extended key usage
    ``clientAuth``); :data:`ROUTER`'s also names ``router_hosts`` (IP addresses
    or DNS names, what clients verify on connect) and may serve (``serverAuth``).

    Parameters
    ----------
    tls_dir : path
        Created (mode 0700) if missing; existing files of the same names are replaced.
    identities : iterable of str
        Common names (:func:`run_identities`).
    router_hosts : sequence of str
        The addresses clients reach the router at.
    run_id : str
        Recorded in the CA's name (``mas-delay run <id> CA``).
    days : int
        Validity.

    Returns
    -------
    dict
        Identity -> its :class:`Security`.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    d = Path(tls_dir)
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    now = _dt.datetime.now(_dt.timezone.utc) - _dt.timedelta(minutes=5)
    until = now + _dt.timedelta(days=days)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = _name(f"mas-delay run {run_id} CA".replace("  ", " "))
    ca_ski = x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key())
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(now).not_valid_after(until)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                       key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, key_cert_sign=True, crl_sign=True,
                                       encipher_only=False, decipher_only=False), critical=True)
          .add_extension(ca_ski, critical=False)
          .sign(ca_key, hashes.SHA256()))
    write_private(d / CA_FILE, _pem_cert(ca))
    out: dict[str, Security] = {}
    for name in identities:
        key = ec.generate_private_key(ec.SECP256R1())
        usages = [ExtendedKeyUsageOID.CLIENT_AUTH]
        b = (x509.CertificateBuilder().subject_name(_name(name)).issuer_name(ca_name)
             .public_key(key.public_key()).serial_number(x509.random_serial_number())
             .not_valid_before(now).not_valid_after(until)
             .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
             .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                          key_encipherment=False, data_encipherment=False,
                                          key_agreement=False, key_cert_sign=False,
                                          crl_sign=False, encipher_only=False,
                                          decipher_only=False), critical=True)
             .add_extension(x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski),
                            critical=False))
        if name == ROUTER:
            usages.insert(0, ExtendedKeyUsageOID.SERVER_AUTH)
            b = b.add_extension(_san(router_hosts), critical=False)
        else:
            # webpki wants a SAN on every end-entity certificate it parses
            b = b.add_extension(x509.SubjectAlternativeName([x509.DNSName(name)]), critical=False)
        b = b.add_extension(x509.ExtendedKeyUsage(usages), critical=False)
        cert = b.sign(ca_key, hashes.SHA256())
        write_private(d / f"{name}.crt", _pem_cert(cert))
        write_private(d / f"{name}.key", _pem_key(key))
        out[name] = Security(ca=(d / CA_FILE).resolve(), cert=(d / f"{name}.crt").resolve(),
                             key=(d / f"{name}.key").resolve(), identity=name)
    return out


# --------------------------------------------------------------------------- access control


#: Every message type Zenoh's access control knows (``access_control.rules[].messages``).
_ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                 "liveliness_token", "liveliness_query", "declare_liveliness_subscriber")


def _rule(rid: str, flow: str, messages: Sequence[str], keys: Sequence[str]) -> dict:
    return {"id": rid, "permission": "allow", "flows": [flow], "messages": list(messages),
            "key_exprs": list(keys)}


def router_access_control(run_id: str, agent_ids: Iterable[int], *,
                          netem: Sequence[str] = (NETEM,),
                          observers: Sequence[str] = (MONITOR, VIEWER),
                          operators: Sequence[str] = (OPERATOR,),
                          probes: Sequence[str] = (),
                          transport_probes: Sequence[str] = (PROBE,),
                          routers: Sequence[str] = (ROUTER,)) -> dict:
    """The router's ``access_control`` object for a run: deny by default, and per identity
    exactly what its process does.

    ``ingress`` rules are what an identity may send, ``egress`` what the router
    forwards to it.  Agent ``i`` (``agent<i>``): put ``raw/*/i`` and ``tel/i``,
    declare the liveliness token ``alive/i``, subscribe to (and receive) its own
    ``link/*/*/i`` and ``link/in/i``; it learns of the subscriptions to ``raw/**``
    and ``tel/**`` (egress ``declare_subscriber``: without it, a publisher
    declared before its subscribers never sends).  netem: subscribe to ``raw/**`` (receive it),
    put ``link/**`` and its stats, declare the ``admin`` queryable, receive its
    queries and reply.  Observers (monitor, viewer): subscribe to and receive
    ``tel``, ``stats`` and the ``alive`` tokens.  Operators: query ``admin`` and
    receive the replies.  Probes (none by default; benches' independent
    subscribers): subscribe to and receive every ``link`` key, nothing else.
    Transport probes (``prober``, ``agentd probe``): put, subscribe to and receive
    ``probe/*``, nothing else.
    Routers (one per site, connected to each other): everything of the run, both
    ways; each router enforces the rules on its own clients, and a router's
    link carries the traffic of all of them.  Nobody else may do anything.

    Parameters
    ----------
    run_id : str
        The run (every key expression is under ``mas/<run>/``).
    agent_ids : iterable of int
        Every agent of the scenario, the leader (0) included.
    netem, observers, operators, probes, transport_probes, routers : sequence of str
        The common names of each role (several netem shards may share ``netem``).

    Returns
    -------
    dict
        JSON-able; insert it as the ``access_control`` of a router's config
        (:func:`mascore.bus.zenoh_config`).
    """
    run = run_id
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []

    def grant(names: Sequence[str], sid: str, role_rules: list[dict]) -> None:
        if not names:
            return
        rules.extend(role_rules)
        subjects.append({"id": sid, "cert_common_names": list(names)})
        policies.append({"id": f"{sid}-policy", "rules": [r["id"] for r in role_rules],
                         "subjects": [sid]})

    # A client's publisher sends only while it knows of a matching subscriber: it
    # must receive the declarations of the subscribers of its keys (netem's
    # ``raw/obs/*``, the monitor's ``tel/*``), which ``raw/*/i`` does not include.
    # Declarations carry no data.
    pub_interest = [wire.tree_expr(run, "raw"), wire.tree_expr(run, "tel")]
    for i in sorted(set(int(a) for a in agent_ids)):
        name = agent_identity(i)
        own_out = [wire.raw_key(run, "*", i), wire.tel_key(run, i)]
        own_in = [wire.link_key(run, "*", "*", i), wire.in_key(run, i)]
        grant([name], name, [
            _rule(f"{name}-put", "ingress", ["put"], own_out),
            _rule(f"{name}-token", "ingress", ["liveliness_token"], [wire.alive_key(run, i)]),
            _rule(f"{name}-sub", "ingress", ["declare_subscriber"], own_in),
            _rule(f"{name}-recv", "egress", ["put"], own_in),
            _rule(f"{name}-matching", "egress", ["declare_subscriber"], pub_interest),
        ])
    raw = wire.raw_expr(run, "*")
    links, stats, admin = wire.link_expr(run), wire.stats_expr(run), wire.admin_key(run)
    grant(list(netem), "netem", [
        _rule("netem-sub", "ingress", ["declare_subscriber"], [raw]),
        _rule("netem-recv", "egress", ["put"], [raw]),
        _rule("netem-put", "ingress", ["put"], [links, stats]),
        _rule("netem-matching", "egress", ["declare_subscriber"], [links, stats]),
        _rule("netem-admin", "ingress", ["declare_queryable", "reply"], [admin]),
        _rule("netem-admin-query", "egress", ["query"], [admin]),
    ])
    watched = [wire.tel_expr(run), stats]
    alive = wire.alive_expr(run)
    grant(list(observers), "observers", [
        _rule("observers-sub", "ingress", ["declare_subscriber"], watched),
        _rule("observers-recv", "egress", ["put"], watched),
        _rule("observers-alive", "ingress",
              ["declare_liveliness_subscriber", "liveliness_query"], [alive]),
        _rule("observers-alive-recv", "egress", ["liveliness_token"], [alive]),
    ])
    grant(list(operators), "operators", [
        _rule("operators-query", "ingress", ["query"], [admin]),
        _rule("operators-reply", "egress", ["reply"], [admin]),
    ])
    grant(list(probes), "probes", [
        _rule("probes-sub", "ingress", ["declare_subscriber"], [links]),
        _rule("probes-recv", "egress", ["put"], [links]),
    ])
    pk = wire.probe_expr(run)
    grant(list(transport_probes), "transport-probe", [
        _rule("transport-probe-put", "ingress", ["put", "declare_subscriber"], [pk]),
        _rule("transport-probe-recv", "egress", ["put", "declare_subscriber"], [pk]),
    ])
    grant(list(routers), "routers", [
        _rule("routers-in", "ingress", list(_ALL_MESSAGES), [wire.run_expr(run)]),
        _rule("routers-out", "egress", list(_ALL_MESSAGES), [wire.run_expr(run)]),
    ])
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def write_access_control(path: str | os.PathLike, acl: dict) -> Path:
    """Write an access-control object as JSON (mode 0600); returns the path."""
    p = Path(path)
    write_private(p, (json.dumps(acl, indent=1) + "\n").encode())
    return p


def read_access_control(path: str | os.PathLike) -> dict:
    """Read and check an access-control JSON file (``--access-control``).

    Raises
    ------
    ConfigError
        One line naming ``--access-control``.
    """
    from mascore.files import read_document

    try:
        acl = read_document(path, "json", "access control")
    except ConfigError as e:
        raise ConfigError(f"--access-control: {e}") from None
    if not isinstance(acl, dict) or not isinstance(acl.get("rules"), list) \
            or not isinstance(acl.get("policies"), list):
        raise ConfigError(f"--access-control: {path}: expected an object with rules, "
                          f"subjects and policies (mascore.security.router_access_control)")
    if acl.get("default_permission", "deny") != "deny":
        raise ConfigError(f"--access-control: {path}: default_permission must be deny")
    return acl


# --------------------------------------------------------------------------- command lines

#: The router endpoint of a loopback run, plain and secure.
DEFAULT_CONNECT = ("tcp/127.0.0.1:7447",)
DEFAULT_TLS_CONNECT = ("tls/127.0.0.1:7447",)


def security_options(tls_dir: str | os.PathLike | None, identity: str | None,
                     default_identity: str) -> Security | None:
    """The :class:`Security` of a command line's ``--tls-dir`` / ``--identity`` (None: insecure).

    Raises
    ------
    ConfigError
        ``--identity`` without ``--tls-dir``, or what :func:`load_identity` refuses.
    """
    if tls_dir is None:
        if identity is not None:
            raise ConfigError("--identity: needs --tls-dir (the run's certificates)")
        return None
    return load_identity(tls_dir, identity or default_identity)


def default_connect(connect: Sequence[str] | None, secure: bool) -> tuple[str, ...]:
    """``connect`` if given, else the loopback router (``tls/`` when ``secure``)."""
    if connect:
        return tuple(connect)
    return DEFAULT_TLS_CONNECT if secure else DEFAULT_CONNECT
