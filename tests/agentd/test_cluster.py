"""The whole loop with real processes over real Zenoh on loopback.

A router (``agentd router``), ``netem run`` (every link delayed by the paper's
profiles), the leader and the paper's four followers (``agentd run``, gains from
``design gains``: Algorithm 1, certified) and the monitor (``agentd monitor``),
at time scale 20 for 200 scenario seconds (10 s of wall clock).

What "settling" means here, from the paper's dynamics: for leader (a) the
leader's state converges (x2 = x2(0) e^{-t}), so the disturbance of the error
dynamics (chap_7_x_tilde_Z1), varpi = -B K2 xi_tilde(t - tau_u) - B U (x0(t)
- x0(t - tau_u)) with no v_i before t = 200, vanishes as the observer error
does (Lemma 1, exponentially); the LKF bound (chap_7_error1) then makes the
tracking error decay at least like e^{-delta t}, delta = 0.1, once varpi is
small.  With 6 s communication delays the observer needs tens of seconds,
so the check is phase-wise: the RMS tracking error over [100, 200) must be
at most half of that over [0, 100) for every follower, and the error at
t = 200 below 0.35 (from about 1.2 at t = 0).  The offline simulation of the
same scenario, gains, tick rate and time scale (same model code, virtual
time, netem's scheduler) is the sharper reference: each follower's phase RMS
must agree with it within 5 % + 0.01 (about 1 % is typical).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from agentd_testlib import PAPER_A, stop_all
from agentd.summary import validate_summary
from design.gains import load_gains
from scenario import load_scenario

BIN = Path(sys.executable).parent
SCALE = 20.0
DURATION = 200.0
# At time scale 20 a wall-clock millisecond is 20 ms of scenario time: agents and netem run
# under SCHED_FIFO (where permitted; otherwise they say so and run normally) so that a
# loaded host does not turn into delay errors.
RT = ["--rt-priority", "10"]


def _start_delay() -> float:
    """Wall seconds from launching netem to the epoch: one process importing numpy,
    scipy and zenoh, opening its session and subscribing while the others wait; the
    import is measured here, times 5 (at least 4 s)."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import netem.proxy, netem.cli, zenoh"], check=True,
                   env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
    return max(4.0, 5.0 * (time.perf_counter() - t0))


def _port() -> int:
    return 21000 + (os.getpid() * 13) % 19000


def _start(args, log: Path):
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    f = open(log, "w")
    return subprocess.Popen(args, stdout=f, stderr=subprocess.STDOUT, env=env, text=True), f


def _wait_line(path: Path, needle: str, timeout: float, proc) -> bool:
    end = time.time() + timeout
    while time.time() < end:
        if needle in path.read_text():
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.05)
    return False


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cluster")
    scn = load_scenario(PAPER_A)
    gains = tmp / "gains.json"
    d = subprocess.run([str(BIN / "design"), "gains", str(PAPER_A), "-o", str(gains)],
                       capture_output=True, text=True, timeout=300)
    assert d.returncode == 0, d.stdout + d.stderr
    ep = f"tcp/127.0.0.1:{_port()}"
    run = f"c{os.getpid()}"
    procs = {}
    files = []
    try:
        chrt = ["chrt", "-f", RT[1]] if shutil.which("chrt") and os.geteuid() == 0 else []
        p, f = _start([*chrt, str(BIN / "agentd"), "router", "--listen", ep], tmp / "router.log")
        procs["router"] = p
        files.append(f)
        assert _wait_line(tmp / "router.log", "listening", 20, p), (tmp / "router.log").read_text()
        # Start barrier: monitor and agents import, load, connect and subscribe, then wait
        # for the epoch file; netem starts last (alone, so quickly) with the epoch that the
        # file then announces.  Nobody starts late however loaded the host is.
        epoch_file = tmp / "epoch"
        net = ["--run-id", run, "--time-scale", str(SCALE), "--connect", ep]
        common = [*net, "--epoch-file", str(epoch_file), "--duration", str(DURATION)]
        p, f = _start([str(BIN / "agentd"), "monitor", str(PAPER_A), *common,
                       "--summary", str(tmp / "summary.json")], tmp / "monitor.log")
        procs["monitor"] = p
        files.append(f)
        for i in (0, *scn.ids):
            p, f = _start([str(BIN / "agentd"), "run", str(PAPER_A), "--agent", str(i),
                           "--gains", str(gains), *common, "--stats", str(tmp / f"stats{i}.json"),
                           *RT],
                          tmp / f"agent{i}.log")
            procs[f"agent{i}"] = p
            files.append(f)
        for name in ("monitor", *(f"agent{i}" for i in (0, *scn.ids))):
            assert _wait_line(tmp / f"{name}.log", "waiting for the epoch", 120, procs[name]), \
                (tmp / f"{name}.log").read_text()
        epoch = time.time_ns() + int(_start_delay() * 1e9)
        # netem runs until SIGTERM (its --duration is wall seconds)
        p, f = _start([str(BIN / "netem"), "run", str(PAPER_A), *net, "--epoch-ns", str(epoch),
                       *RT], tmp / "netem.log")
        procs["netem"] = p
        files.append(f)
        tmp_epoch = tmp / "epoch.tmp"
        tmp_epoch.write_text(f"{epoch}\n")
        os.replace(tmp_epoch, epoch_file)
        assert _wait_line(tmp / "netem.log", "netem: scenario", 60, p), (tmp / "netem.log").read_text()
        assert time.time_ns() < epoch, "netem was not up before the epoch"
        wall_end = epoch / 1e9 + DURATION / SCALE + 30
        for name in ("monitor", *(f"agent{i}" for i in (0, *scn.ids))):
            p = procs[name]
            p.wait(timeout=max(1.0, wall_end - time.time()))
        procs["netem"].terminate()
        procs["netem"].wait(timeout=15)
        codes = {name: p.returncode for name, p in procs.items() if name != "router"}
    finally:
        stop_all(procs.values())
        for f in files:
            f.close()
    logs = {f.name: f.read_text() for f in tmp.glob("*.log")}
    return {"dir": tmp, "codes": codes, "logs": logs, "scn": scn, "gains": gains}


pytestmark = [pytest.mark.multiprocess, pytest.mark.slow]


def test_every_process_exits_cleanly(cluster):
    bad = {k: v for k, v in cluster["codes"].items() if v != 0}
    assert not bad, {k: cluster["logs"].get(f"{k}.log", "")[-2000:] for k in bad}


def test_agents_kept_time_and_nothing_was_rejected(cluster):
    for i in (0, *cluster["scn"].ids):
        s = json.loads((cluster["dir"] / f"stats{i}.json").read_text())
        assert s["scenario_time"] == pytest.approx(DURATION, abs=0.2)
        assert s["catch_up_ticks"] == 0, f"agent {i} started after the epoch"
        assert s["wire"]["total_rejected"] == 0, s["wire"]
        # Timing quality is measured by bench/bench_agentd.py, not gated here (2 shared
        # cores, 8 processes of this test and whatever else runs); what must hold is that
        # every tick ran and the loop never fell behind for good (absolute deadlines).
        assert s["ticks"] == int(DURATION / (SCALE / 200.0)), s
        # a guard against a loop stuck behind its deadlines, not a timing budget: a median
        # 10 ticks late (the budget itself, p99 <= 2 ms, is bench_scale's, beside its floor)
        assert s["lateness_ms"]["p50"] < 50.0, s["lateness_ms"]
        if i:
            links = dict(s["wire"]["links"])
            bundle = links.pop("bundle")          # netem's bundles: split without a loss
            assert not any(bundle["rejected"].values()) and bundle["accepted"] == 0, bundle
            assert set(links) == ({f"obs_{j}" for j, _ in cluster["scn"].in_neighbors(i)}
                                  | {f"act_{i}"})
            # every in-link delivered after its first delay: a sample on every grid
            # instant at which the due one changes, i.e. at the rate 1 - d tau / dt,
            # which is at least 1/2 on these links (tau = 6 + 5 sin 0.1 t: 0.5)
            for name, c in links.items():
                assert c["accepted"] > 0.4 * (DURATION - 12.0) / (SCALE / 100.0), (name, c)


def test_summary_carries_the_agents_counters(cluster):
    s = json.loads((cluster["dir"] / "summary.json").read_text())
    ctr = s["counters"]["agents"]
    assert set(ctr) == {str(i) for i in (0, *cluster["scn"].ids)}
    # every agent's liveliness token: up before the epoch, and only once
    alive = s["counters"]["alive"]
    assert set(alive) == set(ctr)
    assert all(a["joins"] == 1 and a["joined"] <= 0.0 for a in alive.values()), alive
    for i, c in ctr.items():
        # reported about once a wall second: the last report is within 2 s of the end
        assert c["t"] > DURATION - 2 * SCALE and c["ticks"] > 0, (i, c)
        assert c["rejected"] == 0, (i, c)
        if i != "0":
            assert c["accepted"] > 0, (i, c)


def test_netem_forwarded_everything_from_the_start(cluster):
    s = json.loads((cluster["dir"] / "summary.json").read_text())
    (snap,) = s["counters"]["netem"]["shards"].values()
    t = min(snap["t"], DURATION)
    period = SCALE / 100.0                           # publication period, scenario s
    for name, ln in snap["links"].items():
        # netem subscribed before the epoch (a late start misses the first seconds); Zenoh
        # drops the odd message under load (CongestionControl.DROP: a real-time stream
        # prefers a lost sample to a late one), none is rejected
        assert ln["in"] >= 0.95 * t / period - 2, (name, t, ln["in"])
        assert ln["malformed"] == 0 and ln["dropped_overflow"] == 0, (name, ln)


def test_tracking_error_settles(cluster):
    s = validate_summary(json.loads((cluster["dir"] / "summary.json").read_text()))
    assert s["source"] == "live"
    for i in map(str, cluster["scn"].ids):
        a = s["agents"][i]
        ph = a["phases"]
        assert ph[0]["samples"] > 400 and ph[1]["samples"] > 400, a
        assert ph[1]["rms_tracking"] <= 0.5 * ph[0]["rms_tracking"], (i, ph)
        assert a["final_tracking"] < 0.35, (i, a["final_tracking"])
        assert ph[1]["rms_observer"] <= 0.5 * ph[0]["rms_observer"], (i, ph)


def test_measured_delays_match_the_profiles(cluster):
    s = json.loads((cluster["dir"] / "summary.json").read_text())
    ex = s["counters"]["delay_excess"]
    assert set(ex) == {ln.name for ln in cluster["scn"].links}
    for name, e in ex.items():
        if name == "obs/2/4":
            # t - tau(t) moves by up to 8 P per period P here: the excess against the
            # last grid instant is meaningless for a delivery that arrives after the
            # tick; tests/netem/test_zenoh_integration.py checks this link's age
            continue
        # a sample is never used before netem's release time (up to the release error,
        # here a few wall ms = a few 0.01 s of scenario time).  The excess is taken against
        # the last grid instant g; a delivery that missed its tick leaves the agent holding
        # the sample of an earlier instant g', whose excess is lower by up to
        # (g - g') (max d tau/dt - 1) where tau rises faster than time: g - g' is at most
        # the longest wait the receiver measured (its stats) plus a period.
        kind, src, dst = name.split("/")
        st = json.loads((cluster["dir"] / f"stats{dst}.json").read_text())
        waited = st["deliveries"]["links"][f"{kind}_{src}"]["max_added_s"]
        prof = next(ln.profile for ln in cluster["scn"].links if ln.name == name)
        t = np.linspace(0.0, DURATION, 20001)
        rate = float(np.max(np.diff([prof.tau(x) for x in t]) / np.diff(t)))
        bound = 0.1 + (waited + SCALE / 100.0) * max(0.0, rate - 1.0)
        assert e["min"] > -bound, (name, e, waited, rate)
        # paper semantics: the delivered sample is at most one publication period P older
        # than g - tau(g), and a delivery at g reaches the agent after its tick at g (one
        # more P), up to the release error (a few wall ms, times the time scale)
        assert e["mean"] < 2 * SCALE * 0.01 + 0.2, (name, e)


def test_live_run_matches_the_offline_simulation(cluster):
    from agentd.simulate import config_from_scenario, simulate

    scn = cluster["scn"]
    g = load_gains(cluster["gains"], scn)
    res = simulate(scn, g, config_from_scenario(scn, duration=DURATION, time_scale=SCALE))
    sim = res.summary
    live = json.loads((cluster["dir"] / "summary.json").read_text())
    for i in map(str, scn.ids):
        for p_live, p_sim in zip(live["agents"][i]["phases"][:2], sim["agents"][i]["phases"][:2]):
            for key in ("rms_tracking", "rms_observer"):
                a, b = p_live[key], p_sim[key]
                assert abs(a - b) <= 0.05 * b + 0.01, (i, key, p_live["start"], a, b)
