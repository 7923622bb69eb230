"""What a certificate covers: the scenario's delays against the design's bounds."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from design import delays as dl
from design.api import check_delays, check_scenario, design_scenario
from design.gains import gains_from_dict, gains_to_dict
from design_paper import plant_1
from scenario.links import parse_link
from scenario.profiles import Constant, Sinusoid


def act(profile, **kw):
    return parse_link({"kind": "act", "src": 1, "dst": 1, "profile": profile, **kw})


def test_profile_extremes_of_a_sinusoid():
    # 0.5 + 0.4 sin(0.5 t): max 0.9 at t = pi, max slope 0.2 at t = 0 (and 4 pi, ...).
    ex = dl.profile_extremes(Sinusoid(0.5, 0.4, 0.5), 40.0)
    assert ex.max_tau == pytest.approx(0.9, abs=1e-7) and ex.t_max_tau == pytest.approx(
        math.pi, abs=1e-3)
    assert ex.min_tau == pytest.approx(0.1, abs=1e-7)
    assert ex.max_rate == pytest.approx(0.2, abs=1e-6) and ex.t_max_rate == pytest.approx(
        0.0005, abs=1e-6)


def test_hold_period_by_semantics():
    assert dl.hold_period("network", 0.01) == 0.01
    assert dl.hold_period("paper", 0.01) == 0.02
    with pytest.raises(Exception, match="semantics"):
        dl.hold_period("send", 0.01)


def test_check_link_reports_each_bound_with_value_and_time():
    lk = act({"kind": "sin", "offset": 0.5, "amp": 1.0, "omega": 2.0})
    c = dl.check_link(lk, horizon=10.0, publish_period=0.01, tau_bar=0.9, tau_hat=0.8)
    assert not c.ok and len(c.violations) == 2
    assert c.violations[0] == "max tau_u 1.500 s at t = 0.785 s exceeds tau_bar 0.9"
    assert c.violations[1].startswith("max d tau_u/dt 2 at t = 0.001 s exceeds tau_hat 0.8")
    assert c.hold == 0.01 and c.sampled_max == pytest.approx(1.51)
    ok = dl.check_link(act({"kind": "constant", "value": 0.5}), horizon=10.0,
                       publish_period=0.01, tau_bar=0.9, tau_hat=0.8)
    assert ok.ok and ok.max_rate == 0.0 and "<= tau_bar 0.9" in ok.message()
    # The round trip of the record kept in the gains file.
    assert dl.LinkDelayCheck.from_dict(json.loads(json.dumps(c.as_dict()))) == c


def test_jitter_counts_in_the_input_delay():
    lk = act({"kind": "constant", "value": 0.85}, jitter={"dist": "uniform", "scale": 0.1})
    c = dl.check_link(lk, horizon=5.0, publish_period=0.01, tau_bar=0.9, tau_hat=0.8)
    assert not c.ok and "+ jitter 0.100 s" in c.violations[0]
    assert c.sampled_max == pytest.approx(0.96)


def test_semantics_read_from_the_link_when_present():
    class Paper:                       # a link spec that carries the semantics field
        kind, name, jitter = "act", "act/1/1", None
        profile = Constant(0.5)
        semantics = "paper"

    c = dl.check_link(Paper(), horizon=1.0, publish_period=0.01, tau_bar=0.9, tau_hat=0.8)
    assert c.semantics == "paper" and c.hold == 0.02 and c.sampled_max == pytest.approx(0.52)


def test_coverage_status_separates_lmi_and_scenario():
    assert dl.coverage_status(True, True, True) == dl.SCENARIO_CERTIFIED
    assert dl.coverage_status(True, True, False) == dl.PROFILE_CERTIFIED
    assert dl.coverage_status(True, False, False) == dl.NOT_COVERED
    assert dl.coverage_status(False, True, False) == dl.LMI_UNCERTIFIED


def test_fixed_gain_lmi_check():
    from design.exceptions import InfeasibleError
    from design.lmi import LmiParams, solve_lmi

    A, B = plant_1()
    r = solve_lmi(A, B, LmiParams(0.9, 0.8, 0.1, 0.3))
    s = solve_lmi(A, B, LmiParams(0.92, 1.0, 0.1, 0.3), K=r.K)
    assert s.certificate.certified and np.allclose(s.K, r.K, atol=1e-12)
    assert np.all(s.variables.Qbar == 0)          # tau_hat >= 1: Qbar = 0
    with pytest.raises(InfeasibleError):
        solve_lmi(A, B, LmiParams(1.5, 1.0, 0.1, 0.3), K=r.K)
    with pytest.raises(ValueError, match="K must be 1x3"):
        solve_lmi(A, B, LmiParams(0.9, 0.8, 0.1, 0.3), K=np.zeros((3, 1)))


def test_paper_a_certified_for_its_sampled_delays(scenarios):
    scn = scenarios["a"]
    cs = check_delays(scn)
    assert [c.link for c in cs if c.kind == "act"] == ["act/1/1", "act/2/2", "act/3/3",
                                                        "act/4/4"]
    assert all(c.ok for c in cs)
    names = [r.name for r in check_scenario(scn)]
    assert "input_delay[act/4/4]" in names and "comm_delay[obs/2/4]" in names
    g = design_scenario(scn, margins=False, warn=lambda m: None)
    assert g.all_scenario_certified
    a1 = g.agent(1)
    # Followers 1 and 4 share a plant: one check at the larger sampled delay (follower 4's).
    assert a1.certificate.delays.sampled_tau_bar == pytest.approx(
        0.9 + a1.certificate.delays.link.hold)
    doc = json.loads(json.dumps(gains_to_dict(g)))
    back = gains_from_dict(doc, scn)
    assert back.agent(3).certificate.delays == g.agent(3).certificate.delays
    # A file written before the coverage was recorded still loads, as NOT_CHECKED.
    for a in doc["agents"]:
        del a["certificate"]["delays"]
    old = gains_from_dict(doc, scn)
    assert old.all_certified and old.agent(1).coverage == "NOT_CHECKED"
    assert not old.all_scenario_certified


def test_coarse_publish_rate_breaks_the_sampled_certificate(scenarios):
    # At time scale 20 a 100 Hz actuation is a 0.2 s period; on the paper scenario's
    # paper-semantics links the hold is two periods: tau_bar' = 0.9 + 0.4 is beyond what
    # follower 4's gain tolerates, though its profile is within the bounds.
    g = design_scenario(scenarios["a"], margins=False, warn=lambda m: None, time_scale=20.0)
    a4 = g.agent(4)
    assert a4.certified and a4.coverage == "PROFILE_CERTIFIED"
    assert a4.certificate.delays.sampled_tau_bar == pytest.approx(1.3)
    assert "outside tau_hat = 0.8" in a4.certificate.delays.reasons[0]
    assert g.design["publish_period"] == pytest.approx(0.2)
