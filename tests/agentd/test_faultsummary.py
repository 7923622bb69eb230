"""Re-convergence after a fault, on error series with known answers (agentd.faultsummary)."""

from __future__ import annotations

import numpy as np
import pytest

from agentd.events import EventLog
from agentd.faultsummary import BIN, HOLD, ErrorBins, fault_records, fault_windows
from scenario.faults import check_faults, parse_faults, with_executed


def _bins(t, e):
    b = ErrorBins()
    e = np.asarray(e, float)
    b.add(np.asarray(t, float), e * e, (2 * e) ** 2)
    return b


def test_step_error_reconverges_when_it_is_back_within_twice_the_level():
    t = np.arange(0.0, 100.0, 0.01)
    e = np.full_like(t, 0.1)
    e[(t >= 40) & (t < 50)] = 5.0                  # the outage
    e[(t >= 50) & (t < 57)] = 0.5                  # decaying: above 2 x 0.1 until 57
    rec, = fault_records({1: _bins(t, e)}, [{"index": 0, "label": "x", "kind": "outage",
                                              "start": 40.0, "stop": 50.0}])
    tr = rec["tracking"]
    assert rec["duration"] == 10.0
    assert tr["pre_level"] == pytest.approx(0.1)
    assert tr["peak"] == pytest.approx(5.0)
    assert tr["reconverged"] and tr["reconverged_at"] == pytest.approx(57.0)
    assert tr["reconvergence_time"] == pytest.approx(7.0)
    assert rec["observer"]["pre_level"] == pytest.approx(0.2)


def test_a_short_dip_is_not_reconvergence_and_the_worst_agent_counts():
    t = np.arange(0.0, 100.0, 0.01)
    good = np.full_like(t, 0.1)
    bad = np.full_like(t, 0.1)
    bad[(t >= 40) & (t < 80)] = 3.0
    bad[(t >= 60) & (t < 60 + HOLD / 2)] = 0.1     # a dip shorter than HOLD
    rec, = fault_records({1: _bins(t, good), 2: _bins(t, bad)},
                         [{"index": 0, "kind": "kill", "start": 40.0, "stop": 50.0}])
    assert rec["tracking"]["reconverged_at"] == pytest.approx(80.0)


def test_never_reconverged_and_no_data_before_the_fault():
    t = np.arange(0.0, 100.0, 0.01)
    e = np.where(t < 40, 0.1, 1.0)
    recs = fault_records({1: _bins(t, e)}, [
        {"index": 0, "kind": "outage", "start": 40.0, "stop": 50.0},
        {"index": 1, "kind": "outage", "start": 0.0, "stop": 5.0},
        {"index": 2, "kind": "kill", "start": 60.0, "stop": None}])
    assert recs[0]["tracking"]["reconverged"] is False
    assert recs[0]["tracking"]["reconvergence_time"] is None
    assert recs[1]["tracking"]["pre_level"] is None
    assert recs[2]["duration"] is None and recs[2]["stop"] is None
    assert recs[2]["tracking"]["pre_level"] == pytest.approx(1.0)     # over [50, 60)


def test_errors_are_binned_per_bin_seconds():
    """100 s of samples every 10 ms: one bin per BIN seconds, each with its share of the
    samples and the RMS of its own samples.  Checked by breaking ErrorBins.add to bin
    by 2 * BIN: it fails."""
    t = np.arange(0.0, 100.0, 0.01)
    b = _bins(t, np.where(t < 40, 0.1, 1.0))
    assert sorted(b.n) == list(range(round(100.0 / BIN)))
    assert set(b.n.values()) == {round(BIN / 0.01)}
    rms = b.rms("tracking")
    assert rms[round(40.0 / BIN) - 1] == pytest.approx(0.1)
    assert rms[round(40.0 / BIN)] == pytest.approx(1.0)


def test_fault_windows_take_the_executed_kill_times():
    faults = check_faults(parse_faults([
        {"kind": "kill", "target": "agent3", "at": 120.0},
        {"kind": "outage", "links": ["obs/2/3"], "start": 10.0, "stop": 20.0},
        {"kind": "kill", "target": "agent2", "at": 200.0}]),
        ["obs/2/3", "act/3/3"], [0, 2, 3])
    done = with_executed(faults, [{"index": 0, "kind": "kill", "target": "agent3", "at": 121.5,
                                   "back": 140.25},
                                  {"index": 2, "kind": "kill", "target": "agent2", "at": 201.0,
                                   "back": None}])
    w = fault_windows(done)
    assert (w[0]["start"], w[0]["stop"]) == (121.5, 140.25)
    assert (w[1]["start"], w[1]["stop"]) == (10.0, 20.0)
    assert w[2]["stop"] is None
    assert w[0]["label"] == "kill agent3 @121.5"
    assert fault_windows(faults)[0]["stop"] == 120.0 + faults[0].down


def test_event_log_reads_complete_lines_and_counts_bad_ones(tmp_path):
    p = tmp_path / "events.jsonl"
    log = EventLog(p)
    assert log.poll() == []
    p.write_text('{"t": 1.0, "event": "start"}\nnot json\n{"t": 2.0, "ev')
    assert [e["t"] for e in log.poll()] == [1.0]
    assert log.bad == 1
    with p.open("a") as fh:
        fh.write('ent": "exit"}\n[1]\n')
    assert [e["event"] for e in log.poll()] == ["exit"]
    assert log.bad == 2
