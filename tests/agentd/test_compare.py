"""agentd.compare: differences of two summaries per agent and phase, the gate, bad input."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from agentd.compare import compare, load_summary, main, worst_relative
from agentd.summary import SummaryBuilder
from agentd_testlib import PAPER_A
from scenario import load_scenario
from mascore.errors import ConfigError


def summary(scale: float, source: str = "simulation", diverge: bool = False) -> dict:
    scn = load_scenario(PAPER_A)
    sb = SummaryBuilder(scn, source=source)
    t = np.arange(0.0, 400.0, 1.0)
    sb.add_leader_series(t, np.tile(scn.leader.x0, (t.size, 1)))  # constant leader is fine here
    x0 = np.tile(scn.leader.x0, (t.size, 1))
    for i in scn.ids:
        e = scale * i * np.ones((t.size, 2))
        if diverge and i == 3:
            e[-5:] = np.inf
        sb.add_follower_series(i, t, x0 @ scn.leader.C.T + e, x0, ages={0: np.full(t.size, 6.0)})
    return sb.result()


def write(tmp_path, name, d):
    p = tmp_path / name
    p.write_text(json.dumps(d, allow_nan=False))
    return p


def test_identical_summaries_agree(tmp_path):
    a = write(tmp_path, "a.json", summary(0.1))
    out = io.StringIO()
    assert main(a, a, rtol=0.0, out=out) == 0
    assert "agree" in out.getvalue()


def test_differences_per_agent_and_phase(tmp_path):
    a, b = summary(0.1, "live"), summary(0.11)
    cmp = compare(a, b)
    ph = cmp["agents"]["2"]["phases"][0]
    assert ph["rms_tracking"]["a"] == pytest.approx(0.1 * 2 * np.sqrt(2))
    assert ph["rms_tracking"]["diff"] == pytest.approx(0.01 * 2 * np.sqrt(2))
    assert ph["rms_tracking"]["rel"] == pytest.approx(0.01 / 0.11)
    assert worst_relative(cmp) == pytest.approx(0.01 / 0.11)
    assert len(cmp["agents"]) == 4 and len(cmp["agents"]["1"]["phases"]) == 3
    pa, pb = write(tmp_path, "a.json", a), write(tmp_path, "b.json", b)
    out = io.StringIO()
    assert main(pa, pb, rtol=0.05, out=out) == 1
    assert "DIFFER" in out.getvalue()
    assert main(pa, pb, rtol=0.1, out=io.StringIO()) == 0
    out = io.StringIO()
    assert main(pa, pb, as_json=True, out=out) == 0
    d = json.loads(out.getvalue())
    assert d["worst_relative"] == pytest.approx(0.01 / 0.11)


def test_divergence_on_one_side_is_named_missing_and_fails_the_gate(tmp_path):
    a, b = summary(0.1), summary(0.1, diverge=True)
    cmp = compare(a, b)
    d = cmp["agents"]["3"]["phases"][-1]["rms_tracking"]
    assert d["rel"] is None and d["missing"] == "b"
    out = io.StringIO()
    assert main(write(tmp_path, "a.json", a), write(tmp_path, "b.json", b), as_json=True,
                rtol=1.0, out=out) == 1
    got = json.loads(out.getvalue())
    assert got["agree"] is False
    assert got["missing"] == ["agent 3 rms_tracking [200, 400): missing in B"]
    out = io.StringIO()
    main(write(tmp_path, "a.json", a), write(tmp_path, "b.json", b), out=out)
    assert "inf" not in out.getvalue() and "missing in B" in out.getvalue()


def test_a_run_that_ends_on_a_phase_boundary_is_compared_over_what_both_reached(tmp_path):
    """A simulation of --duration 200 has one sample at t = 200 in [200, 400), the live
    run none: that phase is reached by neither run and compared on neither side."""
    a, b = summary(0.1), summary(0.1, "live")
    for s_, d in ((a, 200.0), (b, 199.9)):
        s_["duration"] = d
        s_["agents"]["2"]["phases"][-1].update(rms_tracking=None if s_ is b else 0.3)
    cmp = compare(a, b)
    assert all(len(ag["phases"]) == 2 for ag in cmp["agents"].values())
    assert "agent 2 phase 200-400" in cmp["not_compared"]
    out = io.StringIO()
    assert main(write(tmp_path, "a.json", a), write(tmp_path, "b.json", b), rtol=0.01,
                out=out) == 0
    text = out.getvalue()
    assert "inf" not in text and "reached by neither run" in text
    # one run stopped early: the phase only the other reached is listed, not a figure
    b["duration"] = 90.0
    cmp = compare(a, b)
    assert any(x.startswith("agent 2 phase 100-200") for x in cmp["only_a"])


def test_mismatched_agents_and_phases_are_listed():
    a, b = summary(0.1), summary(0.1)
    del b["agents"]["4"]
    b["agents"]["1"]["phases"] = b["agents"]["1"]["phases"][:2]
    cmp = compare(a, b)
    assert "agent 4" in cmp["only_a"]
    assert "agent 1 phase 200-400" in cmp["only_a"]


def test_bad_input_names_the_file_and_field(tmp_path):
    p = tmp_path / "x.json"
    p.write_text("{not json")
    with pytest.raises(ConfigError, match="x.json: not valid JSON"):
        load_summary(p)
    p.write_text(json.dumps({"format": "mas-summary", "version": 9}))
    with pytest.raises(ConfigError, match="version"):
        load_summary(p)
    with pytest.raises(ConfigError, match="cannot read"):
        load_summary(tmp_path / "missing.json")
    good = write(tmp_path, "g.json", summary(0.1))
    with pytest.raises(ConfigError, match="--rtol"):
        main(good, good, rtol=-1.0, out=io.StringIO())
