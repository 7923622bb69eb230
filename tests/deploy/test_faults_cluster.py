"""Faults in real runs of deploy/run_cluster.sh: kill -9 of each kind of process, a partition.

Each test runs the paper's scenario (a) at time scale 20 with a ``[[faults]]``
schedule appended; the kill times are drawn from a seeded generator (printed).
Real processes, real Zenoh sessions over loopback, real SIGKILLs: the
supervisor restarts the killed process per its policy, an agent restores its
checkpoint, and the run completes.
"""

from __future__ import annotations

import random
import re
from pathlib import Path

import pytest

from deploy_testlib import (SCENARIO, grep_log, kill_leftovers, load_json, mentioning,
                            pgid_members, ports, read_pids, run_judged, start_cluster)

pytestmark = [pytest.mark.multiprocess, pytest.mark.slow]

#: The seed of the kill times (change it to explore; every run prints its times).
SEED = 20261216
#: Final phase: the live run with a follower killed against the simulation of the same outage.
FINAL_RTOL = 0.10


def _scenario(tmp_path: Path, faults: str, name: str = "faults.toml") -> Path:
    p = tmp_path / name
    p.write_text(SCENARIO.read_text() + "\n" + faults)
    return p


def _run(tmp_path: Path, scenario: Path, slot: int, env: dict | None = None,
         extra: tuple[str, ...] = (), judged: bool = True):
    """The run at time scale 20; judged (the default): repeated once at the scale the
    verdict names when the host did not keep up (deploy_testlib.run_judged)."""
    rp, gp, wp = ports(slot)

    def args(scale, run_dir):
        return [str(scenario), "--time-scale", f"{scale:g}", "--viewer", "none",
                "--run-dir", str(run_dir), "--router-port", str(rp),
                "--grpc-port", str(gp), "--web-port", str(wp), *extra]

    if judged:
        rc, run_dir, out, _ = run_judged(args, tmp_path / "run", tmp_path / "run_cluster.out",
                                         env=env)
        return rc, run_dir, out
    run_dir, log = tmp_path / "run", tmp_path / "run_cluster.out"
    p = start_cluster(args(20.0, run_dir), log, env=env)
    try:
        rc = p.wait(timeout=600)
    finally:
        kill_leftovers(run_dir, p)
    return rc, run_dir, log.read_text()


def _matched(rc: int, out: str) -> None:
    """The run matched its prediction: exit 0 and the verdict's line (never exit 3)."""
    assert rc == 0, out[-4000:]
    assert out.strip().splitlines()[-1].startswith("live run matches the prediction: "), \
        out[-1500:]


def _assert_nothing_orphaned(run_dir: Path) -> None:
    pids = []
    for line in (run_dir / "pids").read_text().splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[1].isdigit():
            pids.append(int(parts[1]))
    left = pgid_members(set(pids))
    assert not left, f"processes outlived run_cluster.sh: {left}"
    assert not mentioning(str(run_dir)), mentioning(str(run_dir))


def _events(run_dir: Path) -> list[dict]:
    import json

    return [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]


def _fault(summary: dict, index: int) -> dict:
    recs = [f for f in summary["faults"] if f["index"] == index]
    assert recs, summary["faults"]
    return recs[0]


def test_killed_follower_leader_and_netem_come_back_and_the_run_matches_its_outages(tmp_path):
    """The default layout: netem is the run's router, so its kill is the router's too."""
    rnd = random.Random(SEED)
    t_follower = round(rnd.uniform(40.0, 90.0), 1)
    t_leader = round(rnd.uniform(100.0, 130.0), 1)
    t_netem = round(rnd.uniform(140.0, 165.0), 1)
    print(f"kill agent3 at t={t_follower}, agent0 at t={t_leader}, netem at t={t_netem} "
          f"(seed {SEED})")
    scn = _scenario(tmp_path, f"""
[[faults]]
kind = "kill"
target = "agent3"
at = {t_follower}

[[faults]]
kind = "kill"
target = "agent0"
at = {t_leader}

[[faults]]
kind = "kill"
target = "netem"
at = {t_netem}
""")
    rc, run_dir, out = _run(tmp_path, scn, 0)
    _matched(rc, out)
    _assert_nothing_orphaned(run_dir)
    ev = _events(run_dir)
    for role in ("agent3", "agent0"):
        kinds = [e["event"] for e in ev if e["role"] == role]
        assert "fault" in kinds and "restart" in kinds and "back" in kinds, (role, kinds)
        exits = [e for e in ev if e["role"] == role and e["event"] == "exit"]
        assert exits[0]["how"] == "signal KILL", exits
    for role in ("agent3", "agent0"):
        assert grep_log(run_dir / "logs" / f"{role}.log",
                        r"^agent \d+: restored checkpoint t=[0-9.]+ \(scenario s\), rejoined at "
                        r"t=[0-9.]+"), role
    executed = load_json(run_dir / "faults.json")
    assert [e["target"] for e in executed] == ["agent3", "agent0", "netem"]
    assert executed[2]["hosts"] == ["netem", "router"], executed
    assert executed[2]["at"] < executed[2]["router_back"] <= executed[2]["back"], executed
    assert not [e for e in ev if e["event"] == "exit" and e["role"] not in ("agent3", "agent0",
                                                                            "netem")
                and e.get("how") != "code 0"], ev
    for e in executed:
        assert e["back"] is not None and e["back"] > e["at"], executed

    live = load_json(run_dir / "summary.json")
    sim = load_json(run_dir / "simulation" / "paper-a.summary.json")
    for k in (0, 1, 2):
        f, g = _fault(live, k), _fault(sim, k)
        assert f["duration"] is not None and f["duration"] > 0, f
        # each outage re-converges as its prediction (the simulation of the measured
        # outage) says: a netem that takes longer to restart on a slower host comes back
        # after t = 200, into the disturbance (10-20 rad/s), where neither run returns to
        # the level before the kill; the follower and the leader always do
        for which in ("tracking", "observer"):
            assert f[which]["reconverged"] == g[which]["reconverged"], (which, f, g)
            # bounded by the prediction, as the partition's (a maximum is noisier than the
            # RMS the verdict judges: 0.45 live against 0.50 predicted seen under a CPU thief)
            assert f[which]["peak"] <= 1.25 * g[which]["peak"] + 1e-4, (which, f, g)
        if k < 2:
            assert f["tracking"]["reconverged"] and f["observer"]["reconverged"], f
        print(f"{f['label']}: outage {f['duration']:.1f} s; tracking level "
              f"{f['tracking']['pre_level']:.3g}, peak {f['tracking']['peak']:.3g} live / "
              f"{g['tracking']['peak']:.3g} simulated, re-converged "
              f"{f['tracking']['reconvergence_time']} / "
              f"{g['tracking']['reconvergence_time']} s after")
    # the prediction took the measured outages
    for k, e in enumerate(executed):
        assert _fault(sim, k)["start"] == pytest.approx(e["at"]), (_fault(sim, k), e)
        assert _fault(sim, k)["stop"] == pytest.approx(e["back"]), (_fault(sim, k), e)
    # final phase: within 10 % of the simulation of the same outages
    for i, s_ag in sim["agents"].items():
        a, b = live["agents"][i]["phases"][-1], s_ag["phases"][-1]
        for key in ("rms_tracking", "rms_observer"):
            assert abs(a[key] - b[key]) <= FINAL_RTOL * b[key], (i, key, a[key], b[key])
    # the leader's outage: the followers kept predicting e^{A0 age} x0(t_s), exact for the
    # leader's motion, so their observer errors did not grow while it was away
    lead = _fault(live, 1)
    assert lead["observer"]["peak"] <= 3.0 * lead["observer"]["pre_level"] + 1e-3, lead


def test_killed_netem_and_router_come_back_and_sessions_reconnect(tmp_path):
    rnd = random.Random(SEED + 1)
    # before the disturbance: with it (10-20 rad/s, from t = 200) every plant integrates it
    # open loop while its input is held, and a second more or less of outage changes the
    # phase RMS by tens of percent
    t_netem = round(rnd.uniform(40.0, 90.0), 1)
    t_router = round(rnd.uniform(110.0, 180.0), 1)
    print(f"kill netem at t={t_netem}, router at t={t_router} (seed {SEED + 1})")
    scn = _scenario(tmp_path, f"""
[[faults]]
kind = "kill"
target = "netem"
at = {t_netem}

[[faults]]
kind = "kill"
target = "router"
at = {t_router}
""")
    rc, run_dir, out = _run(tmp_path, scn, 1, env={"MAS_SEPARATE_ROUTER": "1"})
    _matched(rc, out)
    _assert_nothing_orphaned(run_dir)
    ev = _events(run_dir)
    for role in ("netem", "router"):
        kinds = [e["event"] for e in ev if e["role"] == role]
        assert "fault" in kinds and "restart" in kinds and "back" in kinds, (role, kinds)
    # no agent exited: every session rode through the router's absence
    assert not [e for e in ev if e["event"] == "exit" and e["role"].startswith("agent")
                and e.get("how") != "code 0"], ev
    live = load_json(run_dir / "summary.json")
    netem = live["counters"]["netem"]
    assert netem.get("restarts", 0) >= 1, netem
    assert netem.get("lost_in_restart", 0) > 0, netem
    sim = load_json(run_dir / "simulation" / "paper-a.summary.json")
    for k in (0, 1):
        f, g = _fault(live, k), _fault(sim, k)
        # as predicted for the measured outage (a return after t = 200 meets the
        # disturbance, where neither run returns to the level before the kill)
        assert f["tracking"]["reconverged"] == g["tracking"]["reconverged"], (f, g)
        assert k == 1 or f["tracking"]["reconverged"], f
        print(f"{f['label']}: outage {f['duration']:.1f} s; tracking level "
              f"{f['tracking']['pre_level']:.3g}, peak {f['tracking']['peak']:.3g}, "
              f"re-converged {f['tracking']['reconvergence_time']} s after")


def test_partition_of_3_and_4_from_2_stays_bounded_and_reconverges_as_simulated(tmp_path):
    scn = _scenario(tmp_path, """
[[faults]]
kind = "partition"
agents = [3, 4]
others = [2]
start = 120.0
stop = 150.0
""")
    rc, run_dir, out = _run(tmp_path, scn, 2)
    _matched(rc, out)
    live = load_json(run_dir / "summary.json")
    sim = load_json(run_dir / "simulation" / "paper-a.summary.json")
    f_live, f_sim = _fault(live, 0), _fault(sim, 0)
    assert f_live["duration"] == pytest.approx(30.0)
    for which in ("observer", "tracking"):
        lv, sv = f_live[which], f_sim[which]
        assert lv["reconverged"] and sv["reconverged"], (which, lv, sv)
        # bounded by the prediction: the live peak within 25 % of the simulated one
        assert lv["peak"] <= 1.25 * sv["peak"] + 1e-4, (which, lv, sv)
        assert abs(lv["reconvergence_time"] - sv["reconvergence_time"]) <= \
            max(5.0, 0.3 * sv["reconvergence_time"]), (which, lv, sv)
        print(f"partition {which}: peak {lv['peak']:.3g} live / {sv['peak']:.3g} simulated; "
              f"re-converged {lv['reconvergence_time']:.1f} / {sv['reconvergence_time']:.1f} s")
    print(out.strip().splitlines()[-1])


def test_restart_never_stops_the_run_when_an_agent_dies(tmp_path):
    """--restart never: the first death ends the run (exit 1, the reason named)."""
    scn = _scenario(tmp_path, """
[[faults]]
kind = "kill"
target = "agent2"
at = 30.0
""")
    rc, run_dir, out = _run(tmp_path, scn, 3, extra=("--restart", "never", "--no-compare"),
                            judged=False)
    assert rc == 1, out[-3000:]
    assert re.search(r"agent2 .*exited with signal KILL \(restart policy never\)", out), out[-3000:]
    _assert_nothing_orphaned(run_dir)
    assert read_pids(run_dir)
