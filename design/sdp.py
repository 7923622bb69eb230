"""A small direct interface from linear matrix inequalities to Clarabel and SCS.

An LMI problem is given as ``minimise c^T x`` subject to ``G_k(x) >= 0`` (PSD)
for affine symmetric matrix functions ``G_k`` and ``h_j(x) >= 0`` for affine
scalars.  The affine maps are recovered numerically from a numpy evaluation
function by probing it with the zero vector and the unit vectors (exact for
affine maps up to rounding), then written in the solvers' conic standard form
``A x + s = b, s in K`` with the PSD cone in scaled triangular form:

* Clarabel: upper triangle, column by column, off-diagonals times sqrt(2);
* SCS: lower triangle, column by column, off-diagonals times sqrt(2).

This avoids the modelling layer's import and canonicalisation cost (cvxpy takes
about 1.5 s to import and 0.05-0.3 s to compile each of these problems), which
dominates ``design gains``.  :mod:`design.lmi` keeps a cvxpy model as the
reference implementation and the tests cross-check the two.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["AffineProblem", "solve_affine", "probe"]

#: Clarabel status -> the cvxpy-style status strings used throughout.
_CLARABEL_STATUS = {
    "Solved": "optimal",
    "AlmostSolved": "optimal_inaccurate",
    "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible_inaccurate",
    "DualInfeasible": "unbounded",
    "AlmostDualInfeasible": "unbounded_inaccurate",
}
_SCS_STATUS = {
    "solved": "optimal",
    "solved_inaccurate": "optimal_inaccurate",
    "infeasible": "infeasible",
    "infeasible_inaccurate": "infeasible_inaccurate",
    "unbounded": "unbounded",
    "unbounded_inaccurate": "unbounded_inaccurate",
}


@dataclass(frozen=True)
class AffineProblem:
    """``minimise c^T x`` s.t. ``svec(G_k(x)) = G0_k + sum_i x_i G_ik`` PSD, ``h(x) >= 0``.

    Attributes
    ----------
    c : ndarray (N,)
    psd : tuple of (G0, Gi)
        ``G0`` is ``m x m``; ``Gi`` is ``N x m x m`` (the coefficient of ``x_i``).
    lin0, lin : ndarray
        ``h(x) = lin0 + lin @ x`` (``L``, ``L x N``), each ``>= 0``.
    """

    c: np.ndarray
    psd: tuple[tuple[np.ndarray, np.ndarray], ...]
    lin0: np.ndarray
    lin: np.ndarray


def probe(nvar: int, f: Callable[[np.ndarray], Sequence[np.ndarray]],
          g: Callable[[np.ndarray], np.ndarray] | None = None,
          c: np.ndarray | None = None, batched: bool = False) -> AffineProblem:
    """Build an :class:`AffineProblem` from evaluation functions.

    Parameters
    ----------
    nvar : int
        Number of scalar variables.
    f : callable
        ``x -> [G_1(x), G_2(x), ...]`` symmetric matrices, affine in ``x``.
    g : callable, optional
        ``x -> h(x)`` vector of affine scalars required ``>= 0``.
    c : ndarray, optional
        Objective (default 0: a feasibility problem).
    batched : bool
        ``f`` and ``g`` accept ``x`` of shape ``(k, nvar)`` and return results with
        a leading axis ``k``: all ``nvar + 1`` probes are then one call.
    """
    if batched:
        X = np.vstack([np.zeros((1, nvar)), np.eye(nvar)])
        F = [np.asarray(M, float) for M in f(X)]
        psd = tuple((M[0], M[1:] - M[0]) for M in F)
        if g is not None:
            H = np.asarray(g(X), float)
            h0, hc = H[0], (H[1:] - H[0]).T
        else:
            h0, hc = np.zeros(0), np.zeros((0, nvar))
        return AffineProblem(c=np.zeros(nvar) if c is None else np.asarray(c, float),
                             psd=psd, lin0=h0, lin=hc)
    x0 = np.zeros(nvar)
    base = [np.asarray(M, float) for M in f(x0)]
    coef = [np.empty((nvar,) + M.shape) for M in base]
    h0 = np.asarray(g(x0), float) if g is not None else np.zeros(0)
    hc = np.empty((h0.size, nvar))
    e = np.zeros(nvar)
    for i in range(nvar):
        e[i] = 1.0
        for k, M in enumerate(f(e)):
            coef[k][i] = np.asarray(M, float) - base[k]
        if g is not None:
            hc[:, i] = np.asarray(g(e), float) - h0
        e[i] = 0.0
    return AffineProblem(c=np.zeros(nvar) if c is None else np.asarray(c, float),
                         psd=tuple(zip(base, coef)), lin0=h0, lin=hc)


def _tri_index(m: int, upper_colmajor: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows, cols = [], []
    for j in range(m):
        rng = range(j + 1) if upper_colmajor else range(j, m)
        for i in rng:
            rows.append(i)
            cols.append(j)
    r, c = np.array(rows), np.array(cols)
    scale = np.where(r == c, 1.0, np.sqrt(2.0))
    return r, c, scale


def _standard_form(p: AffineProblem, upper_colmajor: bool):
    """Rows of ``A x + s = b``: nonneg block first, then one PSD block per LMI."""
    A_blocks, b_blocks, sizes = [], [], []
    if p.lin0.size:
        A_blocks.append(-p.lin)
        b_blocks.append(p.lin0)
    for G0, Gi in p.psd:
        m = G0.shape[0]
        r, c, s = _tri_index(m, upper_colmajor)
        A_blocks.append(-(Gi[:, r, c] * s).T)
        b_blocks.append(G0[r, c] * s)
        sizes.append(m)
    A = np.vstack(A_blocks)
    b = np.concatenate(b_blocks)
    # Probing leaves rounding noise where the map has structural zeros; drop it so the
    # solver sees the true sparsity (it factorises a sparse KKT system).
    tol = 1e-13 * max(1.0, float(np.max(np.abs(A))) if A.size else 1.0)
    A[np.abs(A) < tol] = 0.0
    b[np.abs(b) < 1e-13 * max(1.0, float(np.max(np.abs(b))) if b.size else 1.0)] = 0.0
    return A, b, int(p.lin0.size), sizes


def solve_affine(p: AffineProblem, solver: str = "CLARABEL") -> tuple[str, np.ndarray | None]:
    """Solve; return ``(status, x)`` with cvxpy-style status strings.

    ``status`` is ``optimal``, ``optimal_inaccurate``, ``infeasible``,
    ``infeasible_inaccurate``, ``unbounded`` or ``solver_error (...)``; ``x`` is
    None unless a primal point is available.
    """
    import scipy.sparse as sps

    nvar = p.c.size
    if solver == "CLARABEL":
        import clarabel

        A, b, nl, sizes = _standard_form(p, upper_colmajor=True)
        cones = ([clarabel.NonnegativeConeT(nl)] if nl else []) + \
            [clarabel.PSDTriangleConeT(m) for m in sizes]
        st = clarabel.DefaultSettings()
        st.verbose = False
        try:
            sol = clarabel.DefaultSolver(sps.csc_matrix((nvar, nvar)), p.c,
                                         sps.csc_matrix(A), b, cones, st).solve()
        except Exception as exc:  # the Rust core raises plain exceptions
            return f"solver_error ({type(exc).__name__}: {exc})", None
        name = str(sol.status)
        status = _CLARABEL_STATUS.get(name, f"solver_error ({name})")
        x = np.asarray(sol.x, float) if status.startswith("optimal") else None
        return status, x
    if solver == "SCS":
        import scs

        A, b, nl, sizes = _standard_form(p, upper_colmajor=False)
        cone = {"l": nl, "s": sizes}
        try:
            sol = scs.SCS({"A": sps.csc_matrix(A), "b": b, "c": p.c}, cone, verbose=False,
                          eps_abs=1e-8, eps_rel=1e-8, max_iters=50000,
                          time_limit_secs=5.0).solve()
        except Exception as exc:
            return f"solver_error ({type(exc).__name__}: {exc})", None
        name = str(sol["info"]["status"]).lower()
        status = _SCS_STATUS.get(name, f"solver_error ({name})")
        if name.startswith("solved") and "inaccurate" in name:
            status = "optimal_inaccurate"
        x = np.asarray(sol["x"], float) if status.startswith("optimal") else None
        return status, x
    raise ValueError(f"unknown solver {solver!r}")
