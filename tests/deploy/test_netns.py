"""The paper's run with every process in its own network namespace (root; CI is root).

deploy/netns/run.sh puts the router, the Rerun sink, netem, the monitor, the
leader and each follower in a namespace of its own, each linked by a veth pair
to one bridge; every Zenoh session reaches the router at its namespace address
(10.77.0.1), never loopback, in the default secure mode (TLS with mutual
authentication to the router, whose certificate names 10.77.0.1, and the
router's access control).  The run must converge as the single-host run does,
and leave no namespace and no process behind.
"""

from __future__ import annotations

import os
import subprocess

import pytest

from deploy_testlib import (
    EXIT_HOST, REPO, check_against_simulation, grep, hold_scale_of, kill_leftovers, load_json,
    pgid_members, read_pids, wait_for,
)
from test_run_cluster import _followers

pytestmark = [pytest.mark.netns, pytest.mark.multiprocess, pytest.mark.slow]


def _namespaces() -> set[str]:
    r = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=True)
    return {ln.split()[0] for ln in r.stdout.splitlines() if ln.strip()}


def _run_in_namespaces(tmp_path, scale: float, run_dir, log, prefix: str,
                       hosts: int | None = None):
    own_ns = os.readlink("/proc/self/ns/net")
    with open(log, "w") as fh:
        p = subprocess.Popen(
            [str(REPO / "deploy" / "netns" / "run.sh"),
             *(["--hosts", str(hosts)] if hosts else []), "--time-scale", f"{scale:g}",
             "--duration", "400", "--viewer", "none", "--run-dir", str(run_dir)],
            cwd=REPO, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            start_new_session=True, env={**os.environ, "MAS_NETNS_PREFIX": prefix})
    try:
        wait_for(lambda: p.poll() is not None or grep(log, r"^Ctrl-C stops everything"), 180,
                 "the run to start")
        assert p.poll() is None, log.read_text()[-3000:]
        pids = read_pids(run_dir)
        roles = ["router", "viewer", "netem", "monitor", "agent0",
                 *(f"agent{i}" for i in _followers())]
        if hosts:
            roles += [f"{kind}{k}" for k in range(1, hosts) for kind in ("router", "netem")]
        assert set(roles) <= set(pids), pids
        seen = {}
        for role in roles:
            seen[role] = os.readlink(f"/proc/{pids[role]}/ns/net")
        assert own_ns not in seen.values(), seen
        if hosts:
            _check_hosts(run_dir, hosts, seen)
        else:       # every process in its own namespace, none in ours
            assert len(set(seen.values())) == len(roles), seen
        # everyone talks to the router at its namespace address, over TLS (secure mode:
        # the router's certificate names 10.77.0.1, which every client verifies)
        cmdlines = (run_dir / "pids").read_text()
        assert "--listen tls/10.77.0.1:" in cmdlines
        assert cmdlines.count(f"--tls-dir {run_dir}/tls") == len(roles) - 1, cmdlines  # not the sink
        assert "--access-control" in cmdlines
        assert "127.0.0.1" not in cmdlines, cmdlines
        rc = p.wait(timeout=300 + 2.5 * 400 / scale)
    finally:
        kill_leftovers(run_dir, p)
        if p.poll() is None:
            p.kill()
    out = log.read_text()
    print(f"namespaces at time scale {scale:g}: exit {rc}: {out.strip().splitlines()[-1]}")
    assert not pgid_members(set(read_pids(run_dir).values()))
    assert not {n for n in _namespaces() if n.startswith(prefix + "-")}, "namespaces left behind"
    return rc, out


def _judged_in_namespaces(tmp_path, prefix: str, name: str, hosts: int | None = None):
    """The run at time scale 20; a host that does not keep up (exit 4) gets another run at
    the scale the verdict names (as deploy_testlib.run_judged: up to 3 in all), which must
    then match (never a pass for exit 3).  Returns the matching run's directory."""
    run_dir, log, scale = tmp_path / "run", tmp_path / f"{name}.out", 20.0
    rc, out = _run_in_namespaces(tmp_path, scale, run_dir, log, prefix, hosts)
    for _ in range(2):
        hold = hold_scale_of(out) if rc == EXIT_HOST else None
        if hold is None or hold >= scale:
            break
        scale = hold
        run_dir, log = tmp_path / f"run-s{hold:g}", tmp_path / f"{name}-s{hold:g}.out"
        rc, out = _run_in_namespaces(tmp_path, hold, run_dir, log, prefix, hosts)
    assert rc == 0, out[-4000:]
    assert out.strip().splitlines()[-1].startswith("live run matches the prediction: ")
    return run_dir


def test_paper_run_across_namespaces(tmp_path):
    """At time scale 20; a host that does not keep up (exit 4) gets another run at the
    scale the verdict names (up to 3 in all), which must then match (never a pass for
    exit 3)."""
    if os.geteuid() != 0:
        pytest.fail("network namespaces need root (CI runs as root)")
    run_dir = _judged_in_namespaces(tmp_path, f"mt{os.getpid() % 100000}", "netns")

    live = load_json(run_dir / "summary.json")
    sim = load_json(run_dir / "simulation" / "paper-a.summary.json")
    bad = check_against_simulation(live, sim)
    assert not bad, "\n".join(bad)


def _check_hosts(run_dir, hosts: int, seen: dict) -> None:
    """The routed layout: host k is one namespace with router k (meshed with the routers
    before it), netem shard k/H and agents i % H == k, each connected to its own router."""
    argv = {ln.split()[0]: ln.split()[2:] for ln in (run_dir / "pids").read_text().splitlines()}

    def role(kind, k):
        return kind if k == 0 else f"{kind}{k}"

    def opts(r, name):
        a = argv[r]
        return [a[j + 1] for j in range(len(a) - 1) if a[j] == name]

    eps = [opts(role("router", k), "--listen")[0] for k in range(hosts)]
    assert len(set(eps)) == hosts and all(e.startswith("tls/10.77.0.") for e in eps), eps
    assert len({seen[role("router", k)] for k in range(hosts)}) == hosts, seen
    for k in range(hosts):
        assert opts(role("router", k), "--connect") == eps[:k], argv[role("router", k)]
        assert "--access-control" in argv[role("router", k)]
        assert seen[role("netem", k)] == seen[role("router", k)], seen
        assert opts(role("netem", k), "--shard") == [f"{k}/{hosts}"]
        assert opts(role("netem", k), "--connect") == [eps[k]]
    for i in (0, *map(int, _followers())):
        k = i % hosts
        assert seen[f"agent{i}"] == seen[role("router", k)], (i, seen)
        assert opts(f"agent{i}", "--connect") == [eps[k]], argv[f"agent{i}"]
        assert opts(f"agent{i}", "--tls-dir"), argv[f"agent{i}"]


def test_paper_run_across_routed_hosts(tmp_path):
    """The routed layout (deploy/netns/run.sh --hosts 4, docs/deploy.md): four namespace
    hosts, each with its own router, the routers meshed over TLS with access control, a
    netem shard per host for the links into its own agents; the run must match its
    simulation, and every shard must have served the links into its own host's agents
    (the messages between hosts went through the routers' mesh)."""
    if os.geteuid() != 0:
        pytest.fail("network namespaces need root (CI runs as root)")
    hosts = 4
    run_dir = _judged_in_namespaces(tmp_path, f"mh{os.getpid() % 100000}", "hosts", hosts)
    live = load_json(run_dir / "summary.json")
    shards = live["counters"]["netem"]["shards"]
    assert sorted(shards) == [str(k) for k in range(hosts)], sorted(shards)
    for k, st in shards.items():
        assert st["links"], k
        for name, c in st["links"].items():
            assert int(name.rsplit("/", 1)[1]) % hosts == int(k), (k, name)
            assert c["out"] > 0, (k, name, c)
    sim = load_json(run_dir / "simulation" / "paper-a.summary.json")
    bad = check_against_simulation(live, sim)
    assert not bad, "\n".join(bad)


def test_one_launcher_per_machine_with_meshed_routers(tmp_path):
    """The routed layout as on real machines (docs/deploy.md "Several machines"): two
    namespace hosts, each running its own run_cluster.sh inside it with its share of the
    roles, its own router (the second meshed to the first with --mesh), its netem shard
    (--netem-shard K/2) and agents i % 2 == K, one set of certificates made beforehand
    naming both routers, one run id and epoch.  The first machine's verdict must be a
    match; the second must end cleanly; nothing is left."""
    import time

    from deploy_testlib import BIN, SCENARIO

    if os.geteuid() != 0:
        pytest.fail("network namespaces need root (CI runs as root)")
    prefix = f"mm{os.getpid() % 100000}"
    up = subprocess.run([str(REPO / "deploy" / "netns" / "up.sh"), prefix, str(SCENARIO),
                         str(tmp_path / "plan"), "2"], capture_output=True, text=True)
    assert up.returncode == 0, up.stderr
    run = f"mm{os.getpid()}"
    tls, gains = tmp_path / "tls", tmp_path / "gains.json"
    procs, dirs = [], [tmp_path / "a", tmp_path / "b"]
    try:
        subprocess.run([str(BIN / "agentd"), "certs", str(SCENARIO), "--run-id", run,
                        "--tls-dir", str(tls), "--router-host", "10.77.0.1", "--router-host",
                        "10.77.0.2"], check=True, capture_output=True, timeout=120)
        subprocess.run([str(BIN / "design"), "gains", str(SCENARIO), "-o", str(gains)],
                       check=True, capture_output=True, timeout=300)
        epoch = time.time_ns() + 30_000_000_000
        common = ["--tls-dir", str(tls), "--run-id", run, "--epoch-ns", str(epoch),
                  "--time-scale", "20", "--duration", "400", "--gains", str(gains)]
        machines = [
            ["--roles", "router,viewer,netem,monitor,0,2,4", "--listen", "10.77.0.1",
             "--netem-shard", "0/2", "--viewer", "none"],
            ["--roles", "router,netem,1,3", "--listen", "10.77.0.2", "--netem-shard", "1/2",
             "--mesh", "tls/10.77.0.1:7447", "--rerun-url", "rerun+http://10.77.0.1:9876/proxy"],
        ]
        for k, (d, own) in enumerate(zip(dirs, machines)):
            with open(tmp_path / f"m{k}.out", "w") as fh:
                procs.append(subprocess.Popen(
                    ["ip", "netns", "exec", f"{prefix}-h{k}", str(REPO / "deploy" / "run_cluster.sh"),
                     str(SCENARIO), *common, *own, "--run-dir", str(d)], cwd=REPO, stdout=fh,
                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True))
            if k == 0:      # the second machine's router meshes to the first one's
                wait_for(lambda: procs[0].poll() is not None or grep(
                    d / "logs" / "router.log", r"listening on tls/10\.77\.0\.1"), 120,
                    "the first machine's router")
        rcs = [p.wait(timeout=300 + 2.5 * 400 / 20) for p in procs]
    finally:
        for d, p in zip(dirs, procs):
            kill_leftovers(d, p)
        subprocess.run([str(REPO / "deploy" / "netns" / "down.sh"), prefix], timeout=120)
    outs = [(tmp_path / f"m{k}.out").read_text() for k in range(2)]
    assert rcs == [0, 0], "\n".join(o[-3000:] for o in outs)
    assert outs[0].strip().splitlines()[-1].startswith("live run matches the prediction: ")
    b_router = (dirs[1] / "logs" / "router.log").read_text()
    assert "connected to tls/10.77.0.1:7447" in b_router, b_router[-2000:]
    shards = load_json(dirs[0] / "summary.json")["counters"]["netem"]["shards"]
    assert sorted(shards) == ["0", "1"], sorted(shards)
    for k, st in shards.items():
        assert st["links"] and all(int(n.rsplit("/", 1)[1]) % 2 == int(k) and c["out"] > 0
                                   for n, c in st["links"].items()), (k, st["links"])
    assert not {n for n in _namespaces() if n.startswith(prefix + "-")}, "namespaces left behind"
    for d in dirs:
        assert not pgid_members(set(read_pids(d).values()))


@pytest.mark.parametrize("hosts, message", [
    ("x", "HOSTS: a number of hosts 1-99 (got 'x')"),
    ("0", "HOSTS: a number of hosts 1-99 (got '0')"),
    ("100", "HOSTS: a number of hosts 1-99 (got '100')"),
])
def test_up_refuses_a_bad_number_of_hosts_and_creates_nothing(tmp_path, hosts, message):
    from deploy_testlib import SCENARIO

    prefix = f"mb{os.getpid() % 100000}"
    plan = tmp_path / "plan"
    r = subprocess.run([str(REPO / "deploy" / "netns" / "up.sh"), prefix, str(SCENARIO),
                        str(plan), hosts], capture_output=True, text=True, timeout=120)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode != 0 and lines and message in lines[-1], r.stderr
    assert not plan.exists()
    assert not {n for n in _namespaces() if n.startswith(prefix + "-")}
