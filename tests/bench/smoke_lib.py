"""Shared by the smoke runs of tests/bench: run a tool as a subprocess, bounded in time."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
BENCH = REPO / "bench"
PY = sys.executable
BIN = Path(sys.executable).parent

#: A number standing on its own (not the 99 of "p99"): decimal, exponent, inf or nan.
NUMBER = r"(?<![\w.])[-+]?(?:\d+\.?\d*(?:[eE][-+]?\d+)?|inf|nan)(?![\w.])"


def env() -> dict:
    """The environment of a tool: this checkout's packages first, one BLAS thread."""
    pp = os.environ.get("PYTHONPATH")
    return dict(os.environ, PYTHONPATH=str(REPO) + (os.pathsep + pp if pp else ""),
                OPENBLAS_NUM_THREADS="1")


def run_tool(cmd: list, timeout: float, cwd: Path | str = REPO) -> subprocess.CompletedProcess:
    """Run ``cmd`` in its own process group; on timeout the whole group is killed and the
    test fails with what the tool printed so far."""
    p = subprocess.Popen([str(c) for c in cmd], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, cwd=cwd, env=env(), start_new_session=True)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                break
            try:
                out, err = p.communicate(timeout=10)
                break
            except subprocess.TimeoutExpired:
                continue
        raise AssertionError(f"{cmd[:2]} still running after {timeout:g} s:\n"
                             f"{(out or '')[-3000:]}\n{(err or '')[-3000:]}") from None
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def last_json(text: str) -> dict:
    """The last line of ``text`` that is a JSON object."""
    rows = [ln for ln in text.splitlines() if ln.startswith("{")]
    assert rows, f"no JSON line in:\n{text[-3000:]}"
    return json.loads(rows[-1])


def numbers(line: str) -> list[float]:
    """Every number of ``line``, in order (``inf`` and ``nan`` included)."""
    return [float(x) for x in re.findall(NUMBER, line)]


def finite(*values) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
               for v in values)


def line_with(text: str, prefix: str) -> str:
    """The one line of ``text`` that starts with ``prefix`` (stripped of indentation)."""
    found = [ln.strip() for ln in text.splitlines() if ln.strip().startswith(prefix)]
    assert len(found) == 1, f"{len(found)} lines start with {prefix!r} in:\n{text[-3000:]}"
    return found[0]
