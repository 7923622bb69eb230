"""The secure mode against Zenoh's real behaviour: a per-run CA, mutual TLS, the router's ACL.

The certificate and rule tests are pure.  The session tests open a real Zenoh
router (router mode, TLS, the generated access control) in this process on a
free loopback port and real client sessions with the generated certificates:
no mocks.  Every denial is checked beside a positive control (the same
operation by the identity that has the right), so that a test whose session
simply failed to deliver anything cannot pass.
"""

from __future__ import annotations

import json
import os
import re
import socket
import stat
import threading
import time

import pytest

from mascore import security as sec
from mascore import wire
from mascore.bus import ZenohBus, open_bus, open_router, zenoh_config
from mascore.errors import ConfigError

RUN = "Tsec"
AGENTS = (0, 1, 2, 3, 4)     # paper_a: the leader and four followers


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    d = tmp_path_factory.mktemp("tls")
    ids = sec.run_identities(AGENTS) + ("rogue",)
    return d, sec.make_run_pki(d, ids, run_id=RUN)


# --------------------------------------------------------------------------- files


def test_files_are_private_and_the_ca_key_is_not_kept(pki):
    d, ids = pki
    assert stat.S_IMODE(d.stat().st_mode) == 0o700
    names = sorted(p.name for p in d.iterdir())
    assert "ca.crt" in names
    for ident in ids:
        assert f"{ident}.crt" in names and f"{ident}.key" in names
    for p in d.iterdir():
        assert stat.S_IMODE(p.stat().st_mode) == 0o600, p
    # only the identities' keys: no CA key anywhere
    assert sorted(n for n in names if n.endswith(".key")) == sorted(f"{i}.key" for i in ids)


def test_certificates_chain_to_the_run_ca_and_name_their_identity(pki):
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    d, ids = pki
    ca = x509.load_pem_x509_certificate((d / "ca.crt").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for ident, s in ids.items():
        cert = x509.load_pem_x509_certificate(s.cert.read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == ident
        ca.public_key().verify(cert.signature, cert.tbs_certificate_bytes,
                               ec.ECDSA(cert.signature_hash_algorithm))
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert ExtendedKeyUsageOID.CLIENT_AUTH in eku
        assert (ExtendedKeyUsageOID.SERVER_AUTH in eku) == (ident == sec.ROUTER), ident
    router = x509.load_pem_x509_certificate(ids[sec.ROUTER].cert.read_bytes())
    san = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "localhost" in san.get_values_for_type(x509.DNSName)
    assert {str(a) for a in san.get_values_for_type(x509.IPAddress)} == {"127.0.0.1", "::1"}


def test_a_new_run_has_a_new_ca(tmp_path):
    a = sec.make_run_pki(tmp_path / "a", ["agent1"])
    b = sec.make_run_pki(tmp_path / "b", ["agent1"])
    assert a["agent1"].cert.read_bytes() != b["agent1"].cert.read_bytes()
    assert (tmp_path / "a" / "ca.crt").read_bytes() != (tmp_path / "b" / "ca.crt").read_bytes()


def test_load_identity_refuses_missing_and_readable_files(pki, tmp_path):
    d, _ = pki
    s = sec.load_identity(d, "agent3")
    assert s.identity == "agent3" and s.key.name == "agent3.key"
    with pytest.raises(ConfigError, match=r"^--identity agent9: .*agent9.crt: no such file"):
        sec.load_identity(d, "agent9")
    with pytest.raises(ConfigError, match=r"^--tls-dir: .*: no such directory"):
        sec.load_identity(tmp_path / "none", "agent1")
    with pytest.raises(ConfigError, match=r"^--identity: expected a name"):
        sec.load_identity(d, "../etc")
    c = tmp_path / "copy"
    sec.make_run_pki(c, ["agent1"])
    os.chmod(c / "agent1.key", 0o644)
    with pytest.raises(ConfigError, match=r"^--identity agent1: .*readable by others .*chmod 600"):
        sec.load_identity(c, "agent1")
    with pytest.raises(ConfigError, match=r"^--identity: needs --tls-dir"):
        sec.security_options(None, "agent1", "x")
    assert sec.security_options(None, None, "x") is None


def test_write_private_never_exposes_the_file(tmp_path):
    p = tmp_path / "k"
    p.write_bytes(b"old")
    os.chmod(p, 0o644)
    sec.write_private(p, b"new")
    assert p.read_bytes() == b"new" and stat.S_IMODE(p.stat().st_mode) == 0o600


def test_tls_needs_tls_endpoints(pki):
    _, ids = pki
    with pytest.raises(ConfigError, match=r"^--connect tcp/127.0.0.1:1: with TLS every endpoint"):
        zenoh_config("client", ["tcp/127.0.0.1:1"], security=ids["agent1"])
    with pytest.raises(ConfigError, match=r"^--listen tcp/127.0.0.1:1: with TLS"):
        open_router(["tcp/127.0.0.1:1"], security=ids["router"])
    with pytest.raises(ConfigError, match=r"^--access-control: needs TLS"):
        zenoh_config("router", [], ["tls/127.0.0.1:1"], access_control={"rules": []})


# --------------------------------------------------------------------------- rules


def _rules_of(acl: dict, subject: str) -> list[dict]:
    (pol,) = [p for p in acl["policies"] if p["subjects"] == [subject]]
    by_id = {r["id"]: r for r in acl["rules"]}
    return [by_id[r] for r in pol["rules"]]


def test_the_rules_of_paper_a():
    acl = sec.router_access_control(RUN, AGENTS)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert all(r["permission"] == "allow" for r in acl["rules"])
    assert len({r["id"] for r in acl["rules"]}) == len(acl["rules"])
    cns = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert cns == {**{f"agent{i}": [f"agent{i}"] for i in AGENTS}, "netem": ["netem"],
                   "observers": ["monitor", "viewer"], "operators": ["operator"],
                   "transport-probe": ["prober"], "routers": ["router"]}
    # the transport probe: its own keys, nothing of the run's traffic
    probe = {(r["flows"][0], m, k) for r in _rules_of(acl, "transport-probe")
             for m in r["messages"] for k in r["key_exprs"]}
    assert {k for _, _, k in probe} == {f"mas/{RUN}/probe/*"}
    got = {(r["flows"][0], m, k) for r in _rules_of(acl, "agent3")
           for m in r["messages"] for k in r["key_exprs"]}
    m = f"mas/{RUN}"
    assert got == {
        ("ingress", "put", f"{m}/raw/*/3"), ("ingress", "put", f"{m}/tel/3"),
        ("ingress", "liveliness_token", f"{m}/alive/3"),
        ("ingress", "declare_subscriber", f"{m}/link/*/*/3"),
        ("ingress", "declare_subscriber", f"{m}/link/in/3"),
        ("egress", "put", f"{m}/link/*/*/3"), ("egress", "put", f"{m}/link/in/3"),
        ("egress", "declare_subscriber", f"{m}/raw/**"),
        ("egress", "declare_subscriber", f"{m}/tel/**"),
    }
    # nobody but the operator may query admin, nobody but netem may put on link keys
    # (routers aside: a router's link carries its site's clients, each checked there)
    for r in acl["rules"]:
        if r["id"].startswith("routers-"):
            assert r["key_exprs"] == [f"{m}/**"], r
            continue
        if "query" in r["messages"] and r["flows"] == ["ingress"]:
            assert r["id"].startswith("operators"), r
        if "put" in r["messages"] and r["flows"] == ["ingress"]:
            assert not any("/link/" in k for k in r["key_exprs"]) or r["id"] == "netem-put", r


def test_access_control_file_round_trip_and_refusals(tmp_path):
    acl = sec.router_access_control(RUN, AGENTS)
    p = sec.write_access_control(tmp_path / "acl.json", acl)
    assert stat.S_IMODE(p.stat().st_mode) == 0o600
    assert sec.read_access_control(p) == acl
    (tmp_path / "allow.json").write_text(json.dumps({**acl, "default_permission": "allow"}))
    with pytest.raises(ConfigError, match=r"^--access-control: .*default_permission must be deny"):
        sec.read_access_control(tmp_path / "allow.json")
    (tmp_path / "bad.json").write_text("[]")
    with pytest.raises(ConfigError, match=r"^--access-control: .*expected an object"):
        sec.read_access_control(tmp_path / "bad.json")


# --------------------------------------------------------------------------- real sessions


class SecureRun:
    """A router with the run's ACL and sessions for identities, all on one loopback port."""

    def __init__(self, ids: dict) -> None:
        self.ids = ids
        self.ep = f"tls/127.0.0.1:{_free_port()}"
        self.router = open_router([self.ep], security=ids[sec.ROUTER],
                                  access_control=sec.router_access_control(RUN, AGENTS))
        self.buses: list[ZenohBus] = []

    def bus(self, identity: str) -> ZenohBus:
        b = open_bus([self.ep], security=self.ids[identity])
        self.buses.append(b)
        return b

    def close(self) -> None:
        for b in self.buses:
            b.close()
        self.router.close()


@pytest.fixture
def run(pki):
    r = SecureRun(pki[1])
    yield r
    r.close()


class Inbox:
    """What a subscriber received: ``(key, payload)`` in order of arrival (payloads too:
    a forged message on a real message's key must be told apart from the real one)."""

    def __init__(self) -> None:
        self.got: list[tuple[str, bytes]] = []
        self.lock = threading.Lock()

    def __call__(self, key: str, payload: bytes) -> None:
        with self.lock:
            self.got.append((key, bytes(payload)))

    def wait(self, n: int, timeout: float = 3.0) -> list[tuple[str, bytes]]:
        end = time.monotonic() + timeout
        while time.monotonic() < end and len(self.got) < n:
            time.sleep(0.02)
        time.sleep(0.3)         # and nothing more arrives
        with self.lock:
            return list(self.got)

    def until(self, item: tuple[str, bytes], send, timeout: float = 10.0) -> bool:
        """Call ``send()`` every 0.1 s until ``item`` arrives (the first messages of a new
        publisher may be lost while its route is set up); False after ``timeout`` (a
        guard against a hang only)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            send()
            time.sleep(0.1)
            with self.lock:
                if item in self.got:
                    return True
        return False


def _raw_zenoh_client(ep: str, tls: dict):
    """A client session configured by hand (what a process without our bus would do)."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([ep]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if tls:
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    return zenoh.open(conf)


@pytest.mark.multiprocess
def test_no_certificate_no_session(run, pki, tmp_path):
    """Only a client that shows a certificate of the run gets a session.  Positive
    controls first: our bus with agent 1's certificate, and the hand-built client
    with it, each connect and deliver a message; the same hand-built client without
    the certificate is refused at the connect.  Checked by breaking zenoh_config so
    that the router does not ask for client certificates (enable_mtls false on
    routers): it fails."""
    import zenoh

    d, ids = pki
    netem = run.bus("netem")
    seen = Inbox()
    netem.subscribe(wire.raw_expr(RUN, "obs"), seen)
    key = wire.raw_key(RUN, "obs", 1)
    # positive control: a certificate of the run connects, and its messages arrive
    ours = run.bus("agent1")
    assert seen.until((key, b"bus"), lambda: ours.publish(key, b"bus")), seen.got
    # positive control of the hand-built client: the run's CA, mTLS, agent 1's certificate
    ca = {"root_ca_certificate": str(d / "ca.crt")}
    cert = {"enable_mtls": True, "connect_certificate": str(ids["agent1"].cert),
            "connect_private_key": str(ids["agent1"].key)}
    raw = _raw_zenoh_client(run.ep, {**ca, **cert})
    try:
        assert seen.until((key, b"raw"), lambda: raw.put(key, b"raw")), seen.got
    finally:
        raw.close()
    # the same client showing no client certificate (mTLS asked for, or not): no session
    refused = rf"^Unable to connect to any of \[Single\({re.escape(run.ep)}\)\]"
    for tls in (ca, {**ca, "enable_mtls": True}):
        with pytest.raises(zenoh.ZError, match=refused):
            _raw_zenoh_client(run.ep, tls).close()
    port = run.ep.rsplit(":", 1)[1]
    # plain TCP to the TLS port
    with pytest.raises(ConfigError, match="cannot open a Zenoh client session"):
        open_bus([f"tcp/127.0.0.1:{port}"])
    # a certificate of another CA (another run's)
    other = sec.make_run_pki(tmp_path / "other", ["agent1"])
    with pytest.raises(ConfigError, match="cannot open a Zenoh client session"):
        open_bus([run.ep], security=other["agent1"])
    # the right client certificate but a CA that does not know the router: refused too
    mixed = sec.Security(ca=other["agent1"].ca, cert=ids["agent1"].cert, key=ids["agent1"].key)
    with pytest.raises(ConfigError, match="cannot open a Zenoh client session"):
        open_bus([run.ep], security=mixed)


@pytest.mark.multiprocess
def test_a_follower_cannot_publish_as_the_leader(run):
    """Checked by breaking router_access_control to let an agent put on every sender's
    raw key (raw/*/* for raw/*/i): it fails."""
    netem = run.bus("netem")
    seen = Inbox()
    netem.subscribe(wire.raw_expr(RUN, "obs"), seen)
    leader, f3 = run.bus("agent0"), run.bus("agent3")
    # publishers declared after the subscriber and before it: both must work for the owner
    time.sleep(0.5)
    for k in range(20):
        f3.publish(wire.raw_key(RUN, "obs", 0), wire.pack(RUN, "obs", 0, k, 0, [0.0, 0.0]))
        leader.publish(wire.raw_key(RUN, "obs", 0), wire.pack(RUN, "obs", 0, k, 0, [1.0, 1.0]))
        f3.publish(wire.raw_key(RUN, "obs", 3), wire.pack(RUN, "obs", 3, k, 0, [1.0, 1.0]))
        time.sleep(0.01)
    got = seen.wait(40)
    # the leader's 20 and follower 3's own 20 arrive (the first few of each new publisher
    # may be lost while its route is set up); not one of the 20 forged ones: told apart
    # by payload, since a forgery shares the leader's key
    forged = {wire.pack(RUN, "obs", 0, k, 0, [0.0, 0.0]) for k in range(20)}
    real = {wire.raw_key(RUN, "obs", i): {wire.pack(RUN, "obs", i, k, 0, [1.0, 1.0])
                                          for k in range(20)} for i in (0, 3)}
    assert not forged & {p for _, p in got}, got
    assert {k for k, _ in got} == set(real), got
    for key, want in real.items():
        mine = [p for k, p in got if k == key]
        assert set(mine) <= want and len(mine) == len(set(mine)) >= 15, (key, got)


@pytest.mark.multiprocess
def test_only_netem_feeds_an_agents_links(run):
    """Checked by breaking router_access_control to let an agent put on every link key:
    it fails."""
    f3 = run.bus("agent3")
    got = Inbox()
    f3.subscribe(wire.link_key(RUN, "obs", 2, 3), got)
    f3.subscribe(wire.in_key(RUN, 3), got)
    netem, f1, rogue = run.bus("netem"), run.bus("agent1"), run.bus("rogue")
    time.sleep(0.5)
    for b in (f1, rogue):
        b.publish(wire.link_key(RUN, "obs", 2, 3), b"forged")
        b.publish(wire.in_key(RUN, 3), b"forged")
    netem.publish(wire.link_key(RUN, "obs", 2, 3), b"ok")
    netem.publish(wire.in_key(RUN, 3), b"ok")
    # netem's two, by payload too: a forgery on the same key would not pass for them
    assert sorted(got.wait(2)) == sorted([(wire.link_key(RUN, "obs", 2, 3), b"ok"),
                                          (wire.in_key(RUN, 3), b"ok")])
    # another agent may not even subscribe to agent 3's links
    spy = Inbox()
    f1.subscribe(wire.link_key(RUN, "obs", 2, 3), spy)
    f1.subscribe(wire.link_expr(RUN), spy)
    time.sleep(0.5)
    netem.publish(wire.link_key(RUN, "obs", 2, 3), b"ok")
    assert spy.wait(1, timeout=1.0) == []
    assert got.wait(3)[2:] == [(wire.link_key(RUN, "obs", 2, 3), b"ok")]


@pytest.mark.multiprocess
def test_admin_only_for_the_operator(run):
    netem = run.bus("netem")
    netem.declare_queryable(wire.admin_key(RUN), lambda p: b'{"ok": true}')
    time.sleep(0.4)
    for ident in ("agent1", "monitor", "rogue"):
        assert run.bus(ident).query(wire.admin_key(RUN), b"{}", timeout=1.5) == [], ident
    assert run.bus(sec.OPERATOR).query(wire.admin_key(RUN), b"{}", timeout=3) == [b'{"ok": true}']
    # nobody else may serve admin (a rogue queryable would answer the operator)
    run.bus("agent1").declare_queryable(wire.admin_key(RUN), lambda p: b'{"ok": "forged"}')
    time.sleep(0.4)
    assert run.bus(sec.OPERATOR).query(wire.admin_key(RUN), b"{}", timeout=3) == [b'{"ok": true}']


@pytest.mark.multiprocess
def test_the_monitor_sees_telemetry_and_tokens_but_no_one_else_does(run):
    mon, spy = run.bus("monitor"), run.bus("agent2")
    tel, alive, spied = Inbox(), [], Inbox()
    mon.subscribe(wire.tel_expr(RUN), tel)
    mon.subscribe_liveliness(wire.alive_expr(RUN), lambda k, a: alive.append((k, a)))
    spy.subscribe(wire.tel_expr(RUN), spied)
    a1 = run.bus("agent1")
    a1.declare_token(wire.alive_key(RUN, 1))
    a1.declare_token(wire.alive_key(RUN, 4))       # not its own: denied
    time.sleep(0.5)
    a1.publish(wire.tel_key(RUN, 1), b"t")
    a1.publish(wire.tel_key(RUN, 4), b"t")         # not its own: denied
    assert tel.wait(1) == [(wire.tel_key(RUN, 1), b"t")]
    assert alive == [(wire.alive_key(RUN, 1), True)]
    assert spied.wait(1, timeout=0.5) == []


@pytest.mark.multiprocess
def test_two_sites_two_routers_each_enforcing_its_clients(pki):
    """Site B's router connects to site A's with the router certificate; agents of
    site B reach netem on site A, and a forgery on site B dies at site B's router.
    Checked by breaking router_access_control to let an agent put on every sender's raw
    key (raw/*/* for raw/*/i): it fails."""
    _, ids = pki
    acl = sec.router_access_control(RUN, AGENTS)
    ep_a, ep_b = (f"tls/127.0.0.1:{_free_port()}" for _ in range(2))
    ra = open_router([ep_a], security=ids[sec.ROUTER], access_control=acl)
    rb = open_router([ep_b], [ep_a], security=ids[sec.ROUTER], access_control=acl)
    buses = []
    try:
        netem = open_bus([ep_a], security=ids["netem"])
        buses.append(netem)
        seen = Inbox()
        netem.subscribe(wire.raw_expr(RUN, "obs"), seen)
        leader, f3 = (open_bus([ep_b], security=ids[i]) for i in ("agent0", "agent3"))
        buses += [leader, f3]
        time.sleep(1.0)
        for k in range(10):
            leader.publish(wire.raw_key(RUN, "obs", 0), b"real %d" % k)
            f3.publish(wire.raw_key(RUN, "obs", 0), b"forged %d" % k)
            time.sleep(0.01)
        got = seen.wait(10)
        # the leader's (a few may be lost while the routes are set up), each once, and not
        # one forgery: told apart by payload, since a forgery shares the leader's key
        real = {b"real %d" % k for k in range(10)}
        assert {k for k, _ in got} == {wire.raw_key(RUN, "obs", 0)}, got
        assert not [p for _, p in got if p.startswith(b"forged")], got
        pay = [p for _, p in got]
        assert set(pay) <= real and len(pay) == len(set(pay)) >= 5, got
    finally:
        for b in buses:
            b.close()
        rb.close()
        ra.close()
