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


def _hosts_plan(path: Path, hosts: int, move: dict | None = None) -> Path:
    """A namespace plan of the routed layout as deploy/netns/up.sh PREFIX SCN PLAN H writes it."""
    lines = []
    for k in range(hosts):
        ns, addr = f"p-h{k}", f"10.77.0.{k + 1}"
        roles = [f"router{k}" if k else "router", f"netem{k}" if k else "netem"]
        if k == 0:
            roles += ["viewer", "monitor"]
        roles += [f"agent{i}" for i in range(5) if i % hosts == k]
        lines += [f"{r} {ns} {addr}" for r in roles]
    text = "\n".join(lines) + "\n"
    for a, b in (move or {}).items():
        text = text.replace(a, b)
    path.write_text(text)
    return path


def test_the_routed_hosts_plan(scn, tmp_path):
    """One router per host meshed with the routers before it, netem shard k/H on host k,
    every process connected to its own host's router; the certificate names every router."""
    plan = plan_of(scn, tmp_path, netns_plan=str(_hosts_plan(tmp_path / "p", 3)))
    eps = ["tls/10.77.0.1:7447", "tls/10.77.0.2:7447", "tls/10.77.0.3:7447"]

    def opt(role, name):
        a = plan.process(role).argv
        return [a[j + 1] for j in range(len(a) - 1) if a[j] == name]

    for k, r in enumerate(("router", "router1", "router2")):
        p = plan.process(r)
        assert p.stage == "router" and p.netns == f"p-h{k}" and p.stop_group == 2
        assert opt(r, "--listen") == [eps[k]] and opt(r, "--connect") == eps[:k]
    for k, r in enumerate(("netem", "netem1", "netem2")):
        assert opt(r, "--shard") == [f"{k}/3"] and opt(r, "--connect") == [eps[k]]
        assert plan.process(r).depends_on == (("router", "router1", "router2")[k],)
    for i in range(5):
        assert opt(f"agent{i}", "--connect") == [eps[i % 3]]
        assert plan.process(f"agent{i}").netns == f"p-h{i % 3}"
    assert opt("monitor", "--connect") == [eps[0]]
    assert plan.paths["router_addresses"].split() == ["10.77.0.1", "10.77.0.2", "10.77.0.3"]


@pytest.mark.parametrize("move, message", [
    ({"agent4 p-h1": "agent4 p-h0"}, "agent4 is in p-h0, but netem shard 1/3 serves its links"),
    ({"netem2 p-h2": "netem2 p-h1"}, "host 2 needs netem shard 'netem2' in its router's"),
    ({"agent2 p-h2 10.77.0.3": "agent2 p-h2"}, "expected 'role namespace address'"),
])
def test_a_routed_plan_that_does_not_fit_its_shards_is_refused(scn, tmp_path, move, message):
    with pytest.raises(ConfigError, match=message):
        plan_of(scn, tmp_path, netns_plan=str(_hosts_plan(tmp_path / "p", 3, move)))


def test_one_machine_of_a_routed_layout(scn, tmp_path):
    """--mesh and --netem-shard: this machine's router joins the others', and its netem
    serves one shard beside it (netem is then not the router)."""
    plan = plan_of(scn, tmp_path, roles="router,netem,1,3", listen="10.0.0.3",
                   mesh=("tls/10.0.0.1:7447", "tls/10.0.0.2:7447"), netem_shard="1/2")
    r = plan.process("router").argv
    assert [r[j + 1] for j in range(len(r) - 1) if r[j] == "--connect"] == [
        "tls/10.0.0.1:7447", "tls/10.0.0.2:7447"]
    assert r[r.index("--listen") + 1] == "tls/10.0.0.3:7447"
    n = plan.process("netem")
    assert n.stage != "router" and n.argv[n.argv.index("--shard") + 1] == "1/2"
    assert n.argv[n.argv.index("--connect") + 1] == "tls/10.0.0.3:7447"
    assert plan.process("agent3").argv[plan.process("agent3").argv.index("--connect") + 1] == \
        "tls/10.0.0.3:7447"


@pytest.mark.parametrize("kw, message", [
    ({"mesh": ("tcp/x",)}, "--mesh: endpoint 'tcp/x': missing host:port"),
    ({"netem_shard": "2/2"}, "--netem-shard: need 0 <= K < N, got '2/2'"),
    ({"netem_shard": "half"}, "--netem-shard: expected K/N"),
])
def test_bad_mesh_and_shard_options_are_refused_in_one_line(kw, message):
    with pytest.raises(ConfigError, match=message):
        LaunchOptions(**kw).check()


def test_mesh_and_shard_need_their_processes(scn, tmp_path):
    with pytest.raises(ConfigError, match="--mesh: this machine starts no router"):
        plan_of(scn, tmp_path, roles="1,2", mesh=("tls/10.0.0.1:7447",))
    with pytest.raises(ConfigError, match="--netem-shard: this machine starts no netem"):
        plan_of(scn, tmp_path, roles="router,1", netem_shard="0/2")


@pytest.mark.parametrize("target", ["router", "netem"])
def test_a_kill_of_a_hosts_router_or_netem_is_refused_in_a_routed_layout(tmp_path, target):
    """One router and one netem shard per host: the prediction models neither's outage."""
    f = tmp_path / "faulty.toml"
    f.write_text(PAPER_A.read_text().replace("#:schema ../../", "#:schema ../")
                 + f'\n[[faults]]\nkind = "kill"\ntarget = "{target}"\nat = 50.0\n')
    faulty = load_scenario(f)
    with pytest.raises(ConfigError, match=rf"faults\[0\]: a kill of {target} in a routed layout"):
        plan_of(faulty, tmp_path, netns_plan=str(_hosts_plan(tmp_path / "p", 2)))
    with pytest.raises(ConfigError, match="in a routed layout"):
        plan_of(faulty, tmp_path, roles="router,netem,1,3", netem_shard="1/2",
                mesh=("tls/10.0.0.1:7447",))
    assert plan_of(faulty, tmp_path).faults            # the single-router layout runs it
