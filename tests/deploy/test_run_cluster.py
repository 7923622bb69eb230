"""deploy/run_cluster.sh as a user runs it: the paper's run end to end, and its supervision.

Every test runs the real script from the repository (its own ``.venv``), which
starts real processes (router, netem, leader, followers, monitor, Rerun sink)
talking over real Zenoh sessions on loopback ports derived from the pid.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time

import pytest

from mascore.stop import ORPHAN_GRACE_S
from deploy_testlib import (
    BIN, REPO, RUN_CLUSTER, SCENARIO, check_against_simulation, grep, grep_log, kill_leftovers, load_json, mentioning, pgid_members,
    ports, read_pids, run_judged, start_cluster, wait_for,
)

pytestmark = [pytest.mark.multiprocess, pytest.mark.slow]

def _followers() -> list[str]:
    from scenario import load_scenario

    return [str(i) for i in load_scenario(SCENARIO).ids]


def _assert_all_gone(run_dir) -> None:
    pids = read_pids(run_dir)
    assert pids, "run_cluster.sh wrote no pids file"
    left = pgid_members(set(pids.values()))
    assert not left, f"processes outlived run_cluster.sh: {left}"
    # and nothing that belonged to the run in another group (the Rerun servers)
    left = mentioning(str(run_dir))
    assert not left, f"processes outlived run_cluster.sh: {left}"


def test_bad_input_one_line_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(SCENARIO.read_text().replace("tick_hz = 200.0", "tick_hz = -5.0"))
    cases = [
        (["--time-scale", "0.5"], "--time-scale"),
        (["--viewer", "holo"], "--viewer"),
        (["--duration", "-1"], "--duration"),
        (["--grpc-port", "70000"], "--grpc-port"),
        (["--bogus"], "--bogus"),
        (["--rt-priority", "120"], "--rt-priority"),
        (["--rt-priority", "high"], "--rt-priority"),
        (["--restart", "sometimes"], "--restart"),
        (["--restart-limit", "-1"], "--restart-limit"),
        (["--insecure", "--tls-dir", str(tmp_path)], "--tls-dir"),
        (["--tls-dir", str(tmp_path / "none")], "--tls-dir"),
        (["--tls-dir", str(tmp_path)], "run_id"),
        (["--roles", "1,2", "--connect", "tls/127.0.0.1:1"], "--tls-dir"),
        ([str(tmp_path / "nope.toml")], "nope.toml"),
        (["--time-scale", "fast"], "--time-scale"),
        (["--time-scale", "auto", "--insecure", "--connect", "tcp/127.0.0.1:1"],
         "--time-scale auto"),
        ([str(bad)], "tick_hz"),
    ]
    for args, field in cases:
        r = subprocess.run([str(RUN_CLUSTER), *args, "--run-dir", str(tmp_path / "r")],
                           cwd=REPO, capture_output=True, text=True, timeout=120)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 2, (args, r.returncode, r.stderr)
        assert lines and field in lines[-1], (args, r.stderr)
        assert "Traceback" not in r.stderr, r.stderr


def test_paper_run_converges_and_matches_simulation(tmp_path):
    """The README's command at time scale 20 over the full 400 s of scenario (a), in the
    default secure mode (TLS with mutual authentication, router access control).  On a
    host that does not keep up at 20 the verdict says so (exit 4) and names the scale
    that would hold; the run is repeated once at that scale and must then match."""
    rp, gp, wp = ports(0)
    t0 = time.monotonic()

    def args(scale, run_dir):
        return ["--time-scale", f"{scale:g}", "--duration", "400", "--viewer", "none",
                "--run-dir", str(run_dir), "--router-port", str(rp), "--grpc-port", str(gp),
                "--web-port", str(wp)]

    rc, run_dir, out, scale = run_judged(args, tmp_path / "run", tmp_path / "run_cluster.out")
    assert rc == 0, out[-4000:]
    wall = time.monotonic() - t0
    _assert_all_gone(run_dir)
    # the verdict: the last line, and in the summary
    assert out.strip().splitlines()[-1].startswith("live run matches the prediction: "), out[-500:]
    verdict = load_json(run_dir / "summary.json")["verdict"]
    assert verdict["match"] and verdict["worst_relative"] <= 0.05 and verdict["exit"] == 0
    host = verdict["host"]
    assert host["links"] and all(r["deliveries"] > 0 for r in host["links"].values()), host

    # what the user is told, and what is kept: progress while it runs (every 5-10 s of wall
    # clock, on stderr), then the report
    progress = re.findall(r"^  t = +\d+ s of 400 \( *\d+ %\), \d+ s left", out, re.M)
    assert len(progress) >= 2, out[:3000]
    assert "recording" in out and str(run_dir) in out
    assert (run_dir / "plan.json").exists() and (run_dir / "status" / "agent1.json").exists()
    assert (run_dir / "scenario.toml").read_text() == SCENARIO.read_text()
    # the run's picture: live against predicted, per follower (a PNG, named in the output)
    fig = run_dir / "figures" / "tracking.png"
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and fig.stat().st_size > 20_000
    assert f"figure: {fig}" in out
    bins = load_json(run_dir / "summary.json")["agents"]["1"]["tracking_bins"]
    assert bins["width"] == 0.5 and len(bins["rms"]) >= 790          # 400 s in 0.5 s bins
    # and the delays: per in-link the measured age against the profile
    fig = run_dir / "figures" / "delays.png"
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and fig.stat().st_size > 20_000
    assert f"figure: {fig}" in out
    delays = load_json(run_dir / "summary.json")["agents"]["1"]["delays"]
    assert set(delays) == {"0", "4", "act"}, delays.keys()       # paper_a: obs 0->1, 4->1
    for d in delays.values():
        b = d["bins"]
        # from the first delivery (after the link's first delay, up to 11 s here) to 400 s
        assert b["width"] == 0.5 and 0 <= b["start"] <= 12, b["start"]
        assert len(b["mean"]) >= (400 - b["start"]) / 0.5 - 2 and d["max"] >= d["mean"] > 0
    # netem is the router on one host: no router process
    assert not (run_dir / "logs" / "router.log").exists()
    for role in ["viewer", "netem", "monitor", "agent0", *(f"agent{i}" for i in _followers())]:
        assert (run_dir / "logs" / f"{role}.log").exists(), role
    assert (run_dir / "recording.rrd").stat().st_size > 100_000

    # secure by default: the run's certificates, private, and the router's access control
    assert "security       TLS with mutual authentication, router access control" in out
    assert grep_log(run_dir / "logs" / "netem.log",
                    r"^netem: router listening on tls/127\.0\.0\.1:.*access control")
    tls = run_dir / "tls"
    assert (tls / "ca.crt").exists() and (tls / "agent1.key").exists()
    assert all(f.stat().st_mode & 0o077 == 0 for f in tls.iterdir()), sorted(tls.iterdir())
    assert "BEGIN" not in out and not any("PRIVATE KEY" in f.read_text(errors="replace")
                                          for f in (run_dir / "logs").iterdir())

    live = load_json(run_dir / "summary.json")
    sim = load_json(run_dir / "simulation" / "paper-a.summary.json")
    assert live["source"] == "live" and sim["source"] == "simulation"
    assert live["duration"] >= 395.0, live["duration"]
    assert set(live["agents"]) == set(_followers())
    bad = check_against_simulation(live, sim)
    assert not bad, "\n".join(bad)
    # the comparison the user was shown (agentd compare)
    assert "worst relative difference" in (run_dir / "comparison.txt").read_text()
    print(f"full 400 s run at time scale {scale:g}: {wall:.1f} s wall including gains, "
          "simulation, compare")


def _start_and_wait_running(tmp_path, slot: int, extra: tuple[str, ...] = ()):
    run_dir = tmp_path / "run"
    rp, gp, wp = ports(slot)
    log = tmp_path / "run_cluster.out"
    # a late start does not matter here: a short start delay saves time; time scale 5 (80 s
    # of wall clock) leaves the test all the time it needs before it stops the run itself
    p = start_cluster(["--time-scale", "5", "--duration", "400", "--viewer", "none",
                       "--no-compare", "--start-delay", "4", "--run-dir", str(run_dir),
                       "--router-port", str(rp),
                       "--grpc-port", str(gp), "--web-port", str(wp), *extra], log)
    roles = ["agent0", *(f"agent{i}" for i in _followers())]
    try:
        wait_for(lambda: p.poll() is not None or grep(log, r"^Ctrl-C stops everything"), 120,
                 "the run to start")
        assert p.poll() is None, log.read_text()[-3000:]
        pids = read_pids(run_dir)
        assert set(roles) <= set(pids), pids
        # the agents are up and ticking (their own logs exist and they live)
        time.sleep(3.0)
        assert p.poll() is None, log.read_text()[-3000:]
    except BaseException:
        kill_leftovers(run_dir, p)
        raise
    return p, run_dir, log


def test_an_agent_that_keeps_dying_stops_the_whole_run(tmp_path):
    """on-failure with --restart-limit 1: the first death is restarted, the second ends
    the run with the reason (exit 1), and nothing is left behind."""
    p, run_dir, log = _start_and_wait_running(tmp_path, 1, ("--restart-limit", "1"))
    try:
        os.kill(read_pids(run_dir)["agent2"], signal.SIGKILL)
        first = read_pids(run_dir)["agent2"]
        wait_for(lambda: read_pids(run_dir)["agent2"] != first or p.poll() is not None, 30,
                 "agent2 to be restarted")
        assert p.poll() is None, log.read_text()[-3000:]
        time.sleep(2.0)
        os.kill(read_pids(run_dir)["agent2"], signal.SIGKILL)
        rc = p.wait(timeout=40)
    finally:
        kill_leftovers(run_dir, p)
    out = log.read_text()
    assert rc == 1, out[-3000:]
    assert re.search(r"agent2 exited with signal KILL; restart 1 of 1", out), out[-3000:]
    assert re.search(r"agent2 exited with signal KILL and its restart policy \(on-failure\) "
                     r"gave up after 1 restarts", out), out[-3000:]
    _assert_all_gone(run_dir)


def test_ctrl_c_stops_the_whole_run(tmp_path):
    # with --rt-priority: netem and the agents really run under SCHED_FIFO (root here)
    p, run_dir, log = _start_and_wait_running(tmp_path, 2, ("--rt-priority", "10"))
    try:
        pids = read_pids(run_dir)
        for role in ("netem", "agent0", *(f"agent{i}" for i in _followers())):
            # each process sets it once its imports are done (netem's take seconds under load)
            wait_for(lambda r=role: os.sched_getscheduler(pids[r]) == os.SCHED_FIFO, 60,
                     f"{role} to run under SCHED_FIFO")
            assert os.sched_getparam(pids[role]).sched_priority == 10, role
        assert os.sched_getscheduler(pids["monitor"]) == os.SCHED_OTHER
        os.kill(p.pid, signal.SIGINT)
        rc = p.wait(timeout=40)
    finally:
        kill_leftovers(run_dir, p)
    assert rc == 130, log.read_text()[-3000:]
    _assert_all_gone(run_dir)
    # the recording was closed properly: the sink stopped after the others
    assert grep_log(run_dir / "logs" / "viewer.log", r"^viewer: stopped")


def test_a_killed_script_leaves_nothing(tmp_path):
    """Even ``kill -9`` of run_cluster.sh itself: every child has a parent-death signal."""
    p, run_dir, log = _start_and_wait_running(tmp_path, 3)
    try:
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=10)
        pids = set(read_pids(run_dir).values())
        try:
            # each has the stop's orphan grace before the kernel ends it (mascore.stop)
            wait_for(lambda: not pgid_members(pids) and not mentioning(str(run_dir)),
                     2 * ORPHAN_GRACE_S, "the run's processes to go")
        except AssertionError as exc:
            raise AssertionError(f"{exc}: left {pgid_members(pids)} "
                                 f"{mentioning(str(run_dir))}") from None
    finally:
        kill_leftovers(run_dir, p)


def _short(scenario, run_dir, slot, *extra):
    rp, gp, wp = ports(slot)
    return subprocess.run(
        [str(RUN_CLUSTER), str(scenario), "--roles", "router,viewer,1", "--time-scale", "20",
         "--duration", "10", "--viewer", "none", "--run-dir", str(run_dir),
         "--router-port", str(rp), "--grpc-port", str(gp), "--web-port", str(wp), *extra],
        cwd=REPO, capture_output=True, text=True, timeout=300)


def test_a_named_gains_file_is_input_and_only_the_cache_is_recomputed(tmp_path):
    """--gains FILE that is stale (another scenario's hash), corrupt or missing is refused
    with one line (exit 2) and never written over; the default cache
    (runs/gains/<scenario>.json) is recomputed when stale (the file stores the hash)."""
    import json

    from scenario import load_scenario

    stem = f"paper_a_eps{os.getpid()}"
    changed = tmp_path / f"{stem}.toml"
    changed.write_text(SCENARIO.read_text().replace("epsilon = 0.3 ", "epsilon = 0.31 "))
    assert load_scenario(changed).hash != load_scenario(SCENARIO).hash
    gains = tmp_path / "gains.json"
    subprocess.run([str(BIN / "design"), "gains", str(SCENARIO), "-o",
                    str(gains)], check=True, capture_output=True, timeout=300)
    before = gains.read_bytes()
    r = _short(changed, tmp_path / "r1", 4, "--gains", str(gains))
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, r.stdout[-2000:] + r.stderr[-2000:]
    assert lines[-1].startswith("run_cluster.sh: --gains: " + str(gains)), lines
    assert "does not match" in lines[-1], lines
    assert gains.read_bytes() == before
    bad = tmp_path / "bad.json"
    bad.write_text('{"bad": 1')
    r = _short(changed, tmp_path / "r2", 4, "--gains", str(bad))
    assert r.returncode == 2 and "--gains: " + str(bad) in r.stderr.splitlines()[-1], r.stderr
    assert bad.read_text() == '{"bad": 1'
    r = _short(changed, tmp_path / "r3", 4, "--gains", str(tmp_path / "none.json"))
    assert r.returncode == 2 and "no such file" in r.stderr.splitlines()[-1], r.stderr

    cache = REPO / "runs" / "gains" / f"{stem}.json"
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_bytes(before)                      # a stale cache: another scenario's gains
    try:
        run_dir = tmp_path / "run"
        r = _short(changed, run_dir, 4)
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        assert "stale" in r.stderr, r.stderr
        new = json.loads(cache.read_text())["scenario"]["hash"]
        assert new == load_scenario(changed).hash
        # the run used the fresh file, and a second run reuses it without recomputing
        assert json.loads((run_dir / "gains.json").read_text())["scenario"]["hash"] == new
        r = _short(changed, tmp_path / "run2", 4)
        assert r.returncode == 0, r.stderr[-2000:]
        assert "gains" not in r.stderr, r.stderr
        # an earlier run directory is never written over: refused, one line, untouched
        kept = {f: f.stat().st_mtime_ns for f in run_dir.rglob("*") if f.is_file()}
        r = _short(changed, run_dir, 4)
        assert r.returncode == 2, r.stderr
        last = r.stderr.strip().splitlines()[-1]
        assert last.startswith(f"run_cluster.sh: --run-dir: {run_dir} already holds a run ("), last
        assert "--overwrite" in last and "pids" in last
        assert {f: f.stat().st_mtime_ns for f in run_dir.rglob("*") if f.is_file()} == kept
        # unless asked: --overwrite replaces it
        r = _short(changed, run_dir, 4, "--overwrite")
        assert r.returncode == 0, r.stderr[-2000:]
        assert (run_dir / "pids").stat().st_mtime_ns > kept[run_dir / "pids"]
    finally:
        cache.unlink(missing_ok=True)


def test_time_scale_auto_probes_the_transport_and_runs_at_its_scale(tmp_path):
    """--time-scale auto: agentd probe through a router configured as the run's (its
    own port, the run's certificates and access control), then the run at that scale."""
    run_dir = tmp_path / "run"
    r = _short_auto(run_dir)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-3000:]
    m = re.search(r"^time scale auto: ([0-9.]+) \(one hop p99 ([0-9.]+) ms wall, .*limits: max 20",
                  r.stdout, re.M)
    assert m, out[-2000:]
    scale = float(m.group(1))
    assert 1 <= scale <= 20 and float(m.group(2)) > 0
    env = dict(ln.split("=", 1) for ln in (run_dir / "run.env").read_text().splitlines())
    assert float(env["time_scale"]) == scale
    assert f"at time scale {m.group(1)} " in r.stdout
    probe = (run_dir / "logs" / "probe.log").read_text()
    assert re.search(r"^probe: (\d+) of \1 messages through the router", probe, re.M), probe
    assert "listening on tls/" in (run_dir / "logs" / "probe-router.log").read_text()
    assert not mentioning(str(run_dir))          # the probe's router is gone too


def _short_auto(run_dir):
    rp, gp, wp = ports(7)
    return subprocess.run(
        [str(RUN_CLUSTER), "--time-scale", "auto", "--duration", "20", "--no-compare",
         "--viewer", "none", "--run-dir", str(run_dir), "--router-port", str(rp),
         "--grpc-port", str(gp), "--web-port", str(wp)],
        cwd=REPO, capture_output=True, text=True, timeout=600)


def test_a_run_that_does_not_match_says_so_and_exits_3(tmp_path):
    """A tolerance no live run can meet: the last line says so, the summary carries the
    verdict, and the exit code (3) is not the start-up errors' (1, 2)."""
    rp, gp, wp = ports(5)

    def args(scale, run_dir):
        return ["--time-scale", f"{scale:g}", "--duration", "60", "--viewer", "none",
                "--tolerance", "0", "--run-dir", str(run_dir), "--router-port", str(rp),
                "--grpc-port", str(gp), "--web-port", str(wp)]

    # a host that did not keep up is named instead (exit 4): then once more at its scale
    rc, run_dir, out, _ = run_judged(args, tmp_path / "run", tmp_path / "run_cluster.out",
                                     duration=60.0)
    assert rc == 3, out[-3000:]
    last = out.strip().splitlines()[-1]
    assert last.startswith("live run does NOT match the prediction: worst relative difference"), last
    v = load_json(run_dir / "summary.json")["verdict"]
    assert v["match"] is False and v["tolerance"] == 0 and v["worst_relative"] > 0
    # a bad tolerance is a bad option
    r = subprocess.run([str(RUN_CLUSTER), "--tolerance", "x"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "--tolerance: expected a number >= 0" in r.stderr
