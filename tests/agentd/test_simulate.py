"""The offline simulation: timing, determinism, transports, the closed-form zero-delay case."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.linalg import expm

from agentd.simulate import SimConfig, simulate, write_outputs
from agentd.sweep import ConvergenceCriterion, converged, input_delay_margins
from agentd_testlib import PAPER_A, paper_gains_a
from scenario import load_scenario
from design.transforms import with_input_delay, with_ordering, with_seed, without_disturbances
from mascore.errors import ConfigError
from scenario.links import JitterSpec, LossSpec
from scenario.profiles import Constant


@pytest.fixture(scope="module")
def scn_a():
    return load_scenario(PAPER_A)


def constant_links(scn, tau: float, semantics: str = "network"):
    """Every link at constant delay ``tau``, network semantics unless said (the release
    timing these tests check is the network one's; paper semantics has its own test)."""
    return scn.replace(links=tuple(lk.replace(profile=Constant(tau), semantics=semantics)
                                   for lk in scn.links))


def closed_loop(scn, gains):
    """Continuous closed loop [x0, xi_1..xi_N, x_1..x_N] with zero delays."""
    n0 = scn.leader.n
    ids = scn.ids
    nx = [scn.follower(i).n for i in ids]
    N = len(ids)
    size = n0 * (1 + N) + sum(nx)
    A = np.zeros((size, size))
    A[:n0, :n0] = scn.leader.A
    eps = scn.observer.epsilon
    oxi = {i: n0 * (1 + k) for k, i in enumerate(ids)}
    ox, off = {}, n0 * (1 + N)
    for i, n in zip(ids, nx):
        ox[i] = off
        off += n
    I = np.eye(n0)
    z0 = np.zeros(size)
    z0[:n0] = scn.leader.x0
    for i in ids:
        r = slice(oxi[i], oxi[i] + n0)
        A[r, r] += scn.leader.A
        for src, w in scn.in_neighbors(i):
            A[r, r] -= eps * w * I
            c = slice(0, n0) if src == 0 else slice(oxi[src], oxi[src] + n0)
            A[r, c] += eps * w * I
        f = scn.follower(i)
        g = gains.agent(i)
        rx = slice(ox[i], ox[i] + f.n)
        A[rx, rx] = f.A + f.B @ g.K1
        A[rx, r] = f.B @ g.K2
        z0[rx] = f.x0
    return A, z0, oxi, ox


def max_deviation(res, scn, gains):
    A, z0, oxi, ox = closed_loop(scn, gains)
    worst = 0.0
    for i in scn.ids:
        tr = res.agents[i]
        f = scn.follower(i)
        for t, y, xi in zip(tr.t[::10], tr["y"][::10], tr["xi"][::10]):
            z = expm(A * t) @ z0
            worst = max(worst, np.max(np.abs(y - f.C @ z[ox[i]:ox[i] + f.n])),
                        np.max(np.abs(xi - z[oxi[i]:oxi[i] + scn.leader.n])))
    return worst


def test_zero_delay_matches_the_closed_form_linear_system(scn_a):
    """With every delay 0 the only difference from the continuous closed loop is
    sampling: each message is seen one tick after it is sent and held (zero-order)
    until the next, an O(dt) perturbation.  So the deviation must be small and
    halve when the rate doubles (first order in dt)."""
    gains = paper_gains_a()
    scn = without_disturbances(constant_links(scn_a, 0.0))
    dev = {}
    for hz in (250.0, 500.0, 1000.0):
        res = simulate(scn, gains, SimConfig(duration=8.0, tick_hz=hz, publish_hz=hz))
        dev[hz] = max_deviation(res, scn, gains)
    assert dev[1000.0] < 1e-3
    assert 1.6 < dev[250.0] / dev[500.0] < 2.4
    assert 1.6 < dev[500.0] / dev[1000.0] < 2.4


def test_paper_semantics_delivers_on_the_grid(scn_a):
    """Paper semantics, constant tau: at each grid instant g (every publication period,
    half a tick after the publication ticks) the sample sent at or before g - tau is
    delivered and seen at the next tick; so the age the receiver measures is never below
    tau and at most two periods and half a tick above it.  Checked by breaking
    simulate to ignore record_links (no link traces): it fails."""
    scn = constant_links(scn_a, 0.0123, semantics="paper")
    cfg = SimConfig(duration=2.0, tick_hz=100.0, publish_hz=50.0, record_links=True)
    res = simulate(scn, paper_gains_a(), cfg)
    assert sorted(res.links) == sorted(lk.name for lk in scn.links)   # every link, no loop on {}
    for name, lt in res.links.items():
        assert lt.t.size > 0, name
        # sent at 0, due at the grid instant 0.025 (0.005 + 0.02 >= 0.0123), seen at 0.03
        np.testing.assert_allclose(lt.achieved, 0.03, atol=1e-9)
    age = res.agents[1]["age_0"][:, 0]
    age = age[np.isfinite(age)]
    assert age.min() >= 0.0123 and age.max() <= 0.0123 + 2 * 0.02 + 0.005 + 1e-9


def test_messages_are_seen_at_the_first_tick_at_or_after_release(scn_a):
    """Checked by breaking simulate to ignore record_links (no link traces): it fails."""
    scn = constant_links(scn_a, 0.0123)
    cfg = SimConfig(duration=2.0, tick_hz=100.0, publish_hz=50.0, record_links=True)
    res = simulate(scn, paper_gains_a(), cfg)
    assert sorted(res.links) == sorted(lk.name for lk in scn.links)   # every link, no loop on {}
    for name, lt in res.links.items():
        assert lt.t.size > 0, name
        np.testing.assert_allclose(lt.target, 0.0123, atol=1e-9)
        np.testing.assert_allclose(lt.achieved, 0.02, atol=1e-9)   # ceil(0.0123 / 0.01) ticks
    # zero delay: seen one tick later, never in the tick it was sent
    res0 = simulate(constant_links(scn_a, 0.0), paper_gains_a(), cfg)
    assert sorted(res0.links) == sorted(res.links)
    for lt in res0.links.values():
        assert lt.t.size > 0, lt.name
        np.testing.assert_allclose(lt.achieved, 0.01, atol=1e-9)
    # the model measured the ages the scheduler produced
    age = res.agents[1]["age_0"][:, 0]
    np.testing.assert_allclose(age[np.isfinite(age)], 0.02, atol=1e-9)


def impaired(scn):
    links = tuple(lk.replace(jitter=JitterSpec("normal", 0.05), loss=LossSpec("bernoulli", p=0.1))
                  for lk in scn.links)
    return scn.replace(links=links)


def traces_equal(r1, r2) -> bool:
    for i in r1.agents:
        a, b = r1.agents[i], r2.agents[i]
        if not np.array_equal(a.t, b.t) or a.series.keys() != b.series.keys():
            return False
        for k in a.series:
            if not np.array_equal(a.series[k], b.series[k], equal_nan=True):
                return False
    return True


def test_deterministic_under_a_seed_and_different_under_another(scn_a):
    scn = impaired(scn_a)
    cfg = SimConfig(duration=30.0, tick_hz=50.0, publish_hz=25.0)
    g = paper_gains_a()
    r1, r2 = simulate(scn, g, cfg), simulate(scn, g, cfg)
    assert traces_equal(r1, r2)
    assert json.dumps(r1.summary["agents"], sort_keys=True) == json.dumps(r2.summary["agents"], sort_keys=True)
    assert r1.summary["counters"]["netem"] == r2.summary["counters"]["netem"]
    lost = sum(v["dropped_loss"] for v in r1.stats["netem"].values())
    assert lost > 0
    r3 = simulate(with_seed(scn, scn.seed + 1), g, cfg)
    assert not traces_equal(r1, r3)
    assert sum(v["dropped_loss"] for v in r3.stats["netem"].values()) != lost


def test_wire_transport_gives_identical_trajectories(scn_a):
    scn = impaired(scn_a)
    g = paper_gains_a()
    direct = simulate(scn, g, SimConfig(duration=20.0, tick_hz=50.0, publish_hz=25.0))
    wire = simulate(scn, g, SimConfig(duration=20.0, tick_hz=50.0, publish_hz=25.0, transport="wire"))
    assert traces_equal(direct, wire)
    w = wire.stats["wire"]
    assert sum(c["accepted"] for c in w.values()) > 0
    assert all(sum(c["rejected"].values()) == 0 for c in w.values())


def test_overtaking_link_reorders_under_exact_and_not_under_fifo(scn_a):
    from design.transforms import with_semantics

    scn_a = with_semantics(scn_a, "network")   # ordering policies are network semantics'
    cfg = SimConfig(duration=30.0, tick_hz=50.0, publish_hz=50.0, record_links=True)
    g = paper_gains_a()
    exact = simulate(with_ordering(scn_a, "exact"), g, cfg)
    fifo = simulate(with_ordering(scn_a, "fifo"), g, cfg)
    assert exact.stats["netem"]["obs/2/4"]["reordered"] > 0      # d tau / dt reaches -8
    assert fifo.stats["netem"]["obs/2/4"]["reordered"] == 0
    assert exact.summary["counters"]["model"]["4"]["stale"]["obs_2"] > 0
    lt = fifo.links["obs/2/4"]
    assert np.all(np.diff(lt.t) >= 0)
    assert np.all(lt.achieved >= lt.target - 1e-9)


def test_input_delay_transform(scn_a):
    s = with_input_delay(scn_a, 1.7)
    for lk in s.links:
        if lk.kind == "act":
            assert lk.profile.offset == 1.7
            assert lk.profile.amp == scn_a.link("act", lk.src, lk.dst).profile.amp
        else:
            assert lk == scn_a.link(lk.kind, lk.src, lk.dst)
    s2 = with_input_delay(scn_a, {3: 2.0})
    assert s2.link("act", 3, 3).profile.offset == 2.0
    assert s2.link("act", 1, 1).profile.offset == 0.5
    with pytest.raises(ConfigError, match="tau_u"):
        with_input_delay(scn_a, -1.0)


def test_bad_config_names_the_field():
    with pytest.raises(ConfigError, match="tick_hz"):
        SimConfig(tick_hz=0.0)
    with pytest.raises(ConfigError, match="publish_hz"):
        SimConfig(tick_hz=10.0, publish_hz=20.0)
    with pytest.raises(ConfigError, match="time_scale"):
        SimConfig(time_scale=0.5)
    with pytest.raises(ConfigError, match="transport"):
        SimConfig(transport="udp")


def test_outputs_are_written(scn_a, tmp_path):
    res = simulate(scn_a, paper_gains_a(), SimConfig(duration=12.0, tick_hz=50.0, publish_hz=25.0,
                                                       record_links=True))
    files = write_outputs(res, tmp_path, rrd_hz=5.0)
    summary = json.loads((tmp_path / "paper-a.summary.json").read_text())
    assert summary["source"] == "simulation" and summary["format"] == "mas-summary"
    assert summary["duration"] == pytest.approx(12.0)
    assert (tmp_path / "paper-a.rrd").stat().st_size > 10_000
    assert (tmp_path / "paper-a.tracking.png").read_bytes()[:4] == b"\x89PNG"
    assert set(files) == {"summary", "rrd", "plot"}


def test_convergence_verdict(scn_a):
    """The verdict against outcomes known without it: with zero delays the error
    dynamics are Hurwitz (the closed form's eigenvalues, leader aside), so the tracking
    error decays and every follower converges; with tau_u = 3.5 s, past the printed
    gains' exact constant-delay margin (about 2.3 s), the error grows and no follower
    converges, however loose the threshold.  Checked by breaking converged to drop its
    growth test (late <= early): it fails."""
    res = simulate(without_disturbances(scn_a), paper_gains_a(),
                   SimConfig(duration=40.0, tick_hz=20.0, publish_hz=10.0))
    t, e = res.agents[1].t, res.tracking_norm(1)
    late, early = e[t >= 30].max(), e[(t >= 20) & (t < 30)].max()
    v = converged(res, 1, ConvergenceCriterion(window=20.0, threshold=1e-9))
    assert (v.late, v.early, v.finite) == (late, early, True)
    assert not v.converged                       # the error is far above 1e-9 at the end

    # converges: zero delays
    gains = paper_gains_a()
    calm = without_disturbances(constant_links(scn_a, 0.0))
    A, _, _, _ = closed_loop(calm, gains)
    n0 = calm.leader.n
    assert np.max(np.linalg.eigvals(A[n0:, n0:]).real) < 0     # the errors' dynamics
    res = simulate(calm, gains, SimConfig(duration=40.0, tick_hz=20.0, publish_hz=10.0))
    for i in calm.ids:
        t, e = res.agents[i].t, res.tracking_norm(i)
        first = e[t <= 10].max()
        loose = converged(res, i, ConvergenceCriterion(window=20.0, threshold=100.0))
        assert loose.converged and loose.late < loose.early, (i, loose)
        # relative: the end against the first window/2, just above and just below the ratio
        ratio = loose.late / first
        assert converged(res, i, ConvergenceCriterion(window=20.0, threshold=1.001 * ratio,
                                                      relative=True)).converged, i
        assert not converged(res, i, ConvergenceCriterion(window=20.0, threshold=0.999 * ratio,
                                                          relative=True)).converged, i

    # diverges: an input delay past the margin; not converged even with no threshold at all
    unstable = with_input_delay(without_disturbances(scn_a), 3.5)
    res = simulate(unstable, gains, SimConfig(duration=200.0, tick_hz=20.0, publish_hz=10.0))
    for i in unstable.ids:
        v = converged(res, i, ConvergenceCriterion(window=20.0, threshold=math.inf))
        assert v.finite and not v.converged and v.late > v.early, (i, v)


# ---------------------------------------------------------------------------
# With the design's own gains (slow: LMI solves and long horizons)


@pytest.fixture(scope="module")
def gains_a(scn_a):
    from design.api import design_scenario

    return design_scenario(scn_a, warn=lambda m: None)


CONVERGES = ConvergenceCriterion(window=100.0, threshold=0.5, relative=True)


@pytest.mark.slow
def test_algorithm1_gains_converge_in_case_a(scn_a, gains_a):
    assert gains_a.design["algorithm"] == 1 and gains_a.design["tau_bar"] == 0.9
    res = simulate(without_disturbances(scn_a), gains_a,
                   SimConfig(duration=300.0, tick_hz=20.0, publish_hz=10.0))
    for i in scn_a.ids:
        v = converged(res, i, CONVERGES)
        assert v.converged, (i, v)
        assert v.late < 0.1, (i, v)
        e0 = res.tracking_norm(i)[res.agents[i].t < 50].max()
        assert v.late < 0.1 * e0


@pytest.mark.slow
def test_case_b_errors_decay_before_200():
    """Leader (b) is asymptotically stable: even with the least-squares (X, U) of
    agents 1 and 4 every tracking error vanishes before the disturbances start."""
    from design.api import design_scenario
    from agentd_testlib import ROOT

    scn = load_scenario(ROOT / "deploy" / "scenarios" / "paper_b.toml").with_design(least_squares=True)
    g = design_scenario(scn, warn=lambda m: None)
    assert "LSQ_APPROX" in g.agent(1).flags and "LSQ_APPROX" in g.agent(4).flags
    assert "LSQ_APPROX" not in g.agent(2).flags
    res = simulate(scn, g, SimConfig(duration=200.0, tick_hz=20.0, publish_hz=10.0))
    for i in scn.ids:
        t, e = res.agents[i].t, res.tracking_norm(i)
        assert e[t < 20].max() > 0.1
        assert e[(t >= 150) & (t < 200)].max() < 1e-6 * e[t < 20].max(), i


@pytest.mark.slow
@pytest.mark.parametrize("semantics", ["network", "paper"])
def test_bisection_matches_the_exact_constant_delay_margin(scn_a, gains_a, semantics):
    """With constant input delays the simulated margin must agree with design.margin's
    exact one, up to the sampling: one tick of transport plus a held command in network
    semantics; in paper semantics the grid release adds up to two publication periods
    (the sample is up to one period older than t - tau, and held for one more)."""
    from design.margin import delay_margin
    from design.transforms import with_semantics

    scn = with_semantics(without_disturbances(scn_a), semantics)
    scn = scn.replace(links=tuple(lk.replace(profile=Constant(0.5)) if lk.kind == "act" else lk
                                  for lk in scn.links))
    cfg = SimConfig(duration=250.0, tick_hz=40.0, publish_hz=20.0)
    m = input_delay_margins(scn, gains_a, cfg, lo=1.9, hi=2.7, tol=0.03, crit=CONVERGES,
                            agents=(1, 3))
    for i in (1, 3):
        f = scn.follower(i)
        exact = delay_margin(f.A, f.B @ gains_a.agent(i).K1).tau
        print(f"agent {i}: exact {exact:.4f}, simulated {m.lo[i]:.4f}..{m.hi[i]:.4f}")
        hold = 0.0 if semantics == "network" else 2 / cfg.publish_hz
        assert exact - 0.06 - hold <= m.lo[i] <= exact + 0.03, (i, m.lo[i], exact)
        assert m.hi[i] >= exact - 0.03 - hold, (i, m.hi[i], exact)


@pytest.mark.slow
def test_cli_simulate_writes_outputs_and_refuses_bad_input(scn_a, gains_a, tmp_path):
    import subprocess
    import sys

    from design.gains import save_gains
    from agentd_testlib import PAPER_A

    gfile = save_gains(gains_a, tmp_path / "gains.json")
    cmd = [sys.executable, "-m", "agentd.cli", "simulate", str(PAPER_A), "--gains", str(gfile),
           "--duration", "15", "--tick-hz", "20", "--publish-hz", "10", "--out", str(tmp_path / "o")]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "o" / "paper-a.summary.json").exists()
    assert (tmp_path / "o" / "paper-a.rrd").exists()
    assert "agent 1" in p.stdout
    bad = subprocess.run(cmd[:5] + ["--gains", str(tmp_path / "missing.json")], capture_output=True,
                         text=True, timeout=120)
    assert bad.returncode == 2 and "missing.json" in bad.stderr
    bad = subprocess.run(cmd + ["--time-scale", "0.5"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "time_scale" in bad.stderr


def test_an_unstable_loop_is_not_converged(scn_a):
    """Printed gains (exact constant-delay margin about 2.3 s) with tau_u = 3.5: the error grows."""
    scn = with_input_delay(without_disturbances(scn_a), 3.5)
    res = simulate(scn, paper_gains_a(), SimConfig(duration=200.0, tick_hz=20.0, publish_hz=10.0))
    for i in scn.ids:
        v = converged(res, i, ConvergenceCriterion(window=100.0, threshold=math.inf))
        assert not v.converged and v.late > v.early, (i, v)


def test_simulate_cli_reports_its_progress(tmp_path):
    """`agentd simulate` tells on stderr how far it is (a bar on a terminal, plain lines in a
    log, the last at 100 %); --no-progress silences it."""
    import subprocess
    import sys
    from pathlib import Path

    agentd = Path(sys.executable).parent / "agentd"
    args = [str(agentd), "simulate", str(PAPER_A), "--duration", "10", "--no-rrd", "--no-plots",
            "--out", str(tmp_path / "sim")]
    r = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("simulate paper-a: 100 % ("), r.stderr
    r = subprocess.run(args + ["--no-progress"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "simulate paper-a" not in r.stderr, r.stderr
