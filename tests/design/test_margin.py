"""Exact constant-delay margin: the public benchmarks of NOTES.md and edge cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from design.margin import FINITE, STABLE_ALL_DELAYS, UNSTABLE_AT_ZERO, delay_margin


def _rightmost_root(A, A1, tau, m=60):
    """Rightmost characteristic root by a Pade-free spectral method: Chebyshev
    collocation of the solution operator's generator (independent check)."""
    n = A.shape[0]
    # Chebyshev differentiation matrix on [-tau, 0].
    N = m
    x = np.cos(np.pi * np.arange(N + 1) / N)
    c = np.hstack([2, np.ones(N - 1), 2]) * (-1) ** np.arange(N + 1)
    X = np.tile(x, (N + 1, 1)).T
    dX = X - X.T
    D = np.outer(c, 1 / c) / (dX + np.eye(N + 1))
    D = D - np.diag(D.sum(axis=1))
    D = D * (2 / tau)                     # map [-1, 1] -> [-tau, 0]
    big = np.kron(D, np.eye(n))
    # Row block 0 (theta = 0): the DDE; x[0] is theta = 0, x[N] is theta = -tau.
    big[:n, :] = 0
    big[:n, :n] = A
    big[:n, N * n:] = A1
    ev = np.linalg.eigvals(big)
    return ev[np.argmax(ev.real)]


def test_gu_kharitonov_chen_benchmark():
    A = np.array([[-2, 0], [0, -0.9]])
    A1 = np.array([[-1, 0], [-1, -1]])
    m = delay_margin(A, A1)
    assert m.status == FINITE
    assert m.tau == pytest.approx(6.17258, abs=1e-4)
    assert m.omega == pytest.approx(0.43589, abs=1e-4)
    # Independently: just below the margin stable, just above unstable.
    assert _rightmost_root(A, A1, m.tau - 0.05).real < 0
    assert _rightmost_root(A, A1, m.tau + 0.05).real > 0


def test_scalar_pi_over_two():
    m = delay_margin(np.array([[0.0]]), np.array([[-1.0]]))
    assert m.status == FINITE
    assert m.tau == pytest.approx(math.pi / 2, abs=1e-4)
    assert m.omega == pytest.approx(1.0, abs=1e-6)


def test_stable_for_all_delays():
    m = delay_margin(np.array([[-2.0]]), np.array([[1.0]]))
    assert m.status == STABLE_ALL_DELAYS and math.isinf(m.tau)


def test_unstable_at_zero_delay():
    m = delay_margin(np.array([[1.0]]), np.array([[-0.5]]))
    assert m.status == UNSTABLE_AT_ZERO and m.tau == 0.0


def test_rank_deficient_delay_term():
    # A1 = B K with rank 1 (the shape of every follower's closed loop).
    A = np.array([[0, 1.0], [0, 0]])
    B = np.array([[0], [1.0]])
    K = np.array([[-1.0, -1.5]])
    m = delay_margin(A, B @ K)
    assert m.status == FINITE and 0 < m.tau < 10
    assert _rightmost_root(A, B @ K, m.tau * 0.97).real < 0
    assert _rightmost_root(A, B @ K, m.tau * 1.03).real > 0
