"""Gains file and whole-scenario design: reuse per plant type, flags, strict loading."""

from __future__ import annotations

import json

import numpy as np
import pytest

from design.api import bound_scenario, check_scenario, design_scenario, plant_groups
from design.exceptions import AssumptionError, GainsError, RegulatorError
from design.gains import gains_to_dict, load_gains, save_gains


# The paper's printed regulator solutions for leader (a) (Section "Simulations"),
# agents 1 and 4, 2 and 3 (with the NOTES.md correction A3(4,4) = A3(5,5) = -0.2003).
PAPER_XU = {
    1: ([[1, 0], [0, 1], [0, -1]], [[0, -0.5]]),
    2: ([[1, 0], [0, 1], [0, 1], [0, -1]], [[0, -1], [0, 1]]),
    3: ([[1, 0], [0, 1], [0, 3.9925], [0, 1], [0, -1], [0, -3.9925]], [[0, 0.0426], [0, -0.0426]]),
}
PAPER_XU[4] = PAPER_XU[1]


@pytest.fixture(scope="module")
def gains_a(scenarios):
    g = design_scenario(scenarios["a"], warn=lambda m: None)
    return g, g.report


def test_paper_a_all_certified_and_reused(gains_a, scenarios):
    g, rep = gains_a
    assert g.all_certified and g.ids == (1, 2, 3, 4)
    assert rep.plant_types == 3 and rep.lmi_solves == 3 and rep.followers == 4
    a1, a4 = g.agent(1), g.agent(4)
    assert a1.plant_key == a4.plant_key
    np.testing.assert_array_equal(a1.K1, a4.K1)
    s = scenarios["a"]
    rng = np.random.default_rng(0)
    for a in g.agents:
        f = s.follower(a.id)
        # (X, U) is the paper's printed (unique) regulator solution, to its 4 decimals.
        X, U = PAPER_XU[a.id]
        np.testing.assert_allclose(a.X, X, atol=1e-4)
        np.testing.assert_allclose(a.U, U, atol=1e-4)
        assert a.regulator.unique and a.regulator.residual < 1e-9
        # On the regulator manifold x = X xi the law is the pure feed-forward U xi ...
        xi = rng.normal(size=s.leader.n)
        np.testing.assert_allclose(a.u(a.X @ xi, xi), a.U @ xi, atol=1e-12)
        # ... and off it the feedback K1 stabilises the zero-delay closed loop.
        max_re = np.linalg.eigvals(f.A + f.B @ a.K1).real.max()
        assert max_re < 0
        assert a.certificate.closed_loop_max_re == pytest.approx(max_re, rel=1e-9)
        assert a.margin.tau > s.design.tau_bar


def test_roundtrip_and_hash(gains_a, scenarios, tmp_path):
    g, _ = gains_a
    p = save_gains(g, tmp_path / "g.json")
    doc = json.loads(p.read_text())
    assert doc["format"] == "mas-gains" and doc["version"] == 1
    assert doc["scenario"]["hash"] == scenarios["a"].hash
    g2 = load_gains(p, scenarios["a"])
    for a, b in zip(g.agents, g2.agents):
        np.testing.assert_array_equal(a.K1, b.K1)
        np.testing.assert_array_equal(a.K2, b.K2)
        assert a.status == b.status
    x, xi = np.ones(3), np.ones(2)
    np.testing.assert_allclose(g2.agent(1).u(x, xi), g2.agent(1).K1 @ x + g2.agent(1).K2 @ xi)
    # Another scenario (case (c): other A0) has another hash: refused.
    with pytest.raises(GainsError, match="hash"):
        load_gains(p, scenarios["c"])


def _write(tmp_path, doc):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(doc))
    return p


@pytest.mark.parametrize("mutate,match", [
    (lambda d: d.update(format="other"), "format"),
    (lambda d: d.update(version=2), "version"),
    (lambda d: d["agents"].pop(), "no gains for follower"),
    (lambda d: d["agents"][0].update(K1=[[1.0, 2.0]]), r"agents\[0\]\.K1: expected 1x3"),
    (lambda d: d["agents"][1].update(status="MAYBE"), "status"),
    (lambda d: d["agents"][0].update(K1=[[1.0, "x", 0.0]]),
     r"agents\[0\]\.K1\[0\]\[1\]: must be a finite number, got 'x'"),
    (lambda d: d["agents"][0].update(K1=[[1.0, float("nan"), 0.0]]), r"K1\[0\]\[1\]: must be a finite"),
    (lambda d: d["agents"][0].update(id=True), r"agents\[0\]\.id: must be an integer"),
    (lambda d: d["agents"][0]["margin"].update(tau="far"), r"agents\[0\]\.margin\.tau: must be a number"),
    (lambda d: d["agents"][0]["regulator"].update(colour=1), r"agents\[0\]\.regulator\.colour: unknown key"),
    (lambda d: d["agents"][0]["certificate"].pop("bound"), r"agents\[0\]\.certificate\.bound: required"),
    (lambda d: d["agents"][0].update(id=9), "not in scenario"),
    (lambda d: d["agents"][0]["K2"][0].__setitem__(0, 5.0), "K2: inconsistent"),
    (lambda d: d.pop("agents"), "agents: required"),
])
def test_malformed_gains_refused(gains_a, scenarios, tmp_path, mutate, match):
    doc = gains_to_dict(gains_a[0])
    mutate(doc)
    with pytest.raises(GainsError, match=match):
        load_gains(_write(tmp_path, doc), scenarios["a"])


def test_not_json_refused(tmp_path, scenarios):
    p = tmp_path / "x.json"
    p.write_text("{not json")
    with pytest.raises(GainsError, match="not valid JSON"):
        load_gains(p, scenarios["a"])
    with pytest.raises(GainsError, match="cannot read"):
        load_gains(tmp_path / "missing.json", scenarios["a"])


def test_case_b_refused_unless_least_squares(scenarios):
    with pytest.raises(RegulatorError) as ei:
        design_scenario(scenarios["b"], warn=lambda m: None)
    assert ei.value.residual == pytest.approx(0.603, abs=2e-3)
    g = design_scenario(scenarios["b"], least_squares=True, warn=lambda m: None)
    assert "LSQ_APPROX" in g.agent(1).flags and "LSQ_APPROX" in g.agent(4).flags
    assert not g.agent(1).certified and g.agent(2).certified


def test_case_c_warns_and_flags(scenarios):
    msgs = []
    g = design_scenario(scenarios["c"], warn=msgs.append)
    assert "ASSUMPTION6_VIOLATED" in g.flags
    assert any("Assumption 6" in m for m in msgs)
    assert g.agent(1).certified


def test_homogeneous_law(scenarios):
    s = scenarios["homogeneous"]
    g = design_scenario(s, warn=lambda m: None)
    for a in g.agents:
        np.testing.assert_array_equal(a.X, np.eye(3))
        np.testing.assert_array_equal(a.U, np.zeros((1, 3)))
        np.testing.assert_array_equal(a.K2, -a.K1)
    assert len(plant_groups(s)) == 1


def test_observer_condition_failure_is_fatal(scenarios):
    s = scenarios["a"]
    bad = s.replace(leader=type(s.leader)(A=np.array([[0.5, 1.0], [0.0, -1.0]]), C=s.leader.C,
                                          x0=s.leader.x0))
    res = {r.name: r for r in check_scenario(bad)}
    assert not res["assumption6"].ok and not res["assumption6"].fatal
    bad = bad.replace(observer=type(s.observer)(epsilon=0.01))
    res = {r.name: r for r in check_scenario(bad)}
    assert not res["observer"].ok
    with pytest.raises(AssumptionError, match="observer condition"):
        design_scenario(bad, warn=lambda m: None)


def test_uncontrollable_follower_refused(scenarios):
    s = scenarios["a"]
    f = s.followers[0]
    B = np.zeros_like(f.B)
    B[0, 0] = 1.0          # input into the first integrator only: rank 1 < 3
    bad = s.replace(followers=(type(f)(f.id, f.A, B, f.C, f.x0, None),) + s.followers[1:])
    with pytest.raises(AssumptionError, match="follower 1.*not controllable"):
        design_scenario(bad, warn=lambda m: None)


@pytest.mark.slow
def test_bound_scenario_reuse_and_margins(scenarios):
    bs = bound_scenario(scenarios["a"], tol=5e-3)
    assert len(bs) == 3
    for b in bs:
        assert b.tau_bar >= 0.9          # the paper's design point is certified
        assert b.tau_bar < b.tau_bar_upper <= b.tau_bar + 5e-3 + 1e-12
        # A certified bound never exceeds the exact constant-delay margin of its gain.
        assert b.margin_at_bound.tau >= b.tau_bar
