"""Helpers of the deploy tests: the repository, ports, process-group bookkeeping."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
RUN_CLUSTER = REPO / "deploy" / "run_cluster.sh"
SCENARIO = REPO / "deploy" / "scenarios" / "paper_a.toml"
BIN = REPO / ".venv" / "bin"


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


def start_cluster(args: list[str], log: Path, env: dict | None = None) -> subprocess.Popen:
    """run_cluster.sh in its own session (so a test can signal it like a terminal would)."""
    fh = open(log, "w")
    p = subprocess.Popen([str(RUN_CLUSTER), *args], cwd=REPO, stdout=fh, stderr=subprocess.STDOUT,
                         stdin=subprocess.DEVNULL, start_new_session=True,
                         env={**os.environ, **(env or {})})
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
