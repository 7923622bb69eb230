"""A real ``agentd router --status F``: its phase and heartbeat as a supervisor reads them
(mascore.status), and a SIGSTOP that stops the heartbeat until SIGCONT."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mascore.logfmt import node_lines
from mascore.status import read_beat, read_status

AGENTD = str(Path(sys.executable).with_name("agentd"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(what: str, cond, proc, timeout: float):
    """``cond()`` once it is truthy; fails after ``timeout`` s or when ``proc`` exits first."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = cond()
        if got:
            return got
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"{what}: the process exited {proc.returncode}\n{out}\n{err}")
        time.sleep(0.02)
    pytest.fail(f"{what}: not within {timeout} s")


def _count(path) -> int:
    b = read_beat(path)
    return -1 if b is None else b[1]


@pytest.mark.multiprocess
def test_router_phase_and_heartbeat_stop_under_sigstop(tmp_path):
    status = tmp_path / "st" / "router.json"
    ep = f"tcp/127.0.0.1:{_free_port()}"
    env = dict(os.environ, PYTHONFAULTHANDLER="1")
    proc = subprocess.Popen([AGENTD, "router", "--listen", ep, "--status", str(status)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        doc = _wait("phase listening",
                    lambda: (d := read_status(status)) and d["phase"] == "listening" and d,
                    proc, 30)
        assert doc["pid"] == proc.pid and doc["role"] == "router"
        assert read_beat(status)[0] == proc.pid
        # the main thread's wait beats every 0.1 s: a few beats in half a second
        c0 = _count(status)
        _wait("beats", lambda: _count(status) >= c0 + 3, proc, 5)

        proc.send_signal(signal.SIGSTOP)
        try:
            time.sleep(0.15)                      # a beat in flight when it stopped
            c1 = _count(status)
            time.sleep(0.5)
            assert _count(status) == c1, "a stopped process went on beating"
        finally:
            proc.send_signal(signal.SIGCONT)
        _wait("beats after SIGCONT", lambda: _count(status) >= c1 + 2, proc, 5)
        assert read_beat(status)[0] == proc.pid

        proc.terminate()
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    # the log lines the other tools read (mascore.logfmt's format)
    said = node_lines(out)
    assert any(ln.startswith("router: zid ") and f"listening on {ep}" in ln for ln in said), out
    assert said[-1] == "router: stopped", out
    assert read_status(status)["phase"] == "done"
