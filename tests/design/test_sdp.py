"""The direct conic interface: triangle layouts and statuses of both solvers."""

from __future__ import annotations

import numpy as np
import pytest

from design.sdp import probe, solve_affine


def _lmi(x):
    # maximise x0 + 0.1 x1 s.t. [[1, x0, x1], [x0, 2, 0.5], [x1, 0.5, 3]] >= 0: the
    # off-diagonal positions differ between the two triangle layouts, so a layout
    # mistake changes the optimum.
    x = np.atleast_2d(x)
    M = np.zeros((x.shape[0], 3, 3))
    M[:, 0, 0], M[:, 1, 1], M[:, 2, 2] = 1, 2, 3
    M[:, 0, 1] = M[:, 1, 0] = x[:, 0]
    M[:, 0, 2] = M[:, 2, 0] = x[:, 1]
    M[:, 1, 2] = M[:, 2, 1] = 0.5
    return [M]


def _reference():
    # M >= 0 iff v^T S^-1 v <= 1 (Schur complement of the unit entry), v = (x0, x1),
    # S = [[2, 0.5], [0.5, 3]]; the maximum of c^T v over that ellipse is sqrt(c^T S c).
    S = np.array([[2, 0.5], [0.5, 3.0]])
    c = np.array([1.0, 0.1])
    return float(np.sqrt(c @ S @ c))


@pytest.mark.parametrize("solver", ["CLARABEL", "SCS"])
@pytest.mark.parametrize("batched", [False, True])
def test_layout_and_optimum(solver, batched):
    f = _lmi if batched else (lambda x: [m[0] for m in _lmi(x)])
    p = probe(2, f, c=np.array([-1.0, -0.1]), batched=batched)
    status, x = solve_affine(p, solver)
    assert status == "optimal"
    assert x[0] + 0.1 * x[1] == pytest.approx(_reference(), abs=1e-6)
    assert np.linalg.eigvalsh(f(x if not batched else x[None])[0].reshape(3, 3))[0] > -1e-6


def test_infeasible_status():
    # [[x, 1], [1, -x]] >= 0 has no solution.
    def f(x):
        return [np.array([[x[0], 1.0], [1.0, -x[0]]])]

    status, x = solve_affine(probe(1, f), "CLARABEL")
    assert status.startswith("infeasible") and x is None


def test_linear_constraints():
    # minimise x s.t. x - 2 >= 0 and [[x, 0], [0, 1]] >= 0.
    p = probe(1, lambda x: [np.diag([x[0], 1.0])], g=lambda x: np.array([x[0] - 2.0]),
              c=np.array([1.0]))
    status, x = solve_affine(p, "CLARABEL")
    assert status == "optimal" and x[0] == pytest.approx(2.0, abs=1e-6)
