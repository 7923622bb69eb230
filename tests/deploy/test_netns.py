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


def _run_in_namespaces(tmp_path, scale: float, run_dir, log, prefix: str):
    own_ns = os.readlink("/proc/self/ns/net")
    with open(log, "w") as fh:
        p = subprocess.Popen(
            [str(REPO / "deploy" / "netns" / "run.sh"), "--time-scale", f"{scale:g}",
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
        assert set(roles) <= set(pids), pids
        # every process in its own namespace, none in ours
        seen = {}
        for role in roles:
            seen[role] = os.readlink(f"/proc/{pids[role]}/ns/net")
        assert own_ns not in seen.values(), seen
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


def test_paper_run_across_namespaces(tmp_path):
    """At time scale 20; a host that does not keep up (exit 4) gets another run at the
    scale the verdict names (up to 3 in all), which must then match (never a pass for
    exit 3)."""
    if os.geteuid() != 0:
        pytest.fail("network namespaces need root (CI runs as root)")
    prefix = f"mt{os.getpid() % 100000}"
    run_dir, log, scale = tmp_path / "run", tmp_path / "netns.out", 20.0
    rc, out = _run_in_namespaces(tmp_path, scale, run_dir, log, prefix)
    for _ in range(2):                  # as deploy_testlib.run_judged: up to 3 runs in all
        hold = hold_scale_of(out) if rc == EXIT_HOST else None
        if hold is None or hold >= scale:
            break
        scale = hold
        run_dir, log = tmp_path / f"run-s{hold:g}", tmp_path / f"netns-s{hold:g}.out"
        rc, out = _run_in_namespaces(tmp_path, hold, run_dir, log, prefix)
    assert rc == 0, out[-4000:]
    assert out.strip().splitlines()[-1].startswith("live run matches the prediction: ")

    live = load_json(run_dir / "summary.json")
    sim = load_json(run_dir / "simulation" / "paper-a.summary.json")
    bad = check_against_simulation(live, sim)
    assert not bad, "\n".join(bad)
