"""The offline simulation against an independent continuous-time integrator.

``tests/reference/ddeint.py`` integrates the paper's delay differential
equations with dense history (Runge-Kutta method of steps, Hermite
interpolation of delayed states) and shares no code with the agent model.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ddeint import _Argument, _sin_profile, integrate

ROOT = Path(__file__).resolve().parents[2]
PAPER_A = ROOT / "deploy" / "scenarios" / "paper_a.toml"
TIMES = (50.0, 100.0, 199.0, 250.0, 300.0, 399.0)
PHASES = ((0.0, 100.0), (100.0, 200.0), (200.0, 400.0))


def test_network_argument_is_the_freshest_released_sample():
    tau = _sin_profile({"kind": "sin", "offset": 6.0, "amp": 4.0, "omega": 2.0}, "2->4")
    arg = _Argument(tau, "network", 60.0)
    t = np.linspace(0.0, 50.0, 2001)
    s = arg(t)
    grid = np.arange(0.0, 50.0, 1e-3)
    released = grid + tau(grid)
    # nothing before the first release (not necessarily the sample sent at 0)
    np.testing.assert_array_equal(np.isnan(s), t < released.min() - 1e-6)
    ok = ~np.isnan(s)
    # released by t ...
    assert np.all(s[ok] + tau(s[ok]) <= t[ok] + 1e-6)
    # ... and nothing sent later has been released by t (checked on a fine grid)
    for tk, sk in zip(t[ok][::50], s[ok][::50]):
        later = grid[(grid > sk + 2e-3) & (grid <= tk)]
        assert np.all(later + tau(later) > tk), tk
    # s(t) jumps forward where s + tau(s) is not monotone, never backward
    assert np.all(np.diff(s[ok]) >= -1e-9)


def test_paper_argument_runs_backwards_where_tau_changes_faster_than_time():
    tau = _sin_profile({"kind": "sin", "offset": 6.0, "amp": 4.0, "omega": 2.0}, "2->4")
    t = np.linspace(20.0, 30.0, 1001)
    s = _Argument(tau, "paper", 40.0)(t)
    np.testing.assert_allclose(s, t - tau(t))
    assert np.any(np.diff(s) < 0)


def _gains(scenario):
    from design.api import design_scenario

    g = design_scenario(scenario, warn=lambda m: None)
    return g, {i: (g.agent(i).K1, g.agent(i).K2) for i in scenario.ids}


def test_the_reference_has_converged_in_its_step():
    from scenario import load_scenario

    _, gains = _gains(load_scenario(PAPER_A))
    a = integrate(PAPER_A, gains, "network", h=0.005, duration=60.0)
    b = integrate(PAPER_A, gains, "network", h=0.0025, duration=60.0)
    for i in a.x:
        ta = a.tracking_norm(i)
        tb = b.tracking_norm(i)[::2]
        assert np.max(np.abs(ta - tb)) <= 1e-4 * np.max(ta)


def _compare(sim, ref, ids, rtol):
    """Worst relative difference of the norms at TIMES and of the phase RMS."""
    worst = 0.0
    where = ""
    for i in ids:
        ts = sim.agents[i].t
        series = {
            "tracking": (sim.tracking_norm(i), np.interp(ts, ref.t, ref.tracking_norm(i))),
            "observer": (np.linalg.norm(sim.observer[i], axis=1),
                         np.interp(ts, ref.t, ref.observer_norm(i))),
        }
        for name, (a, b) in series.items():
            for tq in TIMES:
                k = int(np.searchsorted(ts, tq))
                d = abs(a[k] - b[k]) / b[k]
                if d > worst:
                    worst, where = d, f"agent {i} {name} at t={tq:g}"
            for lo, hi in PHASES:
                sel = (ts >= lo) & (ts < hi)
                ra, rb = np.sqrt(np.mean(a[sel] ** 2)), np.sqrt(np.mean(b[sel] ** 2))
                d = abs(ra - rb) / rb
                if d > worst:
                    worst, where = d, f"agent {i} {name} RMS [{lo:g}, {hi:g})"
    assert worst <= rtol, f"simulation and reference differ by {worst:.2%} ({where})"
    return worst


@pytest.fixture(scope="module")
def paper_run():
    from scenario import load_scenario

    scn = load_scenario(PAPER_A)
    g, gains = _gains(scn)
    return scn, g, gains


@pytest.mark.slow
@pytest.mark.parametrize("semantics", ["paper", "network"])
def test_the_simulation_matches_the_reference(paper_run, semantics):
    """The paper scenario in both semantics: ||y_i - y0|| and ||xi_i - x0|| at t = 50,
    100, 199, 250, 300 and 399 and the RMS per phase within 2 % of the continuous-time
    reference; and the two semantics differ by far more than that."""
    from agentd.simulate import config_from_scenario, simulate
    from design.transforms import with_semantics

    scn, g, gains = paper_run
    scn = with_semantics(scn, semantics)
    sim = simulate(scn, g, config_from_scenario(scn))
    _compare(sim, integrate(PAPER_A, gains, semantics), scn.ids, 0.02)
    other = "network" if semantics == "paper" else "paper"
    with pytest.raises(AssertionError, match="differ by"):
        _compare(sim, integrate(PAPER_A, gains, other), scn.ids, 0.05)
