"""``--version`` of every console script: one line, the package's version, exit 0."""

from __future__ import annotations

import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent


@pytest.mark.parametrize("prog", ["design", "agentd", "netem"])
def test_version(prog):
    r = subprocess.run([str(BIN / prog), "--version"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{prog} {metadata.version('mas-delay')} ")
    assert "eclipse-zenoh " in lines[0] and "rerun-sdk " in lines[0]


@pytest.mark.parametrize("argv", [["design"], ["agentd"], ["netem"], ["agentd", "launch"]])
def test_help_has_examples_and_exit_codes(argv):
    r = subprocess.run([str(BIN / argv[0]), *argv[1:], "--help"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "examples:" in r.stdout and "exit codes:" in r.stdout, r.stdout
    assert "``" not in r.stdout            # no raw docstring markup in a help text
