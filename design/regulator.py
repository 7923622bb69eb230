"""Output regulation equations (Assumption 5 of the paper, eq. ``output_regulation1``).

For every follower ``i`` find ``(X_i, U_i)`` with::

    X A0 = A X + B U,     C0 = C X.

The equations are linear in ``(X, U)``.  With column-major ``vec``::

    [ A0^T (x) I_n - I_m (x) A    -(I_m (x) B) ] [vec X]   [   0    ]
    [ I_m (x) C                    0           ] [vec U] = [vec C0 ]

which is solved by least squares (minimum-norm solution).  The equations are
declared *solved* only when the residual is at rounding level; otherwise
:class:`~design.exceptions.RegulatorError` carries the least-squares residual,
unless the least-squares approximation was asked for explicitly, in which case
the result is flagged ``LSQ_APPROX``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from design.exceptions import RegulatorError

__all__ = ["RegulatorSolution", "solve_regulator", "regulator_residual", "REGULATOR_RTOL"]

#: Relative residual below which the equations count as solved exactly.
REGULATOR_RTOL = 1e-9


@dataclass(frozen=True)
class RegulatorSolution:
    """A solution ``(X, U)`` of the regulator equations.

    Attributes
    ----------
    X, U : ndarray
        ``n x m`` and ``p x m`` (``m`` = leader state size).
    residual : float
        Frobenius norm of ``[X A0 - A X - B U, C X - C0]``.
    rank : int
        Rank of the vectorised linear system.
    unknowns : int
        Number of unknowns ``(n + p) m``; the solution is unique iff ``rank == unknowns``.
    exact : bool
        Residual at rounding level.  ``False`` only with ``least_squares=True``
        (the ``LSQ_APPROX`` flag).
    """

    X: np.ndarray
    U: np.ndarray
    residual: float
    rank: int
    unknowns: int
    exact: bool

    @property
    def unique(self) -> bool:
        return self.rank == self.unknowns

    @property
    def flag(self) -> str | None:
        return None if self.exact else "LSQ_APPROX"


def regulator_residual(A: np.ndarray, B: np.ndarray, C: np.ndarray, A0: np.ndarray,
                       C0: np.ndarray, X: np.ndarray, U: np.ndarray) -> float:
    """Frobenius norm of ``[X A0 - A X - B U, C X - C0]``."""
    r1 = X @ A0 - A @ X - B @ U
    r2 = C @ X - C0
    return float(np.sqrt(np.sum(r1 ** 2) + np.sum(r2 ** 2)))


def solve_regulator(A: np.ndarray, B: np.ndarray, C: np.ndarray, A0: np.ndarray,
                    C0: np.ndarray, *, least_squares: bool = False,
                    agent: int | str | None = None,
                    rtol: float = REGULATOR_RTOL) -> RegulatorSolution:
    """Solve ``X A0 = A X + B U, C0 = C X`` exactly (or refuse).

    Parameters
    ----------
    A, B, C : ndarray
        The follower's ``n x n``, ``n x p``, ``q x n`` matrices.
    A0, C0 : ndarray
        The leader's ``m x m`` and ``q x m`` matrices.
    least_squares : bool
        Accept an inexact least-squares solution (flagged ``LSQ_APPROX``).
    agent : int or str, optional
        Named in the error message.
    rtol : float
        The equations count as solved when the residual is below
        ``rtol * max(1, ||system||_F * ||solution||, ||C0||_F)``.

    Returns
    -------
    RegulatorSolution

    Raises
    ------
    RegulatorError
        No exact solution (and ``least_squares`` is false); ``.residual`` is the
        least-squares residual.
    """
    A, B, C = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, C))
    A0, C0 = (np.atleast_2d(np.asarray(M, float)) for M in (A0, C0))
    n, p = B.shape
    m = A0.shape[0]
    q = C.shape[0]
    if A.shape != (n, n) or C.shape[1] != n or A0.shape != (m, m) or C0.shape != (q, m):
        raise ValueError(f"incompatible shapes A{A.shape} B{B.shape} C{C.shape} "
                         f"A0{A0.shape} C0{C0.shape}")
    In, Im = np.eye(n), np.eye(m)
    G = np.block([
        [np.kron(A0.T, In) - np.kron(Im, A), -np.kron(Im, B)],
        [np.kron(Im, C), np.zeros((q * m, p * m))],
    ])
    h = np.concatenate([np.zeros(n * m), C0.reshape(-1, order="F")])
    z, _, rank, _ = np.linalg.lstsq(G, h, rcond=None)
    X = z[: n * m].reshape((n, m), order="F")
    U = z[n * m:].reshape((p, m), order="F")
    # Snap rounding noise to zero so printed solutions read cleanly.
    scale = max(1.0, float(np.max(np.abs(z))) if z.size else 1.0)
    X = np.where(np.abs(X) < 1e-13 * scale, 0.0, X)
    U = np.where(np.abs(U) < 1e-13 * scale, 0.0, U)
    res = regulator_residual(A, B, C, A0, C0, X, U)
    tol = rtol * max(1.0, np.linalg.norm(G) * np.linalg.norm(z), np.linalg.norm(C0))
    exact = res <= tol
    who = f"follower {agent}: " if agent is not None else ""
    if not exact and not least_squares:
        raise RegulatorError(
            f"{who}regulator equations X A0 = A X + B U, C0 = C X have no exact solution "
            f"(least-squares residual {res:.4g}); use --least-squares to accept the "
            "approximation", res)
    return RegulatorSolution(X=X, U=U, residual=res, rank=int(rank), unknowns=(n + p) * m,
                             exact=bool(exact))
