"""Faults nobody planned, in real runs: kill -9 and SIGSTOP from outside, at times the
scenario does not announce.

The supervisor (agentd launch) sees each crash, and its watchdog each hang (a process
whose main loop stopped beating), kills what hangs, restarts it per its policy, puts
every outage into faults.json, and the offline prediction replays them: the run must
end ``live run matches the prediction`` (exit 0) with each fault named in the verdict.
The chaos times are drawn from a seeded generator (printed); the outages of netem and
the router fall before the disturbance phase [200, 400), as in test_faults_cluster.py: in
it, the followers' errors grow to 50-130 during a 20-40 s cut of every link, and the
prediction's RMS is then too sensitive to the outage's exact timing for a 5 % verdict
(docs/faults.md, "Every fault in the prediction").  Real processes, real Zenoh sessions
over loopback, real signals.
"""

from __future__ import annotations

import json
import os
import random
import signal
import threading
import time
from pathlib import Path

import pytest

from deploy_testlib import (EXIT_HOST, SCENARIO, hold_scale_of, kill_leftovers, mentioning,
                            pgid_members, ports, start_cluster)

pytestmark = [pytest.mark.multiprocess, pytest.mark.slow]

SEED = 20261221
#: The watchdog's budget: a SIGSTOPped process is detected within watchdog + 0.5 s.
WATCHDOG = 1.0


def _pid_of(run_dir: Path, role: str) -> int | None:
    pid = None
    try:
        for line in (run_dir / "pids").read_text().splitlines():
            parts = line.split()
            if len(parts) >= 2 and parts[0] == role:
                pid = int(parts[1])          # the newest start of the role
    except OSError:
        return None
    return pid


def _epoch(run_dir: Path) -> int | None:
    try:
        for line in (run_dir / "run.env").read_text().splitlines():
            if line.startswith("epoch_ns="):
                return int(line.split("=", 1)[1])
    except (OSError, ValueError):
        return None
    return None


class Chaos(threading.Thread):
    """Sends ``(t, role, signal)`` at scenario time t, from outside the run."""

    def __init__(self, run_dir: Path, scale: float, actions) -> None:
        super().__init__(daemon=True)
        self.run_dir, self.scale, self.actions = run_dir, scale, sorted(actions)
        self.sent: list[tuple[float, str, int, int, int]] = []   # (t, role, sig, pid, wall_ns)
        self.stop = threading.Event()

    def run(self) -> None:
        epoch = None
        while epoch is None and not self.stop.wait(0.05):
            epoch = _epoch(self.run_dir)
        for t, role, sig in self.actions:
            due = epoch + t / self.scale * 1e9
            while time.time_ns() < due:
                if self.stop.wait(min(0.01, max(0.0, (due - time.time_ns()) * 1e-9))):
                    return
            pid = _pid_of(self.run_dir, role)
            if pid is None:
                continue
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                continue
            self.sent.append((t, role, int(sig), pid, time.time_ns()))


#: The chaos runs' time scale.  At 20, a restart's 1.5-2 s of wall clock is a 30-40 s cut of
#: every link in scenario time; the followers' errors grow to 15 and more, and the verdict's
#: 5 % on the next phase's RMS then measures the prediction's sensitivity to tens of
#: milliseconds of restart timing (8.7 % once, for a 43 s netem outage whose tail reached
#: into the disturbance phase) rather than its model of the faults.  At 10 the same restarts
#: are half as long in scenario time.
SCALE = 10.0


def _run(tmp_path: Path, slot: int, actions, *, scale: float = SCALE, duration: float = 400.0,
         env: dict | None = None, attempts: int = 3, faults: str = ""):
    """The run with its chaos (and the scheduled ``faults``, TOML appended to the scenario);
    repeated at the time scale a "host did not keep up" verdict names (exit 4), as
    deploy_testlib.run_judged does."""
    rp, gp, wp = ports(slot)
    scenario = SCENARIO
    if faults:
        scenario = tmp_path / "faults.toml"
        scenario.write_text(SCENARIO.read_text() + "\n" + faults)
    for k in range(attempts):
        run_dir = tmp_path / f"run{k}"
        log = tmp_path / f"run{k}.out"
        args = [str(scenario), "--time-scale", f"{scale:g}", "--duration", f"{duration:g}",
                "--viewer", "none", "--run-dir", str(run_dir), "--router-port", str(rp),
                "--grpc-port", str(gp), "--web-port", str(wp), "--watchdog", f"{WATCHDOG:g}"]
        p = start_cluster(args, log, env=env)
        chaos = Chaos(run_dir, scale, actions)
        chaos.start()
        try:
            rc = p.wait(timeout=300 + 2.5 * duration / scale)
        finally:
            chaos.stop.set()
            kill_leftovers(run_dir, p)
        out = log.read_text()
        print(f"run at time scale {scale:g}: exit {rc}: {out.strip().splitlines()[-1:]}")
        hold = hold_scale_of(out) if rc == EXIT_HOST else None
        if hold is None or hold >= scale:
            break
        scale = hold
    return rc, run_dir, out, chaos


def _events(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]


def _check(rc, run_dir: Path, out: str, chaos: Chaos, expect, planned: int = 0) -> list[dict]:
    """Exit 0 with the verdict naming every fault; each in faults.json with its return; no
    process left behind; every SIGSTOP detected within the watchdog's budget."""
    assert rc == 0, out[-5000:]
    last = out.strip().splitlines()[-1]
    assert last.startswith("live run matches the prediction: "), out[-2000:]
    assert len(chaos.sent) == len(expect), chaos.sent
    faults = json.loads((run_dir / "faults.json").read_text())
    unplanned = [f for f in faults if f["index"] is None]
    assert [(f["target"], f["cause"]) for f in unplanned] == expect, faults
    ev = _events(run_dir)
    for (t, role, sig, pid, wall), f in zip(chaos.sent, unplanned):
        assert f["back"] is not None and f["back"] > f["at"], f
        assert abs(f["at"] - t) < 0.05 * SCALE + 1.0, (t, f)
        word = "crashed" if f["cause"] == "crash" else "hung"
        assert f"{role} {word} at t={f['at']:.1f}, back at t={f['back']:.1f} (in the prediction)" \
            in last, last
        if sig == signal.SIGSTOP:
            hung = [e for e in ev if e["event"] == "hung" and e["role"] == role and e["pid"] == pid]
            assert hung, ev
            detect = (hung[0]["wall_ns"] - wall) * 1e-9
            print(f"{role} SIGSTOPped: detected after {detect:.2f} s of wall clock")
            assert detect <= WATCHDOG + 0.5, detect
    summary = json.loads((run_dir / "summary.json").read_text())
    labels = [f["label"] for f in summary["faults"]]
    assert len(labels) == len(expect) + planned, labels
    pids = {int(line.split()[1]) for line in (run_dir / "pids").read_text().splitlines()}
    assert not pgid_members(pids), pgid_members(pids)
    assert not mentioning(str(run_dir)), mentioning(str(run_dir))
    return unplanned


def test_kill9_and_sigstop_of_agents_and_netem_in_the_prediction(tmp_path):
    """The default layout (netem is the run's router): a follower killed, another
    SIGSTOPped and never continued, the leader killed, netem killed."""
    rnd = random.Random(SEED)
    acts = [(round(rnd.uniform(45, 70), 1), "agent2", signal.SIGKILL),
            (round(rnd.uniform(95, 115), 1), "agent3", signal.SIGSTOP),
            (round(rnd.uniform(140, 160), 1), "netem", signal.SIGKILL),
            (round(rnd.uniform(220, 240), 1), "agent0", signal.SIGKILL)]
    print(f"chaos (seed {SEED}): {acts}")
    rc, run_dir, out, chaos = _run(tmp_path, 0, acts)
    _check(rc, run_dir, out, chaos, [("agent2", "crash"), ("agent3", "hang"),
                                     ("netem", "crash"), ("agent0", "crash")])


def test_kill9_of_the_router_and_sigstop_of_netem_in_the_prediction(tmp_path):
    """A separate router (MAS_SEPARATE_ROUTER=1): the router killed; netem SIGSTOPped; and
    the scenario's own ``hang`` of a follower (SIGSTOP by the supervisor, resolved by its
    watchdog)."""
    rnd = random.Random(SEED + 1)
    acts = [(round(rnd.uniform(90, 120), 1), "router", signal.SIGKILL),
            (round(rnd.uniform(150, 180), 1), "netem", signal.SIGSTOP)]
    print(f"chaos (seed {SEED + 1}): {acts}")
    rc, run_dir, out, chaos = _run(tmp_path, 1, acts, env={"MAS_SEPARATE_ROUTER": "1"},
                                   faults='[[faults]]\nkind = "hang"\ntarget = "agent4"\n'
                                          'at = 60.0\n')
    _check(rc, run_dir, out, chaos, [("router", "crash"), ("netem", "hang")], planned=1)
    ev = _events(run_dir)
    stop = [e for e in ev if e["event"] == "fault" and e["role"] == "agent4"]
    hung = [e for e in ev if e["event"] == "hung" and e["role"] == "agent4"]
    assert stop and stop[0]["kind"] == "hang" and hung, ev
    detect = (hung[0]["wall_ns"] - stop[0]["wall_ns"]) * 1e-9
    print(f"agent4's scheduled hang: detected after {detect:.2f} s of wall clock")
    assert detect <= WATCHDOG + 0.5, detect
    rec = [f for f in json.loads((run_dir / "faults.json").read_text()) if f["index"] == 0]
    assert rec and rec[0]["back"] is not None and rec[0]["restored"] <= rec[0]["at"], rec


def test_sigstop_of_a_follower_at_time_scale_1(tmp_path):
    """Real time: a follower SIGSTOPped at an unannounced time, killed by the watchdog,
    restored from its checkpoint, in the prediction."""
    t = round(random.Random(SEED + 2).uniform(25, 35), 1)
    rc, run_dir, out, chaos = _run(tmp_path, 2, [(t, "agent1", signal.SIGSTOP)], scale=1.0,
                                   duration=60.0, attempts=1)
    _check(rc, run_dir, out, chaos, [("agent1", "hang")])
