"""The live view's rows (agentd.liveview): samples in, one vector row per grid interval out."""

from __future__ import annotations

import math

import pytest

from agentd.liveview import LIVE_HZ, SETTLE, LiveRows, live_entities


def _nan(v) -> bool:
    return isinstance(v, float) and math.isnan(v)


def test_one_row_per_grid_interval_with_each_agents_first_sample():
    lr = LiveRows((0, 1, 2), (1, 2), q=2, hz=10.0)
    lr.output(0, 0.00, [1.0, 2.0])
    lr.output(0, 0.05, [9.0, 9.0])         # the same interval: the first sample stays
    lr.output(1, 0.01, [3.0, 4.0])
    lr.errors(1, 0.02, 0.5, 0.25)
    for k in range(1, SETTLE + 2):           # newer intervals, so that the first settles
        lr.output(0, k / 10.0, [0.0, 0.0])
    out = lr.take()
    assert set(out) == set(live_entities(2))
    ts, rows = out["live/output/0"]
    assert ts[0] == 0.0 and rows[0][:2] == [1.0, 3.0] and _nan(rows[0][2])
    ts, rows = out["live/output/1"]
    assert rows[0][:2] == [2.0, 4.0]
    ts, rows = out["live/tracking_norm"]
    assert rows[0][0] == 0.5 and _nan(rows[0][1])
    assert out["live/observer_error"][1][0][0] == 0.25
    # the newest SETTLE intervals wait for late agents
    assert ts == [k / 10.0 for k in range(0, 2)]
    rest = lr.take(force=True)
    assert rest["live/output/0"][0] == [k / 10.0 for k in range(2, SETTLE + 2)]
    assert lr.take(force=True) == {}


def test_a_sample_older_than_what_was_sent_is_dropped_and_unknown_agents_ignored():
    lr = LiveRows((0, 1), (1,), q=1, hz=LIVE_HZ)
    lr.output(1, 1.0, [1.0])
    lr.take(force=True)
    lr.output(1, 0.5, [2.0])                 # late: its row is out
    lr.output(7, 2.0, [2.0])                 # not an agent of the run: no row for it
    lr.errors(7, 2.0, 1.0, 1.0)
    out = lr.take(force=True)
    assert list(out["live/output/0"][0]) == [2.0]
    assert all(_nan(v) for v in out["live/output/0"][1][0])


def test_rows_have_one_instance_per_agent_and_a_bad_rate_is_refused():
    lr = LiveRows((0, 1, 2, 3), (1, 2, 3), q=3)
    lr.output(2, 0.3, [1.0, 2.0, 3.0, 4.0])  # longer than q: the first q components
    out = lr.take(force=True)
    assert [len(r[0]) for _, r in (out[f"live/output/{k}"] for k in range(3))] == [4, 4, 4]
    assert out["live/output/2"][1][0][2] == 3.0
    assert len(out["live/tracking_norm"][1][0]) == 3
    with pytest.raises(ValueError, match="hz"):
        LiveRows((0,), (), q=1, hz=0.0)
