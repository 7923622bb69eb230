"""agentd launch without starting anything: its options and the run plan it builds."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from agentd.control.launch import LaunchOptions, _Ctx, build_plan, options
from scenario import load_scenario
from mascore.errors import ConfigError

REPO = Path(__file__).resolve().parents[3]
PAPER_A = REPO / "deploy" / "scenarios" / "paper_a.toml"


@pytest.fixture(scope="module")
def scn():
    return load_scenario(PAPER_A)


def plan_of(scn, tmp_path, monkeypatch=None, **kw):
    o = LaunchOptions(scenario=str(PAPER_A), viewer="none", **kw).check()
    ctx = _Ctx(o, tmp_path, "rtest", 20.0, 400.0, str(tmp_path / "gains.json"),
               None if o.insecure else str(tmp_path / "tls"), Path("/bin"))
    return build_plan(scn, ctx)


@pytest.mark.parametrize("name, value, message", [
    ("tolerance", "x", "--tolerance: expected a number >= 0, got 'x'"),
    ("duration", "-1", "--duration: expected a positive number of scenario seconds"),
    ("duration", "inf", "--duration: expected a positive number"),
    ("router_port", "70000", "--router-port: expected a port 1..65535"),
    ("rt_priority", "high", "--rt-priority: expected 0 (off) .. 99"),
    ("restart_limit", "-1", "--restart-limit: expected a number of restarts >= 0"),
    ("epoch_ns", "12", "--epoch-ns: expected wall-clock nanoseconds"),
    ("start_delay", "0.1", "--start-delay: expected a number >= 0.5"),
    ("watchdog", "-1", "--watchdog: expected wall seconds >= 0"),
])
def test_numeric_options_are_refused_in_one_line(name, value, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")
                       .replace(".", r"\.")):
        options(**{name: value})


def test_other_options_are_checked(tmp_path):
    for kw, msg in [({"time_scale": "0.5"}, "--time-scale"), ({"viewer": "holo"}, "--viewer"),
                    ({"listen": "localhost"}, "--listen"), ({"run_id": "a/b"}, "--run-id"),
                    ({"insecure": True, "tls_dir": str(tmp_path)}, "--tls-dir: not with"),
                    ({"tls_dir": str(tmp_path)}, "run_id: no such file"),
                    ({"gains": str(tmp_path / "g.json")}, "--gains: "),
                    ({"restart": "sometimes"}, "--restart"),
                    ({"scenario": str(tmp_path / "nope.toml")}, "nope.toml: no such")]:
        with pytest.raises(ConfigError, match=msg):
            LaunchOptions(**kw).check()


def test_the_default_plan(scn, tmp_path, monkeypatch):
    monkeypatch.delenv("MAS_SEPARATE_ROUTER", raising=False)
    plan = plan_of(scn, tmp_path)
    assert plan.roles == ("netem", "viewer", "monitor", "agent0", "agent1", "agent2", "agent3",
                          "agent4")
    netem = plan.process("netem")
    # netem is the run's router: it carries both, listens, and waits for the epoch file
    assert netem.stage == "router" and netem.ready == "listening"
    assert netem.carries == ("netem", "router")
    assert "--listen" in netem.argv and "--epoch-file" in netem.argv
    a1 = plan.process("agent1")
    assert a1.stage == "barrier" and a1.ready == "ready" and a1.exit_ok == "end"
    assert a1.argv[a1.argv.index("--gains") + 1] == str(tmp_path / "gains.json")
    assert a1.argv[a1.argv.index("--status") + 1] == str(tmp_path / "status" / "agent1.json")
    assert "--gains" not in plan.process("agent0").argv
    assert plan.process("monitor").restart.mode == "never"
    assert a1.restart.mode == "on-failure" and a1.watchdog == 1.0
    assert plan.process("viewer").stop_group == 1
    assert plan.epoch == "barrier"
    assert all("tls/127.0.0.1:7447" in " ".join(p.argv) for p in plan.processes
               if p.role != "viewer")
    json.loads(plan.to_json())


def test_a_separate_router_and_fixed_epoch(scn, tmp_path, monkeypatch):
    monkeypatch.setenv("MAS_SEPARATE_ROUTER", "1")
    plan = plan_of(scn, tmp_path, start_delay=5.0, insecure=True, watchdog=0.0,
                   restart="always", restart_limit=2)
    assert plan.roles[0] == "router" and plan.process("router").stop_group == 2
    netem = plan.process("netem")
    assert netem.stage == "together" and "{epoch_ns}" in netem.argv
    assert netem.command(123)[netem.argv.index("{epoch_ns}")] == "123"
    assert plan.process("agent2").argv.count("{epoch_ns}") == 1
    assert all(p.watchdog == 0.0 for p in plan.processes)
    assert all(p.restart.mode == "always" and p.restart.limit == 2 for p in plan.processes
               if p.role != "viewer")
    assert "tcp/127.0.0.1:7447" in " ".join(netem.argv)


def test_roles_connect_and_rerun_url(scn, tmp_path):
    plan = plan_of(scn, tmp_path, roles="1,2", connect="tcp/10.0.0.5:7447", insecure=True,
                   rerun_url="rerun+http://10.0.0.5:9876/proxy")
    assert plan.roles == ("agent1", "agent2")
    with pytest.raises(ConfigError, match="--roles: '9' is not router"):
        plan_of(scn, tmp_path, roles="9")


def test_kills_of_the_router_go_to_netem_when_it_is_the_router(scn, tmp_path, monkeypatch):
    monkeypatch.delenv("MAS_SEPARATE_ROUTER", raising=False)
    text = PAPER_A.read_text() + '\n[[faults]]\nkind = "kill"\ntarget = "router"\nat = 50.0\n' \
        '\n[[faults]]\nkind = "kill"\ntarget = "agent2"\nat = 70.0\n'
    f = tmp_path / "k.toml"
    f.write_text(text)
    plan = plan_of(load_scenario(f), tmp_path)
    assert [(k.index, k.target, k.role, k.at) for k in plan.faults] == [
        (0, "router", "netem", 50.0), (1, "agent2", "agent2", 70.0)]


def test_plan_flag_prints_json_and_starts_nothing(tmp_path):
    rd = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "agentd.cli", "launch", "--plan", "--insecure",
                        "--viewer", "none", "--run-dir", str(rd)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    plan = json.loads(r.stdout)
    assert [p["role"] for p in plan["processes"]][:2] == ["netem", "viewer"]
    assert not rd.exists()
