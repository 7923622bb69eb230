"""The ``design`` command line, run as a real subprocess (.venv/bin/design)."""

from __future__ import annotations

import json
import subprocess

import pytest

from design_paper import SCEN


def run(design_bin, env, *args, timeout=120):
    p = subprocess.run([design_bin, *map(str, args)], capture_output=True, text=True,
                       timeout=timeout, env=env)
    return p.returncode, p.stdout, p.stderr


def _variant(tmp_path, old, new, name="variant"):
    text = (SCEN / "paper_a.toml").read_text()
    assert old in text
    p = tmp_path / f"{name}.toml"
    p.write_text(text.replace(old, new))
    return p


def _one_error_line(err):
    lines = [ln for ln in err.splitlines() if ln.startswith("design: error:")]
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.multiprocess
def test_gains_paper_a_then_margin(design_bin, env, tmp_path, scenarios):
    out = tmp_path / "g.json"
    rc, so, se = run(design_bin, env, "gains", SCEN / "paper_a.toml", "-o", out)
    assert rc == 0, se
    assert so.count(" CERTIFIED ") == 4 and so.count("SCENARIO_CERTIFIED") == 4, so
    assert "K1[3]" in so
    from design.gains import load_gains

    g = load_gains(out, scenarios["a"])
    assert g.all_certified and g.all_scenario_certified
    cov = g.agent(4).certificate.delays
    assert cov.link.link == "act/4/4" and cov.link.max_tau == pytest.approx(0.9)
    assert cov.sampled_tau_bar == pytest.approx(0.9 + cov.link.hold)
    rc, so, se = run(design_bin, env, "margin", out, "--json")
    assert rc == 0, se
    doc = json.loads(so)
    assert [a["id"] for a in doc["agents"]] == [1, 2, 3, 4]
    assert all(a["gain_status"] == "CERTIFIED" and a["status"] == "finite" and a["tau"] > 0.9
               for a in doc["agents"])


@pytest.mark.multiprocess
def test_check_case_c_warns_case_b_fails(design_bin, env):
    rc, so, se = run(design_bin, env, "check", SCEN / "paper_c.toml")
    assert rc == 0, se
    assert "WARN  Assumption 6 violated" in so
    rc, so, se = run(design_bin, env, "check", SCEN / "paper_b.toml", "--json")
    assert rc == 3
    doc = json.loads(so)
    bad = [c for c in doc["checks"] if not c["ok"]]
    assert [c["name"] for c in bad] == ["regulator[1]", "regulator[4]"]
    assert "residual 0.603" in bad[0]["message"]


@pytest.mark.multiprocess
def test_gains_case_b_refused_then_least_squares(design_bin, env, tmp_path):
    out = tmp_path / "g.json"
    rc, so, se = run(design_bin, env, "gains", SCEN / "paper_b.toml", "-o", out)
    assert rc == 3 and not out.exists()
    line = _one_error_line(se)
    assert "follower 1" in line and "residual 0.603" in line
    rc, so, se = run(design_bin, env, "gains", SCEN / "paper_b.toml", "-o", out,
                     "--least-squares")
    assert rc == 0, se
    doc = json.loads(out.read_text())
    assert doc["design"]["least_squares"] is True
    assert doc["agents"][0]["flags"] == ["LSQ_APPROX"]


@pytest.mark.multiprocess
def test_infeasible_design_exit_3_then_best_effort(design_bin, env, tmp_path):
    scn = _variant(tmp_path, "tau_bar = 0.9", "tau_bar = 3.0")
    out = tmp_path / "g.json"
    rc, so, se = run(design_bin, env, "gains", scn, "-o", out)
    assert rc == 3 and not out.exists()
    line = _one_error_line(se)
    assert "infeasible" in line and "tau_bar = 3" in line and "follower(s) 1, 4" in line
    rc, so, se = run(design_bin, env, "gains", scn, "-o", out, "--best-effort")
    assert rc == 0, se
    assert "UNCERTIFIED" in so and "best-effort" in se
    doc = json.loads(out.read_text())
    assert {a["status"] for a in doc["agents"]} == {"UNCERTIFIED"}
    assert all(a["certificate"]["t"] > 0 for a in doc["agents"])


@pytest.mark.multiprocess
@pytest.mark.parametrize("args,field", [
    (("check", "/nonexistent.toml"), "cannot read"),
    (("gains", "{bad}", "-o", "/tmp/never.json"), "design.delta"),
    (("margin", "{badjson}"), "not valid JSON"),
])
def test_bad_input_exit_2(design_bin, env, tmp_path, args, field):
    bad = _variant(tmp_path, "delta = 0.1", "delta = -0.1", "bad")
    badjson = tmp_path / "g.json"
    badjson.write_text("{ nope")
    args = [a.replace("{bad}", str(bad)).replace("{badjson}", str(badjson)) for a in args]
    rc, so, se = run(design_bin, env, *args)
    assert rc == 2
    assert field in _one_error_line(se)


@pytest.mark.multiprocess
def test_gains_file_for_another_scenario_refused(design_bin, env, tmp_path, scenarios):
    out = tmp_path / "g.json"
    assert run(design_bin, env, "gains", SCEN / "paper_c.toml", "-o", out)[0] == 0
    from design.exceptions import GainsError
    from design.gains import load_gains

    with pytest.raises(GainsError, match="hash"):
        load_gains(out, scenarios["a"])
    doc = json.loads(out.read_text())
    assert doc["flags"] == ["ASSUMPTION6_VIOLATED"]


@pytest.mark.slow
@pytest.mark.multiprocess
def test_bound_with_search_reports_progress(design_bin, env):
    rc, so, se = run(design_bin, env, "bound", SCEN / "homogeneous.toml", "--tol", "0.01",
                     "--search-varepsilon", "--json", timeout=300)
    assert rc == 0, se
    assert "bisection on tau_bar" in se and "varepsilon=" in se
    steps = [ln for ln in se.splitlines() if "step " in ln and " of at most 16" in ln]
    assert steps and "step 1 of at most 16, ETA " in steps[0], se
    doc = json.loads(so)
    (p,) = doc["plants"]
    assert p["followers"] == [1, 2, 3, 4]
    assert 0.9 <= p["tau_bar"] <= p["search_tau_bar"]
    assert p["margin_at_bound"]["tau"] >= p["tau_bar"]
    assert p["margin_at_search"]["tau"] >= p["search_tau_bar"]


@pytest.mark.multiprocess
def test_margin_of_scenario_and_bound_overrides(design_bin, env):
    rc, so, se = run(design_bin, env, "margin", SCEN / "homogeneous.toml", "--json")
    assert rc == 0, se
    taus = {a["tau"] for a in json.loads(so)["agents"]}
    assert len(taus) == 1 and taus.pop() > 0.9          # one plant type, one gain
    rc, so, se = run(design_bin, env, "bound", SCEN / "homogeneous.toml", "--varepsilon", "1.0",
                     "--tol", "0.02", "--json")
    assert rc == 0, se
    (p,) = json.loads(so)["plants"]
    assert json.loads(so)["design"]["varepsilon"] == 1.0 and p["tau_bar"] > 1.2
    rc, so, se = run(design_bin, env, "bound", SCEN / "homogeneous.toml", "--delta", "-1")
    assert rc == 2 and "--delta" in _one_error_line(se)


@pytest.mark.multiprocess
def test_input_delay_beyond_tau_bar_reported_and_not_certified_for_scenario(
        design_bin, env, tmp_path):
    # Follower 4's input delay 1.1 + 0.4 sin(0.5 t) peaks at 1.5 s (t = pi) > tau_bar = 0.9.
    p = _variant(tmp_path, 'profile = { kind = "sin", offset = 0.5, amp = 0.4, omega = 0.5 }',
                 'profile = { kind = "sin", offset = 1.1, amp = 0.4, omega = 0.5 }')
    rc, so, se = run(design_bin, env, "check", p)
    assert rc == 0, se      # a warning: the design can proceed, uncovered
    line = [ln for ln in so.splitlines() if "act/4/4" in ln]
    assert len(line) == 1 and line[0].lstrip().startswith("WARN"), so
    assert "max tau_u 1.500 s at t = 3.142 s exceeds tau_bar 0.9" in line[0], line[0]
    assert "all fatal checks pass (warnings above)" in so
    rc, so, se = run(design_bin, env, "check", p, "--json")
    doc = json.loads(so)
    d4 = [d for d in doc["delays"] if d["link"] == "act/4/4"][0]
    assert not d4["ok"] and d4["max_tau"] == pytest.approx(1.5) and d4["t_max_tau"] == \
        pytest.approx(3.142, abs=1e-3)
    out = tmp_path / "g.json"
    rc, so, se = run(design_bin, env, "gains", p, "-o", out)
    assert rc == 0, se
    from design.gains import load_gains
    from scenario import load_scenario

    g = load_gains(out, load_scenario(p))
    a4 = g.agent(4)
    assert a4.certified and not a4.scenario_certified and a4.coverage == "NOT_COVERED"
    assert any("exceeds tau_bar 0.9" in r for r in a4.certificate.delays.reasons)
    # 1.5 plus the hold of two publication periods (paper semantics, 10 ms each)
    assert any("tau_bar' = 1.52" in r for r in a4.certificate.delays.reasons)
    # Follower 1 shares the plant and so the sampled check at tau_bar' = 1.51: its own
    # profile is within the bounds, the gain is certified for it, but not for the sampled delay.
    assert g.agent(1).coverage == "PROFILE_CERTIFIED"
    assert g.agent(2).scenario_certified and not g.all_scenario_certified
    assert "follower 4: gain not certified for the scenario's input delays (NOT_COVERED)" in se
