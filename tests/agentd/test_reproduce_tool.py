"""bench/reproduce.py, the generator of docs/reproduction.md: runnable as a script, and its
document and table helpers (the figures themselves take minutes: not run here)."""

from __future__ import annotations

import importlib.util
import math
import subprocess
import sys

import pytest

from agentd_testlib import ROOT

SCRIPT = ROOT / "bench" / "reproduce.py"


@pytest.fixture(scope="module")
def reproduce():
    spec = importlib.util.spec_from_file_location("bench_reproduce", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    try:
        spec.loader.exec_module(mod)
        yield mod
    finally:
        sys.modules.pop(spec.name, None)


def test_runs_as_a_script_from_elsewhere(tmp_path):
    p = subprocess.run([sys.executable, str(SCRIPT), "--help"], capture_output=True, text=True,
                       timeout=120, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "usage: bench/reproduce.py" in p.stdout and "--quick" in p.stdout


def test_update_doc_replaces_only_the_marked_blocks(reproduce, tmp_path):
    doc = tmp_path / "r.md"
    doc.write_text("prose\n<!-- BEGIN t -->\nold\n<!-- END t -->\nmore prose\n")
    reproduce.update_doc(doc, {"t": "new table\n", "u": "added"})
    assert doc.read_text() == ("prose\n<!-- BEGIN t -->\nnew table\n<!-- END t -->\nmore prose\n"
                               "\n<!-- BEGIN u -->\nadded\n<!-- END u -->\n")


def test_table_cells(reproduce):
    cell = reproduce._cell
    assert (cell(None), cell(math.nan), cell(math.inf), cell("x"), cell(0.123456)) == \
        ("-", "-", "inf", "x", "0.123")
    margin = reproduce._margin_cell
    assert margin({"lo": 1.2, "hi": 1.25}) == "1.20"
    assert margin({"lo": 2.0, "hi": math.inf}) == ">= 2.00"
    assert margin({"lo": math.nan, "hi": 0.5}) == "< 0.50"
    assert margin({"lo": 0.4, "hi": 0.5, "criterion": "not growing"}) == "0.40 (not growing)"
