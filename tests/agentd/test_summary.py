"""SummaryBuilder: errors against an exactly propagated leader, phases, schema."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from agentd.summary import FORMAT, SummaryBuilder, tracking_errors, validate_summary
from scenario import load_scenario
from mascore.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def scn():
    return load_scenario(ROOT / "deploy" / "scenarios" / "paper_a.toml")


def leader_state(scn, t):
    return expm(scn.leader.A * t) @ scn.leader.x0


def offset(t):
    """A known tracking-error signal (q = 2) and observer-error signal (n = 2)."""
    return np.array([0.1 * math.sin(t), 0.05]), np.array([0.02 * t, -0.01])


def feed_online(sb, scn, t_leader, t_follow, agent=1):
    for t in t_leader:
        sb.add_leader(t, leader_state(scn, t))
    out = []
    for t in t_follow:
        x0 = leader_state(scn, t)
        e_tr, e_ob = offset(t)
        out.append(sb.add_follower(agent, t, scn.leader.C @ x0 + e_tr, x0 + e_ob,
                                   ages={0: 6.0 + 0.1 * math.sin(t), 4: 5.0}))
    return out


def test_errors_use_exactly_propagated_leader(scn):
    sb = SummaryBuilder(scn, source="live")
    # Leader samples every 0.37 s, follower samples every 0.1 s offset by 3 ms:
    # the leader must be propagated, not held.
    t_leader = np.arange(0.0, 20.0, 0.37)
    t_follow = np.arange(0.003, 20.0, 0.1)
    for t in t_leader:
        sb.add_leader(t, leader_state(scn, t))
    # Online: the latest leader sample (here: the last one, t ~ 19.98) is used
    # for every follower sample, propagating backwards where needed.
    for t in t_follow:
        x0 = leader_state(scn, t)
        e_tr, e_ob = offset(t)
        err = sb.add_follower(1, t, scn.leader.C @ x0 + e_tr, x0 + e_ob)
        np.testing.assert_allclose(err.tracking, e_tr, atol=1e-9)
        np.testing.assert_allclose(err.observer, e_ob, atol=1e-9)


def test_phase_statistics_match_the_known_error(scn):
    sb = SummaryBuilder(scn, source="simulation")
    t_leader = np.arange(0.0, 400.0, 0.5)
    t_follow = np.arange(0.0, 400.0 + 1e-9, 0.25)
    feed_online(sb, scn, t_leader, t_follow)
    res = sb.result()
    validate_summary(res)
    assert res["format"] == FORMAT and res["source"] == "simulation"
    a1 = res["agents"]["1"]
    assert a1["samples"] == t_follow.size
    assert [ (p["start"], p["stop"]) for p in a1["phases"]] == [(0, 100), (100, 200), (200, 400)]
    assert sum(p["samples"] for p in a1["phases"]) == t_follow.size  # t = 400 in the last phase
    for ph in a1["phases"]:
        last = ph["stop"] == 400.0
        ts = t_follow[(t_follow >= ph["start"]) & ((t_follow < ph["stop"]) | (last & (t_follow == 400.0)))]
        tr = np.array([np.linalg.norm(offset(t)[0]) for t in ts])
        ob = np.array([np.linalg.norm(offset(t)[1]) for t in ts])
        assert ph["samples"] == ts.size
        assert ph["rms_tracking"] == pytest.approx(math.sqrt(np.mean(tr**2)), rel=1e-9)
        assert ph["max_tracking"] == pytest.approx(tr.max(), rel=1e-9)
        assert ph["rms_observer"] == pytest.approx(math.sqrt(np.mean(ob**2)), rel=1e-9)
        assert ph["max_observer"] == pytest.approx(ob.max(), rel=1e-9)
    assert a1["final_time"] == 400.0
    assert a1["final_tracking"] == pytest.approx(np.linalg.norm(offset(400.0)[0]), rel=1e-9)
    d0 = a1["delays"]["0"]
    assert d0["samples"] == t_follow.size
    assert d0["max"] == pytest.approx(max(6.0 + 0.1 * math.sin(t) for t in t_follow))
    assert a1["delays"]["4"]["mean"] == pytest.approx(5.0)
    # followers without samples are present and empty
    assert res["agents"]["2"]["samples"] == 0
    assert res["agents"]["2"]["phases"][0]["rms_tracking"] is None
    json.dumps(res, allow_nan=False)


def test_series_equal_online(scn):
    """The series path and the online path give the same phases and fault records.
    Checked by breaking SummaryBuilder.set_faults to keep no window: it fails."""
    t_leader = np.arange(0.0, 50.0, 0.05)
    t_follow = np.arange(0.0, 50.0, 0.05)
    on = SummaryBuilder(scn)
    feed_online(on, scn, t_leader, t_follow, agent=3)
    se = SummaryBuilder(scn)
    se.add_leader_series(t_leader, np.array([leader_state(scn, t) for t in t_leader]))
    x0 = np.array([leader_state(scn, t) for t in t_follow])
    etr = np.array([offset(t)[0] for t in t_follow])
    eob = np.array([offset(t)[1] for t in t_follow])
    se.add_follower_series(3, t_follow, x0 @ scn.leader.C.T + etr, x0 + eob,
                           ages={0: 6.0 + 0.1 * np.sin(t_follow), 4: np.full(t_follow.size, 5.0)})
    window = [{"index": 0, "label": "w", "kind": "outage", "start": 20.0, "stop": 25.0}]
    on.set_faults(window)
    se.set_faults(window)
    ra, rb = on.result(), se.result()
    # one record each for the one window (a zip over two empty lists would pass anything)
    assert [f["index"] for f in ra["faults"]] == [f["index"] for f in rb["faults"]] == [0]
    assert ra["faults"][0]["tracking"]["pre_level"] is not None
    for fa, fb in zip(ra["faults"], rb["faults"]):            # the same error bins
        for which in ("tracking", "observer"):
            assert fa[which] == pytest.approx(fb[which]), which
    a, b = ra["agents"]["3"], rb["agents"]["3"]
    assert len(a["phases"]) == len(b["phases"]) == len(scn.runtime.phases) - 1
    for pa, pb in zip(a["phases"], b["phases"]):
        for k in ("samples", "rms_tracking", "max_tracking", "rms_observer", "max_observer"):
            if pa[k] is None or pb[k] is None:
                assert pa[k] is None and pb[k] is None, k
            else:
                assert pa[k] == pytest.approx(pb[k], rel=1e-9, abs=1e-12), k
    assert a["phases"][0]["samples"] == t_follow.size
    assert a["delays"].keys() == b["delays"].keys()
    for src in a["delays"]:
        da, db = dict(a["delays"][src]), dict(b["delays"][src])
        ba, bb = da.pop("bins"), db.pop("bins")
        assert da == pytest.approx(db)
        # the measured age per 0.5 s bin: the same online and from the series
        assert ba["width"] == bb["width"] == 0.5 and ba["start"] == bb["start"]
        assert len(ba["mean"]) == len(bb["mean"]) > 10
        assert ba["mean"] == pytest.approx(bb["mean"]) and ba["max"] == pytest.approx(bb["max"])
        assert all(lo <= hi for lo, hi in zip(ba["mean"], ba["max"]))


def test_tracking_errors_function(scn):
    tl = np.array([0.0, 1.0, 2.0])
    xl = np.array([leader_state(scn, t) for t in tl])
    t = np.array([0.5, 1.5, 2.5, -0.5])
    x0 = np.array([leader_state(scn, s) for s in t])
    tr, ob = tracking_errors(scn, 1, t, x0 @ scn.leader.C.T, x0, tl, xl)
    np.testing.assert_allclose(tr, 0.0, atol=1e-12)
    np.testing.assert_allclose(ob, 0.0, atol=1e-12)


def test_divergence_is_flagged_and_json_stays_strict(scn):
    sb = SummaryBuilder(scn)
    sb.add_leader(0.0, scn.leader.x0)
    sb.add_follower(2, 1.0, [np.inf, 0.0], [0.0, np.nan])
    sb.add_follower(2, 2.0, [1e300, 0.0], [0.0, 0.0])
    res = sb.result()
    a2 = res["agents"]["2"]
    assert a2["finite"] is False
    assert a2["phases"][0]["max_tracking"] is None
    assert res["agents"]["1"]["finite"] is True
    json.dumps(res, allow_nan=False)


def test_samples_before_any_leader_sample_are_unreferenced(scn):
    sb = SummaryBuilder(scn)
    assert sb.add_follower(1, 0.0, [0.0, 0.0], [0.0, 0.0]) is None
    sb.add_follower_series(4, [0.0, 0.1], np.zeros((2, 2)), np.zeros((2, 2)))
    res = sb.result()
    assert res["agents"]["1"]["unreferenced"] == 1
    assert res["agents"]["4"]["unreferenced"] == 2
    assert res["agents"]["1"]["samples"] == 0


def test_bad_input_names_the_field(scn):
    sb = SummaryBuilder(scn)
    sb.add_leader(0.0, scn.leader.x0)
    with pytest.raises(ConfigError, match="agent: 9"):
        sb.add_follower(9, 0.0, [0, 0], [0, 0])
    with pytest.raises(ConfigError, match="agent 1: output"):
        sb.add_follower(1, 0.0, [0, 0, 0], [0, 0])
    with pytest.raises(ConfigError, match="leader: state"):
        sb.add_leader(0.0, [1.0, 2.0, 3.0])
    with pytest.raises(ConfigError, match="source"):
        SummaryBuilder(scn, source="replay")


def test_counters_and_validation(scn):
    sb = SummaryBuilder(scn)
    sb.set_counters("wire/1", {"accepted": np.int64(3), "rejected": {"bad_time": 1}, "lat": np.float64(np.inf)})
    res = sb.result()
    assert res["counters"]["wire/1"] == {"accepted": 3, "rejected": {"bad_time": 1}, "lat": "inf"}
    json.dumps(res, allow_nan=False)
    with pytest.raises(ConfigError, match="format"):
        validate_summary({"format": "other"})
    bad = dict(res)
    bad["agents"] = {"1": {"phases": [{}]}}
    with pytest.raises(ConfigError, match=r"agents\.1\.phases\[0\]"):
        validate_summary(bad)
