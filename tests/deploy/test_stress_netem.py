"""deploy/stress_netem.sh runs `netem stress` in the project's venv with its defaults.

The short run is gated on what a broken proxy would violate, against the
direct-transport floor measured in the same test: no unexpected loss, no
message before its target (a scheduler that ignores the delay releases them
``DELAY`` early), and p50 / p99 release errors within a bound that stays below
one ``DELAY`` above the floor (a scheduler that adds the delay twice, or holds
messages a period too long, is ``DELAY`` late).  The bounds are generous for a
loaded 2-core host (p99 of a few ms observed at load 8), not tight targets:
timing quality is measured by bench/bench_netem.py.
"""

from __future__ import annotations

import json
import pathlib
import subprocess

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.multiprocess

DELAY_MS = 50.0
COMMON = ["--links", "3", "--rate", "300", "--duration", "1.5", "--warmup", "0.3", "--json"]


def _stress(*args: str) -> tuple[subprocess.CompletedProcess, dict]:
    r = subprocess.run([str(REPO / "deploy" / "stress_netem.sh"), *COMMON, *args],
                       capture_output=True, text=True, timeout=180, cwd=REPO)
    rows = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    assert rows, r.stdout + r.stderr
    return r, json.loads(rows[-1])


def test_stress_script_short_run():
    floor_run, floor = _stress("--direct", "--budget-p99-ms", "1000")
    assert floor_run.returncode == 0, floor_run.stdout + floor_run.stderr
    assert floor["direct"] and floor["lost"] == 0 and floor["measured"] > 0
    assert floor["min_ms"] >= 0.0, floor      # receiver after sender: one host clock

    # The p99 budget the script itself enforces (exit 1 above it), from the floor.
    budget_p99 = floor["p99_ms"] + 0.6 * DELAY_MS
    r, res = _stress("--profile", f"constant:{DELAY_MS / 1000:g}",
                     "--budget-p99-ms", f"{budget_p99:.3f}")
    out = r.stdout + r.stderr
    assert "stress: 3 links, 300 msg/s total" in r.stdout
    assert r.returncode == 0, out
    assert "within ok" in r.stdout
    assert res["sent"] == 450 and res["received"] == res["sent"] and res["lost"] == 0, out
    assert res["duplicates"] == 0 and res["missing_copies"] == 0, out
    assert res["error_source"] == "receiver" and res["measured"] >= 300, out
    # Never before the target (1 ms of tolerance for the proxy's clock reads).
    assert res["min_ms"] >= -1.0, out
    assert res["p50_ms"] <= floor["p50_ms"] + 0.2 * DELAY_MS, out
    assert res["p99_ms"] <= budget_p99, out


def test_stress_script_bad_option_exits_2():
    r = subprocess.run([str(REPO / "deploy" / "stress_netem.sh"), "--links", "0"],
                       capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1] == "netem: --links: must be >= 1, got 0"
