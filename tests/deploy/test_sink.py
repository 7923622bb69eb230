"""``agentd router`` and ``agentd viewer`` on their own: real processes on loopback."""

from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest

from deploy_testlib import BIN, REPO, SCENARIO, grep_log, mentioning, ports, wait_for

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


def _tabs(bp) -> dict[str, list[tuple[str, list[str]]]]:
    """``{tab name: [(view name, its entity-path expressions), ...]}`` of a blueprint."""
    def views(node):
        if hasattr(node, "origin"):                 # a view
            c = node.contents
            yield node.name, [c] if isinstance(c, str) else list(c or [])
        else:                                       # a container
            for child in node.contents:
                yield from views(child)

    return {tab.name: list(views(tab)) for tab in bp.root_container.contents}


def test_blueprint_covers_every_scenario():
    """For every scenario shipped: a view per output component naming every agent, per
    follower (errors, input and state), per link (delays and netem's counters), each at
    the entity paths that the loggers write (netem's per-link entity, the agents'
    telemetry entries); together they name every agent and every link of the scenario.
    Checked by breaking blueprint to lay out (delays and counters) every link but the
    first: it fails."""
    import numpy as np

    from agentd.rrlog import agent_entries
    from agentd.viewer import blueprint, link_entity
    from scenario import load_scenario
    from netem.rerunsink import entity_name

    paths = sorted((REPO / "deploy" / "scenarios").glob("*.toml"))
    assert len(paths) >= 4, paths
    for path in paths:
        s = load_scenario(path)
        ids, fids, q = (0, *s.ids), s.ids, s.leader.C.shape[0]
        tabs = _tabs(blueprint(s))
        assert list(tabs) == ["Consensus", "Errors", "Delays", "Network", "Agents", "Faults",
                              "Run"], path
        # Consensus: one plot per output component, every agent's output in each, at the
        # agents' own telemetry paths; then the two error norms
        outputs = {n: c for n, c in tabs["Consensus"] if n.startswith("output y[")}
        assert len(outputs) == q, path
        for k in range(q):
            got = outputs[f"output y[{k}]: leader (0) and followers"]
            assert got == [f"agent/{i}/output/{k}" for i in ids], (path, got)
            for i, e in zip(ids, got):
                assert e in dict(agent_entries(i, {"y": np.zeros(q)})), (path, e)
        # Errors and Agents: two views per follower each
        err = dict(tabs["Errors"])
        assert len(err) == 2 * len(fids), path
        agents = dict(tabs["Agents"])
        assert len(agents) == 2 * len(fids), path
        for i in fids:
            assert err[f"agent {i}: tracking error y_i - y_0"] == [f"monitor/tracking_error/{i}"]
            assert err[f"agent {i}: observer error |xi_i - x_0|"] == [f"monitor/observer_error/{i}"]
            assert agents[f"agent {i}: state x_i"] == [f"agent/{i}/state"]
            assert agents[f"agent {i}: input u_i (computed) and applied (delayed)"] == [
                f"agent/{i}/input", f"agent/{i}/applied_input"]
            tel = dict(agent_entries(i, {"x": np.zeros(2), "u": np.zeros(1),
                                         "u_applied": np.zeros(1)}))
            assert {f"agent/{i}/state", f"agent/{i}/input", f"agent/{i}/applied_input"} <= set(tel)
        # Delays and Network: one view each per link, at netem's entity for the link and
        # at the receiver's measured age of it
        delays = dict(tabs["Delays"])
        counters = {n: c for n, c in tabs["Network"] if n.endswith("netem counters")}
        assert len(delays) == len(counters) == len(s.links), path
        for lk in s.links:
            ent = link_entity(lk.kind, lk.src, lk.dst)
            assert ent == "netem/link/" + entity_name(lk.name)
            src = "act" if lk.kind == "act" else str(lk.src)
            age = f"agent/{lk.dst}/link_age/{src}"
            assert age in dict(agent_entries(lk.dst, {f"age_{src}": np.zeros(1)}))
            here = f"{lk.kind} {lk.src}->{lk.dst}"
            assert delays[f"{here}: target vs measured delay"] == [
                f"{ent}/target_delay", f"{ent}/achieved_delay", age], (path, here)
            assert counters[f"{here}: netem counters"] == [
                f"{ent}/counters", f"{ent}/release_error_p99_ms"]
        network = dict(tabs["Network"])
        assert network["tick lateness (ms, wall clock)"] == [
            f"agent/{i}/tick_lateness_ms" for i in ids]
        assert network["deliveries that missed their tick (count, per receiver)"] == [
            f"agent/{i}/missed_deliveries" for i in fids]
        faults = dict(tabs["Faults"])
        assert faults["stale in-links (1: the held sample is older than max_age)"] == [
            f"agent/{i}/link_stale" for i in fids]
        # together: every agent and every link of the scenario, and nothing else
        every = [e for views in tabs.values() for _, c in views for e in c]
        named_agents = {int(e.split("/")[1]) for e in every if e.startswith("agent/")}
        named_links = {e.lstrip("+- ").split("/")[2] for e in every if "netem/link/" in e}
        assert named_agents == set(ids), path
        assert named_links == {entity_name(lk.name) for lk in s.links}, path
    assert link_entity("obs", 2, 4) == "netem/link/obs_2_4"


def test_series_styles_name_every_instance_of_every_plotted_entity():
    """Every line the blueprint plots has a legend name and a colour: a vector entity one
    of each per instance, as many as the logger writes (the scenario's dimensions,
    netem's counters); an agent keeps its colour in every panel."""
    import numpy as np

    from agentd.rrlog import agent_entries
    from agentd.viewer import agent_color, blueprint, series_styles, shade
    from netem.rerunsink import RERUN_COUNTERS
    from scenario import load_scenario

    for path in sorted((REPO / "deploy" / "scenarios").glob("*.toml")):
        s = load_scenario(path)
        styles = {p: (n, c) for p, n, c in series_styles(s)}
        every = {e for views in _tabs(blueprint(s)).values() for _, c in views for e in c}
        missing = {e for e in every if "*" not in e} - set(styles)
        assert not missing, (path, missing)
        for f in s.followers:
            i, n, m = f.id, f.A.shape[0], f.B.shape[1]
            aux = {"x": np.zeros(n), "xi": np.zeros(s.leader.A.shape[0]), "u": np.zeros(m),
                   "u_applied": np.zeros(m), "y": np.zeros(s.leader.C.shape[0]),
                   **{f"stale_{lk.src}": np.zeros(1) for lk in s.links
                      if lk.kind == "obs" and lk.dst == i}}
            for ent, v in agent_entries(i, aux):
                if isinstance(v, tuple):
                    names, colors = styles[ent]
                    assert len(names) == len(colors) == len(v), (path, ent)
            assert styles[f"agent/{i}/output/0"] == (f"follower {i}", agent_color(i))
            names, colors = styles[f"agent/{i}/state"]
            assert colors[0] == agent_color(i) and len(set(colors)) == n, (path, colors)
        for lk in s.links:
            names, colors = styles[f"netem/link/{lk.kind}_{lk.src}_{lk.dst}/counters"]
            assert names == list(RERUN_COUNTERS) and len(colors) == len(names)
    assert shade((100, 100, 100), 0, 3) == (100, 100, 100)
    assert shade((100, 100, 100), 1, 3) != shade((100, 100, 100), 2, 3)


def test_viewer_config_refuses_bad_input():
    from agentd.viewer import ViewerConfig
    from mascore.errors import ConfigError

    for kw, field in [({"mode": "holo"}, "--viewer"), ({"recording_id": ""}, "--recording-id"),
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
        wait_for(lambda: grep_log(log, r"^router: .*listening"), 30, "the router")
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
    assert grep_log(log, r"^router: stopped")


def test_router_bad_endpoint_is_one_line_exit_2():
    r = subprocess.run([str(BIN / "agentd"), "router", "--listen", "tcp/127.0.0.1:99999"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "99999" in lines[0], r.stderr


def test_viewer_records_what_other_processes_send(tmp_path):
    """The sink's gRPC server takes other processes' logs and records them all; its
    status file (mascore.status) says ready and its main thread beats."""
    from mascore.status import read_beat, read_status

    _, gp, wp = ports(13)
    rec = tmp_path / "recording.rrd"
    log = tmp_path / "viewer.log"
    status = tmp_path / "viewer.json"
    with open(log, "w") as fh:
        p = subprocess.Popen(
            [str(BIN / "agentd"), "viewer", str(SCENARIO), "--viewer", "none", "--recording-id",
             "rid-test", "--save", str(rec), "--grpc-port", str(gp), "--web-port", str(wp),
             "--status", str(status)],
            stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_for(lambda: p.poll() is not None or grep_log(log, r"^viewer: ready"), 60, "the sink")
        assert p.poll() is None, log.read_text()
        doc = read_status(status)                 # written before the line is printed
        assert doc["phase"] == "ready" and doc["pid"] == p.pid and doc["role"] == "viewer"
        c0 = read_beat(status)[1]
        wait_for(lambda: read_beat(status)[1] >= c0 + 3, 10, "the sink's heartbeat")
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
    assert grep_log(log, r"^viewer: stopped")
    assert read_status(status)["phase"] == "done"
    assert not mentioning(str(rec)), "a rerun server outlived the sink"
    r = subprocess.run([str(BIN / "rerun"), "rrd", "stats", str(rec)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "/agent/3/output/0" in r.stdout, r.stdout[-2000:]


def test_viewer_serves_the_live_view_beside_the_recording(tmp_path):
    """With --live-port the sink runs a second gRPC server, the live view's: the web
    viewer it serves shows that one, and what reaches it is not recorded (the recording
    has the full series); both servers stop with the sink."""
    _, gp, wp = ports(15)
    lp = wp + 100
    rec = tmp_path / "recording.rrd"
    log = tmp_path / "viewer.log"
    with open(log, "w") as fh:
        p = subprocess.Popen(
            [str(BIN / "agentd"), "viewer", str(SCENARIO), "--viewer", "web", "--recording-id",
             "rid-live", "--save", str(rec), "--grpc-port", str(gp), "--web-port", str(wp),
             "--live-port", str(lp)],
            stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_for(lambda: p.poll() is not None or grep_log(log, r"^viewer: ready"), 60, "the sink")
        assert p.poll() is None, log.read_text()
        assert grep_log(log, rf"^viewer: live view rerun\+http://127.0.0.1:{lp}/proxy")
        m = grep_log(log, r"^viewer: web viewer at (\S+)")
        assert m and f"127.0.0.1%3A{lp}%2Fproxy" in m.group(1), m and m.group(1)
        assert {f"127.0.0.1:{gp}", f"127.0.0.1:{lp}"} <= set(_listening(gp) + _listening(lp))
        client = (
            "from mascore import rerun_api\n"
            f"full = rerun_api.recording('rid-live', url='rerun+http://127.0.0.1:{gp}/proxy')\n"
            f"live = rerun_api.recording('rid-live', url='rerun+http://127.0.0.1:{lp}/proxy')\n"
            "rerun_api.send_scalars(full, 'agent/1/output/0', [0.0, 0.1], [1.0, 2.0])\n"
            "rerun_api.send_scalars(live, 'live/output/0', [0.0, 0.1], [[1.0, 2.0], [3.0, 4.0]])\n"
            "full.flush(); live.flush()\n"
        )
        subprocess.run([str(BIN / "python"), "-c", client], check=True, timeout=60)
        time.sleep(1.0)
    finally:
        assert _stop(p) == 0
    assert not _listening(lp) and not mentioning(f"--port {lp}"), "the live server outlived the sink"
    r = subprocess.run([str(BIN / "rerun"), "rrd", "stats", str(rec)], capture_output=True,
                       text=True, timeout=60)
    assert "/agent/1/output/0" in r.stdout and "/live/" not in r.stdout, r.stdout[-2000:]
    # the live port may not be one of the other two
    bad = subprocess.run([str(BIN / "agentd"), "viewer", str(SCENARIO), "--recording-id", "x",
                          "--save", str(tmp_path / "x.rrd"), "--grpc-port", str(gp),
                          "--live-port", str(gp)], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.strip().splitlines()[-1].startswith(
        "agentd viewer: --live-port:"), bad.stderr


def test_live_blueprint_plots_the_live_entities_with_a_name_per_agent():
    from agentd.liveview import live_entities
    from agentd.viewer import agent_name, live_blueprint, live_styles
    from scenario import load_scenario

    for path in sorted((REPO / "deploy" / "scenarios").glob("*.toml")):
        s = load_scenario(path)
        q = s.leader.C.shape[0]
        tabs = _tabs(live_blueprint(s))
        assert list(tabs)[0] == "Live", path
        plotted = [e for _, c in tabs["Live"] for e in c]
        assert sorted(plotted) == sorted(live_entities(q)), (path, plotted)
        styles = {e: (n, c) for e, n, c in live_styles(s)}
        assert styles["live/output/0"][0] == [agent_name(i) for i in (0, *s.ids)]
        assert styles["live/tracking_norm"][0] == [agent_name(i) for i in s.ids]
        assert all(len(n) == len(c) for n, c in styles.values())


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
