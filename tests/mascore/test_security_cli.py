"""The secure mode's command-line options: ``agentd certs``, ``--tls-dir``/``--identity`` of
every Zenoh command, the router's ``--access-control`` and ``netem admin``; bad input is one
line naming the option, exit 2."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from mascore.errors import ConfigError
from netem.cli import admin_request

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "deploy" / "scenarios" / "paper_a.toml"


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / args[0]), *args[1:]], capture_output=True, text=True,
                          timeout=60)


@pytest.fixture(scope="module")
def tls(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("certs") / "tls"
    r = _run("agentd", "certs", str(SCENARIO), "--run-id", "R1", "--tls-dir", str(d),
             "--router-host", "10.9.0.1", "--extra-identity", "rogue", "--probe", "probe")
    assert r.returncode == 0, r.stderr
    assert "BEGIN" not in r.stdout + r.stderr          # nothing secret on the terminal
    return d


def test_certs_writes_the_whole_run_set(tls):
    names = {p.name for p in tls.iterdir()}
    for ident in ("router", "agent0", "agent1", "agent4", "netem", "monitor", "viewer",
                  "operator", "rogue", "probe"):
        assert {f"{ident}.crt", f"{ident}.key"} <= names, ident
    assert {"ca.crt", "access_control.json", "run_id"} <= names
    assert all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in tls.iterdir())
    assert (tls / "run_id").read_text() == "R1\n"
    acl = json.loads((tls / "access_control.json").read_text())
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert subjects["probes"] == ["probe"] and "rogue" not in json.dumps(subjects)
    assert all(k.startswith("mas/R1/") for r in acl["rules"] for k in r["key_exprs"])


@pytest.mark.parametrize("args, option", [
    (["agentd", "certs", str(SCENARIO), "--run-id", "a/b", "--tls-dir", "/tmp/x"], "--run-id"),
    (["agentd", "certs", str(SCENARIO), "--run-id", "R", "--tls-dir", "/tmp/x", "--days", "0"],
     "--days"),
    (["agentd", "certs", str(SCENARIO), "--run-id", "R", "--tls-dir", "/tmp/x",
      "--extra-identity", "netem"], "--extra-identity"),
    (["agentd", "router", "--access-control", "/nonexistent.json"], "--access-control"),
    (["agentd", "router", "--tls-dir", "/nonexistent"], "--tls-dir"),
    (["agentd", "run", str(SCENARIO), "--agent", "0", "--run-id", "R", "--epoch-ns", "1",
      "--tls-dir", "/nonexistent"], "--tls-dir"),
    (["agentd", "run", str(SCENARIO), "--agent", "0", "--run-id", "R", "--epoch-ns", "1",
      "--identity", "agent0"], "--identity"),
    (["agentd", "monitor", str(SCENARIO), "--run-id", "R", "--epoch-ns", "1", "--summary",
      "/tmp/s.json", "--tls-dir", "/nonexistent"], "--tls-dir"),
    (["netem", "run", str(SCENARIO), "--run-id", "R", "--tls-dir", "/nonexistent"], "--tls-dir"),
    (["netem", "admin", "--run-id", "R", "--identity", "operator", "get"], "--identity"),
    (["netem", "admin", "--run-id", "R", "set_link", "obs/1/2"], "set_link"),
])
def test_bad_security_input_is_one_line_exit_2(args, option):
    r = _run(*args)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, (args, r.returncode, r.stderr)
    assert len(lines) == 1 and option in lines[0], (args, r.stderr)


def test_identity_files_are_checked(tls, tmp_path):
    r = _run("agentd", "run", str(SCENARIO), "--agent", "7", "--run-id", "R1", "--epoch-ns", "1",
             "--tls-dir", str(tls))
    assert r.returncode == 2 and "--identity agent7: " in r.stderr and "no such file" in r.stderr
    r = _run("agentd", "router", "--tls-dir", str(tls), "--listen", "tcp/127.0.0.1:1")
    assert r.returncode == 2 and "with TLS every endpoint must be tls/" in r.stderr
    loose = tmp_path / "loose"
    loose.mkdir()
    for f in ("ca.crt", "netem.crt", "netem.key"):
        (loose / f).write_bytes((tls / f).read_bytes())
    os.chmod(loose / "netem.key", 0o640)
    r = _run("netem", "run", str(SCENARIO), "--run-id", "R1", "--tls-dir", str(loose))
    assert r.returncode == 2 and "readable by others" in r.stderr, r.stderr


def test_admin_requests():
    assert admin_request("get") == {"op": "get"}
    assert admin_request("set_link", "obs/1/2", '{"loss": null}') == {
        "op": "set_link", "link": "obs/1/2", "table": {"loss": None}}
    assert admin_request("set_profile", "obs/1/2", '{"kind": "constant", "value": 1}') == {
        "op": "set_profile", "link": "obs/1/2", "profile": {"kind": "constant", "value": 1}}
    for bad in (("nope",), ("get", "obs/1/2"), ("set_link", "obs/1/2"), ("set_link", "x", "{")):
        with pytest.raises(ConfigError):
            admin_request(*bad)
