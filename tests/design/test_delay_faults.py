"""The certificate's delay check sees the scenario's profile faults on act links."""

from __future__ import annotations

import pytest

from design import delays as dl
from design.api import check_delays, design_scenario
from scenario.faults import check_faults, parse_faults
from scenario.links import parse_link
from scenario.profiles import Constant


def act(profile, **kw):
    return parse_link({"kind": "act", "src": 1, "dst": 1, "profile": profile, **kw})


HALF = {"kind": "constant", "value": 0.5}


def test_a_profile_fault_beyond_tau_bar_is_a_violation_with_its_time():
    c = dl.check_link(act(HALF), horizon=400.0, publish_period=0.01, tau_bar=0.9, tau_hat=0.8,
                      changes=((100.0, Constant(5.0)),))
    assert not c.ok and c.max_tau == 5.0
    assert c.violations[0] == ("max tau_u 5.000 s at t = 100.000 s exceeds tau_bar 0.9 "
                               "(profile fault at t = 100 s)")
    assert c.violations[1].startswith("max d tau_u/dt 4500 at t = 99.999 s exceeds tau_hat 0.8"
                                      ) and c.violations[1].endswith("(profile fault at t = 100 s)")
    assert c.sampled_max == pytest.approx(5.01)
    # without the fault the same link is within the bounds
    assert dl.check_link(act(HALF), horizon=400.0, publish_period=0.01, tau_bar=0.9,
                         tau_hat=0.8).ok


def test_a_profile_fault_within_the_range_stays_certified():
    c = dl.check_link(act(HALF), horizon=400.0, publish_period=0.01, tau_bar=0.9, tau_hat=0.8,
                      changes=((100.0, Constant(0.3)),))   # down: slope -200, allowed
    assert c.ok and c.max_tau == 0.5
    c = dl.check_link(act(HALF), horizon=50.0, publish_period=0.01, tau_bar=0.9, tau_hat=0.8,
                      changes=((100.0, Constant(5.0)),))   # after the horizon
    assert c.ok


def test_design_reports_not_covered_for_a_profile_fault_on_an_act_link(scenarios):
    scn = scenarios["a"]
    fs = check_faults(parse_faults([{"kind": "profile", "links": ["act/1/1"], "at": 250.0,
                                     "profile": {"kind": "constant", "value": 3.0}}]),
                      [lk.name for lk in scn.links], (0, *scn.ids))
    scn = scn.replace(faults=fs)
    (c,) = [c for c in check_delays(scn) if c.link == "act/1/1"]
    assert not c.ok and c.t_max_tau == pytest.approx(250.0) and c.max_tau == 3.0
    g = design_scenario(scn, margins=False, warn=lambda m: None)
    a1 = g.agent(1)
    assert a1.coverage == dl.NOT_COVERED
    assert any("3.000 s at t = 250.000 s exceeds tau_bar 0.9 (profile fault at t = 250 s)" in r
               for r in a1.certificate.delays.reasons)
    assert g.agent(2).coverage == dl.SCENARIO_CERTIFIED
