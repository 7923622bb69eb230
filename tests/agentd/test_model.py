"""The agent model against closed forms (plant, observer, law, sample rules)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from agentd.model import Follower, build_agent, observer_maps, plant_maps
from agentd_testlib import (HOMOGENEOUS, K_14, PAPER_A, env, homogeneous_gains,
                            paper_gains_a, run_constant_delay)
from design.exceptions import GainsError
from scenario import load_scenario
from mascore.errors import ConfigError

A0_A = np.array([[0.0, 1.0], [0.0, -1.0]])
DI_A = np.array([[0.0, 1.0], [0.0, 0.0]])   # double integrator
DI_B = np.array([[0.0], [1.0]])


def x0_a(t, x0):
    """Closed form of the leader (a): x1' = x2, x2' = -x2."""
    e = math.exp(-t)
    return np.array([x0[0] + x0[1] * (1 - e), x0[1] * e])


@pytest.fixture(scope="module")
def scn():
    return load_scenario(PAPER_A)


def _di_follower(dt, disturbance=None, in_links=(), A0=A0_A, eps=0.3, K1=None, K2=None):
    return Follower(
        1, DI_A, DI_B, np.eye(2), np.array([0.3, -0.2]), A0,
        np.zeros((1, 2)) if K1 is None else K1, np.zeros((1, 2)) if K2 is None else K2,
        in_links, eps, dt, disturbance, publish_every=1)


def _dist(start, stop, amp, omega, phase):
    # v = [0, amp sin(omega t + phase)]: acts on the velocity
    return SimpleNamespace(start=start, stop=stop, vectors=np.array([[0.0, amp]]),
                           omegas=np.array([omega]), phases=np.array([phase]))


def _run_plant(f, u, ticks):
    st = f.initial_state()
    inbox = [env("act", 1, 0.0, (u,))]
    for k in range(ticks):
        st, _ = f.step(k * f.dt, st, inbox)
        inbox = []
    return st


def _di_closed(t, p0, v0, u, dist=None):
    """Double integrator with constant u and v2 = amp sin(w t + phi) on [start, stop)."""
    p = p0 + v0 * t + 0.5 * u * t * t
    v = v0 + u * t
    if dist is not None:
        a, b = dist.start, min(dist.stop, t)
        if t > a:
            A, w, ph = dist.vectors[0, 1], dist.omegas[0], dist.phases[0]
            # int_a^s sin(w r + ph) dr, and its integral over s in [a, b]
            c_a = math.cos(w * a + ph)
            dv = A * (c_a - math.cos(w * b + ph)) / w
            dp = A * ((b - a) * c_a / w - (math.sin(w * b + ph) - math.sin(w * a + ph)) / w ** 2)
            v += dv
            p += dp + dv * (t - b)
    return np.array([p, v])


def test_plant_step_without_disturbance_matches_closed_form():
    f = _di_follower(0.01)
    st = _run_plant(f, 0.7, 250)
    assert np.allclose(st.x, _di_closed(2.5, 0.3, -0.2, 0.7), rtol=0, atol=1e-12)


@pytest.mark.parametrize("dt", [0.01, 0.0123])
def test_plant_step_with_disturbance_matches_closed_form(dt):
    # Switch-on and switch-off fall inside ticks at both rates.
    d = _dist(0.505, 1.7333, 2.0, 10.0, 0.3)
    f = _di_follower(dt, d)
    ticks = int(round(2.5 / dt))
    st = _run_plant(f, 0.7, ticks)
    want = _di_closed(ticks * dt, 0.3, -0.2, 0.7, d)
    assert np.allclose(st.x, want, rtol=0, atol=1e-11)
    # and while it is on
    ticks = int(1.2 / dt)
    st = _run_plant(f, 0.7, ticks)
    assert np.allclose(st.x, _di_closed(ticks * dt, 0.3, -0.2, 0.7, d), rtol=0, atol=1e-11)


def test_disturbance_exosystem_does_not_drift():
    # 200 s at 200 Hz with the paper's fastest term (20 rad/s): the rotated exosystem
    # state stays on sin/cos of the true phase
    d = _dist(0.0, 1e9, 1.0, 20.0, 0.4)
    dt = 0.005
    f = _di_follower(dt, d)
    st = _run_plant(f, 0.0, 40000)
    assert np.allclose(st.z, [math.sin(20.0 * 200.0 + 0.4), math.cos(20.0 * 200.0 + 0.4)],
                       atol=1e-10)
    assert np.allclose(st.x, _di_closed(200.0, 0.3, -0.2, 0.0, d), rtol=1e-10, atol=1e-9)


def test_plant_step_is_independent_of_tick_rate(scn):
    # The paper's 6-state vehicle with its disturbance switched on at 200 s;
    # start the plant at 199 s by shifting the disturbance (same maths).
    f3 = scn.follower(3)
    d = f3.disturbance
    d_early = SimpleNamespace(start=d.start - 199.3, stop=d.stop, vectors=d.vectors,
                              omegas=d.omegas, phases=d.phases)
    outs = []
    for dt in (0.005, 0.02, 0.1):
        f = Follower(3, f3.A, f3.B, f3.C, f3.x0, scn.leader.A, np.zeros((2, 6)),
                     np.zeros((2, 2)), (), 0.3, dt, d_early)
        st = f.initial_state()
        inbox = [env("act", 3, 0.0, (0.1, -0.2))]
        for k in range(int(round(2.0 / dt))):
            st, _ = f.step(k * dt, st, inbox)
            inbox = []
        outs.append(st.x)
    assert np.allclose(outs[0], outs[1], atol=1e-10) and np.allclose(outs[0], outs[2], atol=1e-10)

    # and against an independent ODE solve
    def rhs(t, x):
        v = d_early.vectors.T @ np.sin(d_early.omegas * t + d_early.phases) if t >= d_early.start else 0
        return f3.A @ x + f3.B @ np.array([0.1, -0.2]) + v

    ref = solve_ivp(rhs, (0.0, d_early.start), f3.x0, rtol=1e-12, atol=1e-13).y[:, -1]
    ref = solve_ivp(rhs, (d_early.start, 2.0), ref, rtol=1e-12, atol=1e-13, max_step=0.002).y[:, -1]
    assert np.allclose(outs[0], ref, atol=1e-8)


def test_plant_maps_are_the_exact_exponential():
    A = np.array([[0.0, 1.0], [-2.0, -0.3]])
    B = np.array([[0.0], [1.0]])
    pm = plant_maps(A, B, 0.37)
    assert np.allclose(pm.Ad, expm(A * 0.37))
    # Gu = int_0^h e^{A s} ds B = A^{-1} (e^{Ah} - I) B for invertible A
    assert np.allclose(pm.Gu, np.linalg.solve(A, (expm(A * 0.37) - np.eye(2)) @ B))


def test_leader_is_exact(scn):
    assert np.allclose(scn.leader.A, [[0, 1], [0, -1]])
    dt = 0.05
    lead = build_agent(scn, 0, None, dt, publish_every=2)
    st = lead.initial_state()
    for k in range(101):
        st, out = lead.step(k * dt, st, [])
        if k % 2 == 0:
            assert [o.kind for o in out] == ["obs", "tel"]
            assert np.allclose(out[0].x, x0_a(k * dt, scn.leader.x0), atol=1e-12)
        else:
            assert out == []
    assert np.allclose(st.x, x0_a(101 * dt, scn.leader.x0), atol=1e-12)


def test_observer_single_link_constant_delay_matches_closed_form(scn):
    """Leader -> 1 with constant delay tau: the prediction e^{A0 tau} x0(t - tau) is
    x0(t), so xi_1(t) = (1 - e^{-eps (t - tau)}) x0(t) for t >= tau, 0 before."""
    dt, tau, eps = 0.01, 0.73, 0.3
    lead = build_agent(scn, 0, None, dt, publish_every=3)
    f = Follower(1, DI_A, DI_B, np.eye(2), np.zeros(2), scn.leader.A, np.zeros((1, 2)),
                 np.zeros((1, 2)), ((0, 1.0),), eps, dt, publish_every=3)
    errs = []

    def rec(k, t, states):
        t1 = (k + 1) * dt
        x0 = x0_a(t1, scn.leader.x0)
        want = (1 - math.exp(-eps * (t1 - tau))) * x0 if t1 >= tau else np.zeros(2)
        errs.append(np.abs(states[1].xi - want).max())

    run_constant_delay({0: lead, 1: f}, {("obs", 0, 1): tau}, 3000, dt, rec)
    assert max(errs) < 1e-12


def test_observer_chain_accuracy_at_the_paper_epsilon(scn):
    """Leader -> 1 -> 2, both delays tau.  Continuous closed form for agent 2:
    xi_2(t) = (1 - (1 + eps s) e^{-eps s}) x0(t), s = t - 2 tau.  Agent 1's samples are
    held between publications, so the discrete observer differs by O(eps h) with
    h = publish period + dt; at the paper's eps = 0.3 and the default rates
    (200 Hz ticks, 100 Hz publication) that is below 0.3 * 0.015 relative to |x0|."""
    dt, every, tau, eps = 0.005, 2, 1.0, 0.3
    A0 = scn.leader.A
    lead = build_agent(scn, 0, None, dt, publish_every=every)

    def fol(i, src):
        return Follower(i, DI_A, DI_B, np.eye(2), np.zeros(2), A0, np.zeros((1, 2)),
                        np.zeros((1, 2)), ((src, 1.0),), eps, dt, publish_every=every)

    rel = []

    def rec(k, t, states):
        t1 = (k + 1) * dt
        s = t1 - 2 * tau
        x0 = x0_a(t1, scn.leader.x0)
        want = (1 - (1 + eps * s) * math.exp(-eps * s)) * x0 if s >= 0 else np.zeros(2)
        rel.append(np.linalg.norm(states[2].xi - want) / np.linalg.norm(x0))

    run_constant_delay({0: lead, 1: fol(1, 0), 2: fol(2, 1)},
                       {("obs", 0, 1): tau, ("obs", 1, 2): tau}, 4000, dt, rec)
    assert max(rel) < eps * (every * dt + dt)
    assert max(rel) > 0.0          # held samples do make a (small) difference


def test_observer_prediction_and_step_exact():
    eps, dt = 0.3, 0.01
    f = _di_follower(dt, in_links=((0, 1.0),), A0=A0_A, eps=eps)
    st = f.initial_state()
    st.xi[:] = [0.4, -0.1]
    xj = np.array([1.0, 0.5])
    # sample sent at t = 0.02 (on the grid), processed at t = 0.37; then one at an
    # off-grid send time
    for k in range(37):
        st, _ = f.step(k * dt, st, [])
    xi0 = st.xi.copy()
    st, _ = f.step(0.37, st, [env("obs", 0, 0.02, xj)])
    w = expm(A0_A * 0.35) @ xj
    assert np.allclose(st.W[0], expm(A0_A * dt) @ w, atol=1e-13)

    def rhs(t, z):
        xi, ww = z[:2], z[2:]
        return np.concatenate([A0_A @ xi + eps * (ww - xi), A0_A @ ww])

    ref = solve_ivp(rhs, (0, dt), np.concatenate([xi0, w]), rtol=1e-13, atol=1e-14).y[:2, -1]
    assert np.allclose(st.xi, ref, atol=1e-11)
    off = f.off_grid_predictions
    assert off == 0
    st, _ = f.step(0.38, st, [env("obs", 0, 0.123456789, xj)])
    assert st.sample_t_ns[0] == 123_456_789
    assert f.off_grid_predictions == off + 1
    assert np.allclose(st.W[0], expm(A0_A * (0.39 - 0.123456789)) @ xj, atol=1e-12)
    assert f.ages(st)[0] == pytest.approx(0.39 - 0.123456789, abs=1e-9)


def test_observer_maps_limit_without_coupling():
    E0 = expm(A0_A * 0.1)
    om = observer_maps(E0, 0.0, 0.3, 0.1)
    assert np.allclose(om.F, E0) and np.allclose(om.G, E0 * 0.03)


def test_control_law_and_feedforward(scn):
    g = paper_gains_a()
    f = build_agent(scn, 2, g, 0.01)
    ag = g.agent(2)
    assert np.allclose(ag.K2, ag.U - ag.K1 @ ag.X)
    st = f.initial_state()
    st.xi[:] = [0.3, -0.7]
    st, out = f.step(0.0, st, [])
    u_want = ag.K1 @ scn.follower(2).x0 + ag.K2 @ np.array([0.3, -0.7])
    act = [o for o in out if o.kind == "act"][0]
    assert np.allclose(act.x, u_want, atol=1e-15)
    tel = [o for o in out if o.kind == "tel"][0]
    assert np.allclose(tel.aux["u"], u_want) and np.allclose(tel.aux["u_applied"], 0)
    # on the regulator manifold x = X xi the law is the feed-forward u = U xi
    xi = np.array([0.8, -0.25])
    st = f.initial_state()
    st.x, st.xi = ag.X @ xi, xi
    st, out = f.step(0.0, st, [])
    act = [o for o in out if o.kind == "act"][0]
    assert np.allclose(act.x, ag.U @ xi, atol=1e-14) and np.allclose(st.u, act.x)


def test_homogeneous_law_is_k_times_x_minus_xi():
    scn = load_scenario(HOMOGENEOUS)
    f = build_agent(scn, 3, homogeneous_gains(), 0.01)
    x, xi = np.array([0.1, 0.2, -0.3]), np.array([-0.4, 0.5, 0.6])
    st = f.initial_state()
    st.x, st.xi = x, xi
    st, out = f.step(0.0, st, [])
    (act,) = [o for o in out if o.kind == "act"]
    assert np.allclose(act.x, K_14 @ (x - xi), atol=1e-15)
    assert not np.allclose(act.x, K_14 @ (x + xi))       # the sign of the xi term matters
    assert np.array_equal(f.A0, scn.follower(3).A)


def test_freshest_sample_rule_under_reordering(scn):
    """Network semantics: the freshest sample by send time is held."""
    from design.transforms import with_semantics

    scn = with_semantics(scn, "network")
    f = build_agent(scn, 1, paper_gains_a(), 0.01)   # in-links 0 and 4
    st = f.initial_state()
    a, b, c = np.array([1.0, 0.0]), np.array([2.0, 0.0]), np.array([3.0, 0.0])
    # newest first, then two overtaken packets and a duplicate
    inbox = [env("obs", 0, 0.03, c), env("obs", 0, 0.01, a), env("obs", 0, 0.02, b),
             env("obs", 0, 0.03, b)]
    st, _ = f.step(0.0, st, [])
    st, _ = f.step(0.01, st, [])
    st, _ = f.step(0.02, st, [])
    st, _ = f.step(0.03, st, inbox)
    assert st.sample_t_ns[0] == int(0.03e9)
    assert np.allclose(st.W[0], expm(scn.leader.A * 0.01) @ c)
    assert st.stale["obs_0"] == 3
    # an older packet arriving a tick later does not replace it either
    st, _ = f.step(0.04, st, [env("obs", 0, 0.025, a)])
    assert st.sample_t_ns[0] == int(0.03e9) and st.stale["obs_0"] == 4
    # a newer one does
    st, _ = f.step(0.05, st, [env("obs", 0, 0.045, a)])
    assert st.sample_t_ns[0] == int(0.045e9)
    # the same rule for the actuation command
    st, _ = f.step(0.06, st, [env("act", 1, 0.05, [0.5]), env("act", 1, 0.04, [9.0])])
    assert np.allclose(st.u_applied, [0.5]) and st.stale["act"] == 1
    # and messages not for this agent are counted, not used
    st, _ = f.step(0.07, st, [env("obs", 3, 0.06, a), env("act", 2, 0.06, [1.0])])
    assert st.unexpected == 2


def test_latest_delivered_rule_in_paper_semantics(scn):
    """Paper semantics: the sample held is the latest delivered, also an older one
    (t - tau(t) running backwards); the same sample again is stale."""
    f = build_agent(scn, 1, paper_gains_a(), 0.01)   # in-links 0 and 4, all paper
    assert f.latest_delivered == {0, 4, "act"}
    st = f.initial_state()
    a, b = np.array([1.0, 0.0]), np.array([2.0, 0.0])
    st, _ = f.step(0.0, st, [env("obs", 0, 0.0, a)])
    st, _ = f.step(0.01, st, [env("obs", 0, 0.005, b)])
    assert st.sample_t_ns[0] == int(0.005e9)
    st, _ = f.step(0.02, st, [env("obs", 0, 0.0, a)])            # backwards: taken
    assert st.sample_t_ns[0] == 0
    assert np.allclose(st.W[0], expm(scn.leader.A * 0.02) @ a)
    st, _ = f.step(0.03, st, [env("obs", 0, 0.0, a)])            # the same again: stale
    assert st.stale["obs_0"] == 1
    st, _ = f.step(0.04, st, [env("act", 1, 0.03, [0.5])])
    st, _ = f.step(0.05, st, [env("act", 1, 0.02, [0.7])])       # older command: applied
    assert np.allclose(st.u_applied, [0.7])


def test_missing_sample_rule(scn):
    """Agent 1 has in-links 0 and 4; with only the leader's sample the observer is the
    single-link observer (a_14 dropped from the sum and from the -xi term)."""
    dt, eps = 0.01, scn.observer.epsilon
    f = build_agent(scn, 1, paper_gains_a(), dt)
    st = f.initial_state()
    st.xi[:] = [0.2, -0.3]
    # no sample at all: xi' = A0 xi
    for k in range(10):
        st, out = f.step(k * dt, st, [])
        if out:
            assert not any(key.startswith("age_") for key in out[2].aux)
    assert np.allclose(st.xi, expm(scn.leader.A * 0.1) @ np.array([0.2, -0.3]), atol=1e-13)
    assert np.all(st.aw == 0)
    # leader sample only: c = eps * a_10, S = a_10 w_0
    x0 = np.array([1.0, 0.5])
    xi_before = st.xi.copy()
    st, out = f.step(0.1, st, [env("obs", 0, 0.05, x0)])      # tick 10: a publish tick
    w = expm(scn.leader.A * 0.05) @ x0
    om = observer_maps(expm(scn.leader.A * dt), eps * 1.0, eps, dt)
    assert np.allclose(st.xi, om.F @ xi_before + om.G @ w, atol=1e-14)
    assert np.allclose(st.aw, [1.0, 0.0])
    tel = out[2].aux
    assert "age_0" in tel and "age_4" not in tel and tel["age_0"][0] == pytest.approx(0.05)


def test_publish_every_and_outbox(scn):
    f = build_agent(scn, 4, paper_gains_a(), 0.005)
    assert f.publish_every == 2                      # 200 Hz ticks, 100 Hz publication
    assert f.dims == {("obs", 2): 2, ("act", 4): 1}
    assert f.in_links == (2,)
    st = f.initial_state()
    kinds = []
    for k in range(4):
        st, out = f.step(k * 0.005, st, [])
        kinds.append([o.kind for o in out])
    assert kinds == [["obs", "act", "tel"], [], ["obs", "act", "tel"], []]


def test_refusals(scn):
    with pytest.raises(ConfigError, match="agent: 7 is not in scenario"):
        build_agent(scn, 7, paper_gains_a(), 0.01)
    bad = paper_gains_a()
    bad.agents[2] = bad.agents[1]                    # 1x3 gains for a 2x4 plant
    with pytest.raises(GainsError, match="K1 is 1x3, expected 2x4"):
        build_agent(scn, 2, bad, 0.01)
    with pytest.raises(GainsError, match="needs gains"):
        build_agent(scn, 2, None, 0.01)
    with pytest.raises(ConfigError, match="dt"):
        build_agent(scn, 0, None, 0.0)
    f = build_agent(scn, 2, paper_gains_a(), 0.01)
    with pytest.raises(ValueError, match="consecutive"):
        f.step(0.02, f.initial_state(), [])


def test_state_copy_is_independent(scn):
    f = build_agent(scn, 2, paper_gains_a(), 0.01)
    st = f.initial_state()
    snap = st.copy()
    st, _ = f.step(0.0, st, [env("obs", 1, 0.0, [1.0, 1.0])])
    assert snap.k == 0 and snap.sample_t_ns == [-1, -1] and np.all(snap.W == 0)


def test_state_layout_offsets_partition_the_state_vector():
    from agentd.state import AgentState, StateLayout

    lay = StateLayout(n=3, n0=2, L=2, p=1, nz=4)
    assert (lay.xi_at, lay.W_at, lay.u_at, lay.z_at, lay.size) == (3, 5, 9, 10, 14)
    st = AgentState(0, np.arange(14.0), lay)
    parts = [st.x, st.xi, st.W.ravel(), st.u_applied, st.z]
    assert np.array_equal(np.concatenate(parts), np.arange(14.0))
    st.u_applied = [-1.0]
    assert st.s[9] == -1.0                            # views write through
    leader = StateLayout(n=2)
    assert (leader.xi_at, leader.W_at, leader.u_at, leader.z_at, leader.size) == (2, 2, 2, 2, 2)
    assert lay == StateLayout(3, 2, 2, 1, 4) and lay != leader
