"""Helpers of the deploy tests: the repository, ports, process-group bookkeeping."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
RUN_CLUSTER = REPO / "deploy" / "run_cluster.sh"
SCENARIO = REPO / "deploy" / "scenarios" / "paper_a.toml"
BIN = Path(sys.executable).parent  # the venv under test (.venv, or the drift check's)


def ports(slot: int) -> tuple[int, int, int]:
    """Three loopback ports (router, Rerun gRPC, web) unlikely to clash with
    other tests or users: derived from the pid, one block of 3 per ``slot``."""
    base = 21000 + (os.getpid() % 1500) * 24 + 3 * slot
    return base, base + 1, base + 2


def read_pids(run_dir: Path) -> dict[str, int]:
    """``role -> pid`` from the run directory's ``pids`` file (run_cluster.sh)."""
    out = {}
    f = run_dir / "pids"
    if f.exists():
        for line in f.read_text().splitlines():
            role, pid, *_ = line.split()
            out[role] = int(pid)
    return out


def pgid_members(pgids: set[int]) -> list[tuple[int, str]]:
    """Live processes (pid, command) whose process group is one of ``pgids``."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        # pid (comm) state ppid pgrp ...: comm may hold spaces and parentheses
        rest = stat[stat.rfind(")") + 2:].split()
        state, pgrp = rest[0], int(rest[2])
        if pgrp in pgids and state != "Z":
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()[:120]
            except OSError:
                cmd = "?"
            found.append((int(d.name), cmd))
    return found


def mentioning(text: str) -> list[tuple[int, str]]:
    """Live processes (pid, command) whose command line contains ``text``."""
    found = []
    me = os.getpid()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == me:
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (d / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if text in cmd and state != "Z":
            found.append((int(d.name), cmd[:160]))
    return found


def wait_for(pred, timeout: float, what: str, step: float = 0.2):
    """Poll ``pred()`` until it returns a true value; fail with ``what``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def grep(path: Path, pattern: str) -> re.Match | None:
    try:
        return re.search(pattern, path.read_text(), re.M)
    except OSError:
        return None


def _terminal_signals() -> None:
    """In the child: SIGINT and SIGQUIT back to their defaults, as under a terminal.  A
    suite started as a background job of a non-interactive shell inherits both ignored,
    and bash cannot trap a signal that was ignored when it started."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGQUIT, signal.SIG_DFL)


def start_cluster(args: list[str], log: Path, env: dict | None = None) -> subprocess.Popen:
    """run_cluster.sh in its own session (so a test can signal it like a terminal would)."""
    fh = open(log, "w")
    p = subprocess.Popen([str(RUN_CLUSTER), *args], cwd=REPO, stdout=fh, stderr=subprocess.STDOUT,
                         stdin=subprocess.DEVNULL, start_new_session=True,
                         env={**os.environ, **(env or {})}, preexec_fn=_terminal_signals)
    fh.close()
    return p


def kill_leftovers(run_dir: Path, proc: subprocess.Popen | None = None) -> None:
    """Last resort after a failed test: nothing of the run may outlive it."""
    if proc is not None and proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()
    for pid in read_pids(run_dir).values():
        try:
            os.killpg(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass


def load_json(path: Path) -> dict:
    return json.loads(path.read_text())


#: Relative agreement of the live run's RMS errors with the simulation's in the
#: phases without disturbance ([0, 100) and [100, 200) of scenario (a)).  Both
#: run the same agent model on the same ticks (dt = time scale / tick rate);
#: the live run differs only by real message timing: publish and release
#: instants jittered by the host's scheduling (p99 tick lateness of tens to
#: hundreds of ms wall, i.e. up to seconds of scenario time at time scale 20,
#: on a loaded 2-core host), and a sample arriving a tick earlier or later.
#: Measured differences are 1-8 % (docs/deploy.md); 25 % leaves room for a
#: loaded CI host while a broken path (late start, lost links, wrong delays:
#: differences of 80 % and more) fails.
PHASE_RTOL = 0.25
#: Phase [100, 200): the residual of the transient, whose decay rate depends on
#: the effective delays; each ms of median tick lateness adds 20 ms of scenario
#: time to them at time scale 20.  Measured 2-8 % on a moderately loaded host,
#: 30-40 % with a median lateness of 4-7 ms (other work starving the agents).
PHASE1_RTOL = 0.6
#: The observers converge: the final observer error is below this (it starts at
#: |x0| = 1.8; the simulation ends near 0.005).
OBSERVER_FINAL = 0.05
#: In the disturbance phase [200, 400] the follower's own loop is pushed hardest
#: (10 and 20 rad/s disturbances, sampled at dt = 0.1 s at time scale 20), and
#: it is the phase most sensitive to the actuation delay, which a live run at
#: time scale s lengthens by s times the wall-clock latency of the path
#: agent -> router -> netem -> router -> agent (measured mean age 1.1-1.2 s
#: live against 0.6 s offline on a loaded host, beyond the certified bound
#: 0.9 s; docs/deploy.md).  The live tracking error there is larger (2-5x on
#: a moderately loaded host, up to ~80x when other work starves the agents);
#: the check is that it stays bounded (a divergence grows without limit and
#: ends non-finite), and that the observers, which the plant loop does not
#: feed, stay within a factor 2 of the prediction.
DISTURBED_FACTOR = 200.0
DISTURBED_OBSERVER_RTOL = 1.0


def check_against_simulation(live: dict, sim: dict) -> list[str]:
    """Every way the live summary fails to match the simulation's (empty: it matches)."""
    bad = []
    if live.get("duration", 0) < 0.98 * sim.get("duration", 0):
        bad.append(f"live run covers {live.get('duration')} s, simulation {sim.get('duration')} s")
    for i, s_ag in sim["agents"].items():
        l_ag = live["agents"].get(i)
        if l_ag is None or not l_ag["finite"]:
            bad.append(f"agent {i}: missing or not finite in the live run")
            continue
        if not (l_ag["final_observer"] or 1e9) < OBSERVER_FINAL:
            bad.append(f"agent {i}: final observer error {l_ag['final_observer']}")
        lp, sp = l_ag["phases"], s_ag["phases"]
        for k, rtol in ((0, PHASE_RTOL), (1, PHASE1_RTOL)):
            for key in ("rms_tracking", "rms_observer"):
                a, b = lp[k][key], sp[k][key]
                if a is None or abs(a - b) > rtol * b:
                    bad.append(f"agent {i} phase {k} {key}: live {a} vs simulation {b}")
        if not lp[1]["rms_tracking"] < 0.4 * lp[0]["rms_tracking"]:
            bad.append(f"agent {i}: tracking error not decaying before the disturbance "
                       f"({lp[0]['rms_tracking']} -> {lp[1]['rms_tracking']})")
        a, b = lp[2]["rms_tracking"], sp[2]["rms_tracking"]
        if a is None or a > DISTURBED_FACTOR * b:
            bad.append(f"agent {i} disturbance phase rms_tracking: live {a} vs simulation {b}")
        a, b = lp[2]["rms_observer"], sp[2]["rms_observer"]
        if a is None or abs(a - b) > DISTURBED_OBSERVER_RTOL * b:
            bad.append(f"agent {i} disturbance phase rms_observer: live {a} vs simulation {b}")
    return bad
