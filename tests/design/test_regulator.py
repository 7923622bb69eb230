"""Regulator equations: the paper's printed X_i, U_i for leader matrices (a), (b), (c)."""

from __future__ import annotations

import numpy as np
import pytest

from design.exceptions import RegulatorError
from design.regulator import regulator_residual, solve_regulator

from design_paper import plant_1, plant_2, plant_3

C1 = np.hstack([np.eye(2), np.zeros((2, 1))])
C2 = np.hstack([np.eye(2), np.zeros((2, 2))])
C3 = np.hstack([np.eye(2), np.zeros((2, 4))])
C0 = np.eye(2)
A0 = {"a": np.array([[0, 1], [0, -1.0]]), "b": np.array([[-1, 1], [0, -1.0]]),
      "c": np.array([[0, 1], [0, 0.0]])}

# The paper's printed solutions (Section "Simulations").
PRINTED = {
    ("a", 1): (np.array([[1, 0], [0, 1], [0, -1]]), np.array([[0, -0.5]])),
    ("a", 2): (np.array([[1, 0], [0, 1], [0, 1], [0, -1]]), np.array([[0, -1], [0, 1]])),
    ("a", 3): (np.array([[1, 0], [0, 1], [0, 3.9925], [0, 1], [0, -1], [0, -3.9925]]),
               np.array([[0, 0.0426], [0, -0.0426]])),
    ("b", 1): (np.array([[0.7273, -0.0909], [-0.3637, 0.9090], [0.3631, -1.2731]]),
               np.array([[0.1822, -0.4540]])),
    ("b", 2): (np.array([[1, 0], [0, 1], [-1, 1], [0, -1]]), np.array([[1, -2], [0, 1]])),
    ("b", 3): (np.array([[1, 0], [0, 1], [-1.9963, 6.4888], [-1, 1], [0, -1], [1.9963, -8.4850]]),
               np.array([[0.1904, -0.2091], [0.2331, -0.3205]])),
    ("c", 1): (np.array([[1, 0], [0, 1], [0, 0]]), np.array([[0, 0]])),
    ("c", 2): (np.array([[1, 0], [0.0001, 1], [0.0001, 1], [0.0001, -0.0001]]),
               np.array([[0, 0], [0, 0]])),
    ("c", 3): (np.array([[1, 0], [0, 1], [0, -0.5], [0, 1], [0, 0], [0, 0]]),
               np.array([[0, 0.0530], [0, 0.0531]])),
}
PLANTS = {1: (*plant_1(), C1), 2: (*plant_2(), C2), 3: (*plant_3(), C3)}
# Printed to 4 decimals, and case (c) agent 2 carries +-0.0001 noise.
ATOL = 1.5e-4


@pytest.mark.parametrize("case,agent", [k for k in PRINTED if k[0] in "ac"])
def test_printed_solutions_recovered(case, agent):
    A, B, C = PLANTS[agent]
    s = solve_regulator(A, B, C, A0[case], C0)
    Xp, Up = PRINTED[(case, agent)]
    assert s.exact and s.residual < 1e-10
    assert s.unique, "the regulator solution is unique for these plants"
    np.testing.assert_allclose(s.X, Xp, atol=ATOL)
    np.testing.assert_allclose(s.U, Up, atol=ATOL)
    # The printed solution also satisfies the equations to its printed digits.
    assert regulator_residual(A, B, C, A0[case], C0, Xp, Up) < 6e-3  # B3 entries ~28.7


@pytest.mark.parametrize("agent", [2, 3])
def test_case_b_solvable_agents(agent):
    A, B, C = PLANTS[agent]
    s = solve_regulator(A, B, C, A0["b"], C0)
    Xp, Up = PRINTED[("b", agent)]
    np.testing.assert_allclose(s.X, Xp, atol=ATOL)
    np.testing.assert_allclose(s.U, Up, atol=ATOL)


def test_case_b_agents_1_4_refused_with_residual():
    A, B, C = PLANTS[1]
    with pytest.raises(RegulatorError) as ei:
        solve_regulator(A, B, C, A0["b"], C0, agent=1)
    res = ei.value.residual
    assert "follower 1" in str(ei.value) and "residual" in str(ei.value)
    # The least-squares minimum: no (X, U) does better, and the paper's printed guess
    # (its first equation is off by 0.36) is the same least-squares point.
    Xp, Up = PRINTED[("b", 1)]
    paper = regulator_residual(A, B, C, A0["b"], C0, Xp, Up)
    assert res == pytest.approx(0.6030, abs=2e-3)
    assert res <= paper + 1e-12
    assert abs((Xp @ A0["b"] - A @ Xp - B @ Up)[0, 0]) == pytest.approx(0.36, abs=0.01)
    rng = np.random.default_rng(0)
    s = solve_regulator(A, B, C, A0["b"], C0, least_squares=True)
    for _ in range(50):
        dX, dU = rng.normal(size=s.X.shape) * 0.01, rng.normal(size=s.U.shape) * 0.01
        assert regulator_residual(A, B, C, A0["b"], C0, s.X + dX, s.U + dU) >= res - 1e-12


def test_least_squares_is_flagged():
    A, B, C = PLANTS[1]
    s = solve_regulator(A, B, C, A0["b"], C0, least_squares=True)
    assert not s.exact and s.flag == "LSQ_APPROX" and s.residual > 0.5


def test_non_unique_solution_reports_rank():
    # Two identical inputs: U is not unique (U1 + U2 is), X is.
    A = np.array([[0, 1], [0, 0.0]])
    B = np.array([[0, 0], [1, 1.0]])
    C = np.array([[1, 0.0]])
    A0_ = np.array([[0, 1], [-1, 0.0]])
    C0_ = np.array([[1, 0.0]])
    s = solve_regulator(A, B, C, A0_, C0_)
    assert s.exact and not s.unique and s.rank < s.unknowns
    assert regulator_residual(A, B, C, A0_, C0_, s.X, s.U) < 1e-12
