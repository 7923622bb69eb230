"""deploy/stress_netem.sh runs `netem stress` in the project's venv with its defaults."""

from __future__ import annotations

import pathlib
import subprocess

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.multiprocess


def test_stress_script_short_run():
    r = subprocess.run(
        [str(REPO / "deploy" / "stress_netem.sh"), "--links", "3", "--rate", "300",
         "--duration", "1.5", "--warmup", "0.3", "--budget-p99-ms", "5000"],
        capture_output=True, text=True, timeout=180, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "stress: 3 links, 300 msg/s total" in r.stdout
    assert "lost 0" in r.stdout and "within ok" in r.stdout


def test_stress_script_bad_option_exits_2():
    r = subprocess.run([str(REPO / "deploy" / "stress_netem.sh"), "--links", "0"],
                       capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1] == "netem: --links: must be >= 1, got 0"
