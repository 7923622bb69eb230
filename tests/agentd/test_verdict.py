"""The live run's verdict (agentd.verdict) and the probe's choice of time scale
(agentd.probe.choose_time_scale): pure, from hand-made summaries and stats."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agentd.probe import AUTO_MAX_SCALE, choose_time_scale, link_delays
from agentd.verdict import (DELIVERY_BUDGET, EXIT_HOST, EXIT_MATCH, EXIT_MISMATCH, hold_scale,
                            host_report, judge)

REPO = Path(__file__).resolve().parents[2]


def _cmp(rel: float, missing: list | None = None) -> dict:
    ph = {"start": 0.0, "stop": 100.0,
          "rms_tracking": {"a": 1.0, "b": 1.0 + rel, "rel": rel},
          "rms_observer": {"a": 1.0, "b": 1.0, "rel": 0.0}}
    return {"agents": {"1": {"phases": [ph]}}, "only_a": [], "only_b": [],
            "not_compared": ["agent 1 phase 200-400"], "missing": missing or []}


def _summary(mean_act: float = 0.5, late_in: int = 0, late_added: float = 0.0) -> dict:
    return {"agents": {"1": {"delays": {"act": {"mean": mean_act}, "0": {"mean": 6.0}}}},
            "counters": {"netem": {"shards": {"0": {"links": {
                "act/1/1": {"out": 100, "late_in": late_in, "late_in_added_s": late_added},
                "obs/0/1": {"out": 100, "late_in": 0, "late_in_added_s": 0.0}}}}}}}


def _stats(missed: int, added_s: float, p50: float = 0.2, n: int = 100) -> dict:
    return {1: {"lateness_ms": {"p50": p50},
                "deliveries": {"links": {"act_1": {"n": n, "missed": missed, "added_s": added_s,
                                                   "max_added_s": 0.1},
                                         "obs_0": {"n": n, "missed": 0, "added_s": 0.0,
                                                   "max_added_s": 0.0}},
                               "wall_ms": {"p99": 3.1}, "slack_ms": 2.5}}}


def test_on_time_deliveries_keep_up_and_a_match_exits_0():
    host = host_report(_summary(), _stats(1, 0.1), 20.0)
    assert host.kept_up and host.hold_scale is None
    assert host.links["act/1/1"]["relative"] == pytest.approx(0.1 / 100 / 0.5)
    v = judge(_cmp(0.01), 0.05, host)
    assert v.code == EXIT_MATCH and v.line.startswith("live run matches the prediction: ")
    assert v.record["host"]["kept_up"] and v.record["phases_not_compared"]
    json.dumps(v.record, allow_nan=False)


def test_late_deliveries_and_a_mismatch_blame_the_host_with_the_figures_and_a_scale():
    # 30 of 100 act deliveries a tick (0.1 s at time scale 20) late: +0.03 s on 0.5 s = 6 %
    host = host_report(_summary(), _stats(30, 3.0), 20.0)
    assert not host.kept_up and host.worst_link == "act/1/1"
    assert host.worst_relative == pytest.approx(0.06)
    assert host.missed_fraction == pytest.approx(30 / 200)
    assert host.hold_scale == pytest.approx(hold_scale(20.0, 0.06, 0.2)) == 5.3
    v = judge(_cmp(0.11), 0.05, host)
    assert v.code == EXIT_HOST
    assert v.line.startswith("the host did not keep up at time scale 20: 15.0 % of deliveries "
                             "missed their tick (act/1/1: 30 of 100"), v.line
    assert "netem -> agent p99 3.10 ms wall against half a tick, 2.50 ms" in v.line
    assert "--time-scale 5.3 would hold" in v.line and "11.00 %" in v.line
    # the same misses, but the run matched: it matches, and says the host was late
    v = judge(_cmp(0.01), 0.05, host)
    assert v.code == EXIT_MATCH and "although the host did not keep up" in v.line


def test_a_mismatch_on_a_host_that_kept_up_is_the_controllers():
    v = judge(_cmp(0.2), 0.05, host_report(_summary(), _stats(0, 0.0), 20.0))
    assert v.code == EXIT_MISMATCH
    assert v.line == ("live run does NOT match the prediction: worst relative difference 20.0 % "
                      "(agent 1 rms_tracking [0, 100)) > 5 %")
    v = judge(_cmp(0.0, ["agent 1 rms_tracking [0, 100): missing in B"]), 0.05,
              host_report(_summary(), _stats(0, 0.0), 20.0))
    assert v.code == EXIT_MISMATCH and "missing in B" in v.line


def test_netem_late_arrivals_count_and_tick_lateness_counts():
    host = host_report(_summary(late_in=10, late_added=2.0), _stats(0, 0.0), 20.0)
    # 2.0 s of staleness over 100 releases: 0.02 s on a 0.5 s link, 4 %
    assert not host.kept_up and host.links["act/1/1"]["late_in"] == 10
    assert host.worst_relative == pytest.approx(0.04)
    host = host_report(_summary(), _stats(0, 0.0, p50=3.0), 20.0)   # 3 ms x 20 = 60 ms
    assert not host.kept_up and "median tick lateness 3.00 ms" in host.reasons[0]
    assert host.hold_scale == pytest.approx(13.3)
    # the budget is where it is documented
    assert host_report(_summary(), _stats(10, DELIVERY_BUDGET * 0.5 * 100 * 0.99), 20.0).kept_up


def test_nothing_measured_is_kept_up_and_the_scale_floor_is_1():
    assert host_report({}, {}, 20.0).kept_up
    assert hold_scale(2.0, 10.0, 0.0) == 1.0


def test_the_probe_picks_the_largest_scale_its_latencies_hold():
    quiet = np.full(1000, 0.4)                         # every hop 0.4 ms
    c = choose_time_scale(quiet, 200.0, tau_min_s=0.1, mean_delay_min_s=0.5)
    assert c.scale == AUTO_MAX_SCALE and c.miss_fraction == 0.0
    slow = np.concatenate([np.full(900, 0.8), np.full(100, 6.0)])  # 10 % beyond 1.25 ms
    c = choose_time_scale(slow, 200.0, tau_min_s=0.1, mean_delay_min_s=0.5)
    # deliveries: 0.02 * 0.5 * 200 / (2 * 0.1) = 10; smallest delay: 0.1 / (3 * 6 ms) = 5.5
    assert c.limits["deliveries"] == pytest.approx(10.0)
    assert c.limits["smallest delay"] == pytest.approx(0.1 / 0.018)
    assert c.scale == 5.0 and c.line().startswith("time scale auto: 5 (one hop p99 6.00 ms")
    assert choose_time_scale(np.array([]), 200.0, 0.1, 0.5).scale == 1.0


def test_link_delays_of_paper_a():
    from scenario import load_scenario

    scn = load_scenario(REPO / "deploy" / "scenarios" / "paper_a.toml")
    tau_min, mean_min = link_delays(scn.links, scn.runtime.duration)
    assert tau_min == pytest.approx(0.1, abs=1e-3)       # act 4: 0.5 - 0.4
    assert mean_min == pytest.approx(0.5, abs=0.01)


def test_the_verdict_command_reads_the_run_directory(tmp_path):
    (tmp_path / "stats").mkdir()
    (tmp_path / "stats" / "agent1.json").write_text(json.dumps(_stats(30, 3.0)[1]))
    (tmp_path / "stats" / "agent9.json").write_text("{not json")   # a killed agent's
    (tmp_path / "cmp.json").write_text(json.dumps(_cmp(0.11)))
    (tmp_path / "summary.json").write_text(json.dumps(_summary()))
    cmd = [sys.executable, str(REPO / "deploy" / "verdict.py"), str(tmp_path / "cmp.json"),
           str(tmp_path / "summary.json"), "0.05", "20", str(tmp_path / "stats")]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert r.returncode == EXIT_HOST, r.stderr
    assert r.stdout.startswith("the host did not keep up at time scale 20")
    rec = json.loads((tmp_path / "summary.json").read_text())["verdict"]
    assert rec["exit"] == EXIT_HOST and rec["host"]["worst_link"] == "act/1/1"
    r = subprocess.run(cmd[:4] + ["0.5", "20", str(tmp_path / "stats")], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == EXIT_MATCH
    r = subprocess.run(cmd[:-1], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.startswith("verdict: ")


def test_misses_are_measured_against_the_nominal_delay_not_an_outage_inflated_age():
    """A killed netem leaves the receivers holding ever older samples: their mean measured
    age grows (3.2 s on 0.5 s act links in a run with a 48 s netem outage), and the same
    misses would look 6x smaller against it.  The profile's mean is the yardstick."""
    inflated = _summary(mean_act=3.2)
    stats = _stats(30, 3.0)                    # +0.03 s per delivery
    assert host_report(inflated, stats, 20.0).kept_up           # 0.9 % of 3.2 s
    host = host_report(inflated, stats, 20.0, nominal={"act/1/1": 0.5, "obs/0/1": 6.0})
    assert not host.kept_up and host.worst_relative == pytest.approx(0.06)
    assert host.links["act/1/1"]["mean_delay_s"] == 0.5


def test_nominal_delays_are_the_profiles_means():
    from agentd.verdict import nominal_delays
    from scenario import load_scenario

    scn = load_scenario(REPO / "deploy" / "scenarios" / "paper_a.toml")
    nom = nominal_delays(scn.links, 400.0)
    assert set(nom) == {lk.name for lk in scn.links}
    assert nom["obs/0/1"] == pytest.approx(6.0, abs=0.01)     # 6 + sin(0.5 t) over 400 s
    assert nom["act/3/3"] == pytest.approx(0.5, abs=0.01)      # 0.5 + 0.3 cos(0.1 t)
