"""Algorithms 1 and 2: certified gains, certificates, infeasibility, best effort."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from design.exceptions import InfeasibleError, SolverError
from design.lmi import (CERTIFIED, UNCERTIFIED, LmiParams, SolverOptions, certify,
                        phi2_matrix, solve_lmi)
from design.margin import delay_margin

from design_paper import plant_1, plant_2, plant_3

PAPER_K = {
    1: np.array([[-0.0949, -0.5737, -0.2657]]),
    2: np.array([[-0.0953, 0, -0.5383, 0], [0, -0.0953, 0, -0.5383]]),
    3: np.array([[-0.0477, -0.0444, 0.0171, -0.1478, -0.1336, 0.0096],
                 [-0.0444, -0.0477, -0.0171, -0.1336, -0.1478, -0.0096]]),
}
PLANTS = {1: plant_1, 2: plant_2, 3: plant_3}
PAPER = LmiParams(tau_bar=0.9, tau_hat=0.8, delta=0.1, varepsilon=0.3)


@pytest.fixture(scope="module")
def alg1():
    return {k: solve_lmi(*PLANTS[k](), PAPER) for k in PLANTS}


@pytest.mark.parametrize("k", [1, 2, 3])
def test_algorithm1_paper_gains(alg1, k):
    A, B = PLANTS[k]()
    r = alg1[k]
    c = r.certificate
    assert c.status == CERTIFIED and c.certified and c.solver_status == "optimal"
    assert c.max_eig_phi2 <= -1e-4 and c.min_eig_phi2p >= 0 and c.min_eig_pos >= 1e-4
    Kp = PAPER_K[k]
    assert r.K.shape == Kp.shape
    big = np.abs(Kp) > 1e-3
    # Same structure (zeros where the paper has zeros) and signs ...
    assert np.all(np.abs(r.K[~big]) < 1e-6)
    assert np.all(np.sign(r.K[big]) == np.sign(Kp[big]))
    # ... and the same magnitudes within 30 % (a feasibility problem: another
    # solver returns another feasible point).
    rel = np.abs(r.K[big] - Kp[big]) / np.abs(Kp[big])
    assert rel.max() < 0.30, rel
    # Stable closed loop at zero delay, and the exact constant-delay margin is at
    # least the certified bound (the LMIs cover constant delays in [0, tau_bar]).
    assert np.max(np.linalg.eigvals(A + B @ r.K).real) < 0
    m = delay_margin(A, B @ r.K)
    assert m.tau > PAPER.tau_bar
    # The paper's own gains also stabilise and tolerate more than tau_bar.
    assert delay_margin(A, B @ Kp).tau > PAPER.tau_bar
    # The reported bound is gamma / (2 delta lambda_min(P)).
    assert c.bound == pytest.approx(c.gamma / (2 * 0.1 * c.lambda_min_P), rel=1e-12)


def test_agent2_gain_is_decoupled(alg1):
    K = alg1[2].K
    assert K[0, 0] == pytest.approx(K[1, 1], rel=1e-3) and K[0, 2] == pytest.approx(K[1, 3],
                                                                                    rel=1e-3)


def test_certificate_is_recomputed(alg1):
    A, B = plant_1()
    r = alg1[1]
    v = r.variables
    np.testing.assert_allclose(np.linalg.eigvalsh(phi2_matrix(A, B, v, PAPER))[-1],
                               r.certificate.max_eig_phi2, rtol=1e-9)
    # Tampering with a variable breaks the certificate.
    bad = dataclasses.replace(v, M=v.M * 0.0 + np.eye(3) * 1e-9)
    _, cert = certify(A, B, bad, PAPER, solver="x", solver_status="optimal")
    assert cert.status == UNCERTIFIED and cert.reasons
    # An inaccurate solver status alone prevents certification.
    _, cert = certify(A, B, v, PAPER, solver="x", solver_status="optimal_inaccurate")
    assert not cert.certified and "optimal_inaccurate" in cert.reasons[0]


def test_infeasible_raises_with_status():
    """The solver's proof of infeasibility, and its status, reach the error: Clarabel
    reports this problem ``AlmostPrimalInfeasible`` (``infeasible_inaccurate``), never an
    inaccurate optimum.  Checked by breaking solve_lmi to raise the infeasible case with
    status "optimal_inaccurate": it fails."""
    A, B = plant_1()
    with pytest.raises(InfeasibleError) as ei:
        solve_lmi(A, B, dataclasses.replace(PAPER, tau_bar=3.0))
    assert ei.value.status in ("infeasible", "infeasible_inaccurate")
    assert str(ei.value) == (f"LMIs infeasible at tau_bar = 3 (algorithm 1; CLARABEL reports "
                             f"{ei.value.status})")


@pytest.mark.parametrize("statuses, error, status, text", [
    # a proof of infeasibility from the first solver: raised at once, the fallback unused
    (["infeasible"], InfeasibleError, "infeasible", "CLARABEL reports infeasible"),
    (["infeasible_inaccurate"], InfeasibleError, "infeasible_inaccurate",
     "CLARABEL reports infeasible_inaccurate"),
    (["solver_error (x)", "infeasible"], InfeasibleError, "infeasible", "SCS reports infeasible"),
    # inaccurate optima only: not certifiable, a status of its own
    (["optimal_inaccurate", "optimal_inaccurate"], InfeasibleError, "optimal_inaccurate",
     "LMIs not certifiable at tau_bar = 0.9"),
    # nothing usable: not an infeasibility at all
    (["solver_error (x)", "unbounded"], SolverError, None, "no usable solution"),
])
def test_solver_statuses_map_to_the_errors(monkeypatch, statuses, error, status, text):
    """solve_lmi's mapping of the conic solvers' statuses (design.sdp) to its errors.
    Checked by breaking solve_lmi to raise the infeasible case with status
    "optimal_inaccurate": it fails."""
    import design.sdp

    asked = []

    def fake(prob, solver):
        asked.append(solver)
        return statuses[len(asked) - 1], None

    monkeypatch.setattr(design.sdp, "solve_affine", fake)
    A, B = plant_1()
    with pytest.raises(error) as ei:
        solve_lmi(A, B, PAPER)
    assert type(ei.value) is error
    assert asked == ["CLARABEL", "SCS"][:len(statuses)]
    if status is not None:
        assert ei.value.status == status
    assert text in str(ei.value)


def test_best_effort_flags_uncertified():
    A, B = plant_2()
    r = solve_lmi(A, B, dataclasses.replace(PAPER, tau_bar=2.4),
                  SolverOptions(best_effort=True, radius=1e4))
    c = r.certificate
    assert c.status == UNCERTIFIED and c.t is not None and c.t > 0
    assert c.max_eig_phi2 == pytest.approx(c.t, abs=1e-5)
    assert np.all(np.isfinite(r.K))


def test_q_zero_for_fast_delays():
    A, B = plant_1()
    r = solve_lmi(A, B, dataclasses.replace(PAPER, tau_hat=1.2, tau_bar=0.5))
    assert r.certificate.certified and np.all(r.variables.Qbar == 0)


def test_algorithm2_certified_and_bounded():
    A, B = plant_1()
    chi = 2.5e5
    r = solve_lmi(A, B, LmiParams(0.9, 0.8, 0.1, 0.3, algorithm=2, chi=chi))
    c = r.certificate
    assert c.certified and c.mu is not None
    assert c.gamma ** 2 + c.mu ** 2 <= 4 * 0.1 * chi * (1 + 1e-6)
    assert c.bound <= chi * (1 + 1e-6)


def test_algorithm2_cannot_enlarge_feasible_set():
    # At a tau_bar where Algorithm 1 is infeasible, Algorithm 2 is too, whatever chi.
    A, B = plant_1()
    for chi in (1e5, 2.5e5):
        with pytest.raises(InfeasibleError):
            solve_lmi(A, B, LmiParams(1.2, 0.8, 0.1, 0.3, algorithm=2, chi=chi))
    with pytest.raises(InfeasibleError):
        solve_lmi(A, B, LmiParams(1.2, 0.8, 0.1, 0.3))


def test_params_validated():
    with pytest.raises(ValueError):
        LmiParams(-1, 0.8, 0.1, 0.3)
    with pytest.raises(ValueError):
        LmiParams(1, 0.8, 0.1, 0.3, algorithm=2)


@pytest.mark.parametrize("prm,opt", [
    (PAPER, {}),
    (LmiParams(0.9, 0.8, 0.1, 0.3, algorithm=2, chi=2.5e5), {}),
    (LmiParams(2.4, 0.8, 0.1, 0.3), {"best_effort": True, "radius": 1e4}),
])
def test_direct_backend_matches_cvxpy_model(prm, opt):
    # Two independent constructions of the same conic problem (numpy probing of
    # phi2_matrix vs the cvxpy expression tree) give the same point.
    A, B = plant_1()
    rd = solve_lmi(A, B, prm, SolverOptions(backend="direct", **opt))
    rc = solve_lmi(A, B, prm, SolverOptions(backend="cvxpy", **opt))
    assert rd.certificate.status == rc.certificate.status
    np.testing.assert_allclose(rd.K, rc.K, rtol=2e-2, atol=1e-4)
    assert rd.certificate.max_eig_phi2 == pytest.approx(rc.certificate.max_eig_phi2, abs=2e-3)


def test_scs_backend_solves():
    A, B = plant_1()
    r = solve_lmi(A, B, PAPER, SolverOptions(solver="SCS", fallback=None))
    assert r.certificate.solver == "SCS" and r.certificate.certified
