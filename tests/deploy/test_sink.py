"""``agentd router`` and ``agentd viewer`` on their own: real processes on loopback."""

from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest

from deploy_testlib import BIN, REPO, SCENARIO, grep, mentioning, ports, wait_for

pytestmark = [pytest.mark.multiprocess]


def _stop(p: subprocess.Popen, sig=signal.SIGTERM, timeout=20.0) -> int:
    p.send_signal(sig)
    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
        raise


def _listening(port: int) -> list[str]:
    r = subprocess.run(["ss", "-Hltn", f"sport = :{port}"], capture_output=True, text=True)
    return [ln.split()[3] for ln in r.stdout.splitlines() if ln.strip()]


def test_blueprint_covers_every_scenario():
    import rerun.blueprint as rrb

    from agentd.viewer import blueprint, link_entity
    from design.scenario import load_scenario

    for path in sorted((REPO / "deploy" / "scenarios").glob("*.toml")):
        s = load_scenario(path)
        bp = blueprint(s)
        assert isinstance(bp, rrb.Blueprint), path
    assert link_entity("obs", 2, 4) == "netem/link/obs_2_4"


def test_viewer_config_refuses_bad_input():
    from agentd.viewer import ViewerConfig
    from mascore.errors import ConfigError

    for kw, field in [({"mode": "holo"}, "--mode"), ({"recording_id": ""}, "--recording-id"),
                      ({"grpc_port": 0}, "--grpc-port"), ({"host": "localhost"}, "--host")]:
        args = {"mode": "none", "recording_id": "r", "save": "x.rrd", **kw}
        with pytest.raises(ConfigError, match=field):
            ViewerConfig(**args)


def test_router_relays_and_listens_on_loopback_only(tmp_path):
    rp, _, _ = ports(12)
    log = tmp_path / "router.log"
    with open(log, "w") as fh:
        p = subprocess.Popen([str(BIN / "agentd"), "router", "--listen", f"tcp/127.0.0.1:{rp}"],
                             stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_for(lambda: grep(log, r"^router: .*listening"), 30, "the router")
        assert _listening(rp) == [f"127.0.0.1:{rp}"]
        from mascore.bus import ZenohBus

        got = []
        ep = [f"tcp/127.0.0.1:{rp}"]
        with ZenohBus(connect=ep) as a, ZenohBus(connect=ep) as b:
            b.subscribe("mas/t/**", lambda k, v: got.append((k, v)))
            time.sleep(0.5)
            a.publish("mas/t/raw/obs/1", b"x")
            wait_for(lambda: got, 10, "a message through the router")
        assert got == [("mas/t/raw/obs/1", b"x")]
    finally:
        assert _stop(p) == 0
    assert grep(log, r"^router: stopped")


def test_router_bad_endpoint_is_one_line_exit_2():
    r = subprocess.run([str(BIN / "agentd"), "router", "--listen", "tcp/127.0.0.1:99999"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "99999" in lines[0], r.stderr


def test_viewer_records_what_other_processes_send(tmp_path):
    """The sink's gRPC server takes other processes' logs and records them all."""
    _, gp, wp = ports(13)
    rec = tmp_path / "recording.rrd"
    log = tmp_path / "viewer.log"
    with open(log, "w") as fh:
        p = subprocess.Popen(
            [str(BIN / "agentd"), "viewer", str(SCENARIO), "--mode", "none", "--recording-id",
             "rid-test", "--save", str(rec), "--grpc-port", str(gp), "--web-port", str(wp)],
            stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_for(lambda: p.poll() is not None or grep(log, r"^viewer: ready"), 60, "the sink")
        assert p.poll() is None, log.read_text()
        assert _listening(gp) == [f"127.0.0.1:{gp}"]
        assert not _listening(wp), "web viewer served in mode none"
        client = (
            "from mascore import rerun_api\n"
            "rec = rerun_api.recording('rid-test', "
            f"url='rerun+http://127.0.0.1:{gp}/proxy')\n"
            "for k in range(50):\n"
            "    rerun_api.log_scalars(rec, 0.1 * k, {'agent/3/output/0': float(k)})\n"
            "rec.flush()\n"
        )
        subprocess.run([str(BIN / "python"), "-c", client], check=True, timeout=60)
        time.sleep(1.0)
    finally:
        assert _stop(p) == 0
    assert grep(log, r"^viewer: stopped")
    assert not mentioning(str(rec)), "a rerun server outlived the sink"
    r = subprocess.run([str(BIN / "rerun"), "rrd", "stats", str(rec)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "/agent/3/output/0" in r.stdout, r.stdout[-2000:]


def test_viewer_port_in_use_is_refused(tmp_path):
    import socket

    _, gp, _ = ports(14)
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", gp))
        s.listen()
        r = subprocess.run(
            [str(BIN / "agentd"), "viewer", str(SCENARIO), "--recording-id", "r", "--save",
             str(tmp_path / "r.rrd"), "--grpc-port", str(gp)],
            capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "--grpc-port" in r.stderr.strip().splitlines()[-1]
