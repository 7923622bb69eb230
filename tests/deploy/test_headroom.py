"""Headroom: the default paper run at time scale 1 beside a process that spins on a core.

The footprint budget (docs/agentd.md, "Footprint") leaves most of the 2-core
machine free; this test takes one core away for the whole run with a busy loop
and checks that the live run still matches its prediction (worst relative RMS
difference <= 5 %, the script's positive verdict).  It is the README's main
command at time scale 1, cut to its first 220 s of scenario: the transient, the
steady state and the disturbance's onset at t = 200, at the full run's rates
(the whole 400 s runs at higher time scales in test_run_cluster.py), so it
takes about 4 minutes.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from deploy_testlib import kill_leftovers, load_json, ports, start_cluster

pytestmark = [pytest.mark.multiprocess, pytest.mark.slow]

#: Scenario seconds: past the disturbance's start (t = 200), the last phase the run enters.
DURATION = 220


def _cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_default_run_with_a_core_taken_still_matches(tmp_path):
    # above normal priority (we are root in CI): the spinner takes its core even on a host
    # that other work loads as well, so the run has one core less whatever else runs
    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"],
                               preexec_fn=lambda: os.nice(-5) if os.geteuid() == 0 else None)
    run_dir = tmp_path / "run"
    rp, gp, wp = ports(6)
    log = tmp_path / "run_cluster.out"
    t0 = time.monotonic()
    try:
        p = start_cluster(["--duration", str(DURATION), "--viewer", "none", "--run-dir", str(run_dir),
                           "--router-port", str(rp), "--grpc-port", str(gp),
                           "--web-port", str(wp)], log)
        try:
            rc = p.wait(timeout=900)
        finally:
            kill_leftovers(run_dir, p)
        wall = time.monotonic() - t0
        spun = _cpu_seconds(spinner.pid)
    finally:
        spinner.kill()
        spinner.wait()
    out = log.read_text()
    # the spinner really took a core for the whole run
    assert spun >= 0.8 * wall, (spun, wall)
    assert rc == 0, out[-4000:]
    last = out.strip().splitlines()[-1]
    assert last.startswith("live run matches the prediction: "), last
    v = load_json(run_dir / "summary.json")["verdict"]
    assert v["match"] and v["worst_relative"] <= 0.05 and v["host_kept_up"], v
    assert load_json(run_dir / "summary.json")["duration"] >= DURATION - 5
    print(f"headroom: {last}; spinner {spun:.0f} s of CPU in {wall:.0f} s")
