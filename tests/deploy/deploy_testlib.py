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

from mascore.logfmt import node_lines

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


def grep_log(path: Path, pattern: str) -> re.Match | None:
    """``pattern`` searched in what a process's log says, ``name: text`` per line
    (:func:`mascore.logfmt.node_lines`): only lines in the log format count, with their
    times and levels taken off (``^viewer: stopped``)."""
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return None
    return re.search(pattern, "\n".join(node_lines(text)), re.M)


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


#: The verdict's tolerance (run_cluster.sh --tolerance, default 5 %): the live run's RMS
#: errors against the simulation's, in every phase both runs reached.  The tests re-check
#: it from the two summaries, independently of deploy/verdict.py.
VERDICT_RTOL = 0.05
#: The observers converge: the final observer error is below this (it starts at
#: |x0| = 1.8; the simulation ends near 0.005).
OBSERVER_FINAL = 0.05
#: run_cluster.sh's exit code when the host did not keep up (agentd.verdict.EXIT_HOST).
EXIT_HOST = 4


def hold_scale_of(out: str) -> float | None:
    """The time scale a "host did not keep up" verdict proposes (None: none)."""
    lines = out.strip().splitlines()
    m = re.search(r"--time-scale ([0-9.]+) would hold", lines[-1]) if lines else None
    return float(m.group(1)) if m else None


def run_judged(args_at, run_dir: Path, log: Path, *, scale: float = 20.0,
               duration: float = 400.0, env: dict | None = None, overhead: float = 300.0,
               attempts: int = 3):
    """Run ``run_cluster.sh`` with ``args_at(scale, run_dir)`` and wait for its verdict.

    When the verdict is "the host did not keep up" (exit 4), the run is repeated at the
    time scale the verdict names, into ``<run_dir>-s<scale>``, up to ``attempts`` runs in
    all: a slower host is given the scale it holds, never a pass for a mismatch (exit 3 is
    returned as it is).  More than one repeat, because a hypervisor's steal comes and goes:
    a repeat at 13.6 met 12.6 % steal where the run at 20 had met none, and its verdict
    named 1.9.  Returns ``(rc, run_dir, out, scale)`` of the last run; every attempt is
    printed.
    """
    tries = 0
    while True:
        t0 = time.monotonic()
        p = start_cluster(args_at(scale, run_dir), log, env=env)
        try:
            rc = p.wait(timeout=overhead + 2.5 * duration / scale)
        finally:
            kill_leftovers(run_dir, p)
        out = log.read_text()
        last = out.strip().splitlines()[-1] if out.strip() else ""
        print(f"run at time scale {scale:g}: exit {rc} in {time.monotonic() - t0:.0f} s: {last}")
        hold = hold_scale_of(out) if rc == EXIT_HOST else None
        tries += 1
        if hold is None or hold >= scale or tries >= attempts:
            return rc, run_dir, out, scale
        scale = hold
        run_dir = run_dir.parent / f"{run_dir.name}-s{scale:g}"
        log = log.parent / f"{log.stem}-s{scale:g}{log.suffix}"


def check_against_simulation(live: dict, sim: dict, rtol: float = VERDICT_RTOL) -> list[str]:
    """Every way the live summary fails to match the simulation's (empty: it matches):
    the whole run covered, every follower finite, the observers converged, the tracking
    error decaying before the disturbance, and each phase's RMS errors within ``rtol``
    (``|a - b| / max(a, b)``, the verdict's rule) of the simulation's."""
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
        for k in range(len(sp)):
            for key in ("rms_tracking", "rms_observer"):
                a, b = lp[k][key], sp[k][key]
                if b is None:
                    continue
                if a is None or abs(a - b) > rtol * max(abs(a), abs(b)):
                    bad.append(f"agent {i} phase {k} {key}: live {a} vs simulation {b}")
        if not lp[1]["rms_tracking"] < 0.4 * lp[0]["rms_tracking"]:
            bad.append(f"agent {i}: tracking error not decaying before the disturbance "
                       f"({lp[0]['rms_tracking']} -> {lp[1]['rms_tracking']})")
    return bad
