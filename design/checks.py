"""The paper's standing assumptions, checked numerically with stated tolerances.

* controllability of every ``(A_i, B_i)`` (rank of the controllability matrix);
* Assumption 3: the graph has a directed spanning tree rooted at the leader;
* Assumption 6 on ``A0`` (heterogeneous case): every eigenvalue has a negative
  real part, or a zero real part and is simple; Assumption 4 (homogeneous case):
  no eigenvalue with a positive real part;
  (Assumption 5 of the paper is the regulator equations, :mod:`design.regulator`);
* the observer condition ``Re lambda(I_N (x) A0 - L1 (x) epsilon I_n) < 0``.

Each check returns a frozen :class:`CheckResult` (``ok``, a one-line
``message`` and the number behind it); :func:`require` turns a failed one into
an :class:`~design.exceptions.AssumptionError`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from design.exceptions import AssumptionError

__all__ = [
    "CheckResult", "controllability", "controllability_rank", "controllability_result",
    "spanning_tree", "leader_eigenvalues",
    "observer_condition", "require", "EIG_ATOL", "CTRB_RTOL",
]

#: Real parts with ``|Re| <= EIG_ATOL * max(1, ||A0||)`` count as zero.
EIG_ATOL = 1e-9
#: Two imaginary-axis eigenvalues closer than this (relative) count as repeated.
#: A defective double eigenvalue splits by about sqrt(machine eps) ~ 1e-8 in
#: floating point, so this must be well above 1e-8.
EIG_CLUSTER = 1e-6
#: Singular values of the controllability matrix below ``CTRB_RTOL * sigma_max``
#: count as zero.
CTRB_RTOL = 1e-9


@dataclass(frozen=True)
class CheckResult:
    """Outcome of one assumption check.

    Attributes
    ----------
    name : str
        Short identifier (``controllable[3]``, ``spanning_tree``, ``assumption6``,
        ``observer``).
    ok : bool
    message : str
        One line, naming the agent or matrix concerned.
    value : float
        The number behind the verdict (rank, margin, ...).
    fatal : bool
        Whether a failure stops the design (``False``: a warning).
    """

    name: str
    ok: bool
    message: str
    value: float = float("nan")
    fatal: bool = True


def require(result: CheckResult) -> CheckResult:
    """Raise :class:`AssumptionError` if a fatal check failed; return it otherwise."""
    if not result.ok and result.fatal:
        raise AssumptionError(result.message)
    return result


def controllability_rank(A: np.ndarray, B: np.ndarray) -> int:
    """Rank of ``[B, AB, ..., A^{n-1} B]``.

    The matrix is built from a block-normalised Krylov sequence (each block
    scaled to unit norm) so that the rank decision is not distorted by growing
    powers of ``A``; this does not change the rank.  Singular values below
    ``CTRB_RTOL * sigma_max`` count as zero.
    """
    A = np.atleast_2d(np.asarray(A, float))
    B = np.atleast_2d(np.asarray(B, float))
    n = A.shape[0]
    blocks, blk = [], B
    for _ in range(n):
        nb = np.linalg.norm(blk)
        blocks.append(blk / nb if nb > 0 else blk)
        blk = A @ blocks[-1]
    W = np.hstack(blocks)
    s = np.linalg.svd(W, compute_uv=False)
    return int(np.sum(s > CTRB_RTOL * (s[0] if s.size and s[0] > 0 else 1.0)))


def controllability_result(rank: int, n: int, agent: int | str = "?") -> CheckResult:
    """The :class:`CheckResult` of a controllability rank."""
    ok = rank == n
    msg = (f"follower {agent}: (A, B) controllable (rank {rank} = n = {n})" if ok else
           f"follower {agent}: (A, B) is not controllable: controllability matrix rank "
           f"{rank} < n = {n}")
    return CheckResult(f"controllable[{agent}]", ok, msg, float(rank))


def controllability(A: np.ndarray, B: np.ndarray, agent: int | str = "?") -> CheckResult:
    """Controllability of ``(A, B)`` (see :func:`controllability_rank`)."""
    return controllability_result(controllability_rank(A, B), np.shape(A)[0], agent)


def spanning_tree(adjacency: np.ndarray, ids: tuple[int, ...] | None = None) -> CheckResult:
    """Assumption 3: a directed spanning tree rooted at the leader (index 0).

    Parameters
    ----------
    adjacency : ndarray
        ``(N+1) x (N+1)``; ``a[i, j] > 0`` iff agent ``i`` receives from ``j``
        (index 0 = leader).
    ids : tuple of int, optional
        Follower ids at indices ``1..N`` (for the message).
    """
    a = np.asarray(adjacency, float)
    n1 = a.shape[0]
    ids = tuple(ids) if ids is not None else tuple(range(1, n1))
    seen, stack = {0}, [0]
    while stack:
        j = stack.pop()
        for i in np.nonzero(a[:, j] > 0)[0]:
            if int(i) not in seen:
                seen.add(int(i))
                stack.append(int(i))
    missing = [ids[k - 1] for k in range(1, n1) if k not in seen]
    if missing:
        return CheckResult("spanning_tree", False,
                           "graph has no directed spanning tree rooted at the leader: "
                           f"follower(s) {', '.join(map(str, missing))} unreachable from agent 0",
                           float(len(missing)))
    return CheckResult("spanning_tree", True,
                       "graph has a directed spanning tree rooted at the leader", 0.0)


def _fmt_eigs(ev: np.ndarray) -> str:
    out = []
    for z in ev:
        if abs(z.imag) < 1e-12:
            out.append(f"{z.real:.4g}")
        else:
            out.append(f"{z.real:.4g}{z.imag:+.4g}j")
    return "[" + ", ".join(out) + "]"


def leader_eigenvalues(A0: np.ndarray, homogeneous: bool = False) -> CheckResult:
    """Assumption 6 (heterogeneous) or Assumption 4 (homogeneous) on ``A0``.

    Assumption 6: every eigenvalue has ``Re < 0``, or ``Re = 0`` and is simple
    (distinct from every other eigenvalue).  Assumption 4: no eigenvalue with
    ``Re > 0``.  A failure is *not* fatal (``fatal=False``): the paper itself runs
    case (c), which violates Assumption 6, to show the tracking error growing; the
    design continues with a warning and the gains file records the flag.
    """
    A0 = np.atleast_2d(np.asarray(A0, float))
    ev = np.linalg.eigvals(A0)
    scale = max(1.0, float(np.linalg.norm(A0, 2)))
    tol = EIG_ATOL * scale
    maxre = float(np.max(ev.real))
    name = "assumption4" if homogeneous else "assumption6"
    label = "Assumption 4" if homogeneous else "Assumption 6"
    if np.any(ev.real > tol):
        bad = ev[ev.real > tol]
        return CheckResult(name, False, f"{label} violated: A0 has eigenvalue(s) with positive "
                           f"real part {_fmt_eigs(bad)}", maxre, fatal=False)
    if homogeneous:
        return CheckResult(name, True, f"{label} holds: eigenvalues of A {_fmt_eigs(ev)} "
                           "have no positive real part", maxre)
    axis = ev[np.abs(ev.real) <= tol]
    repeated = []
    for k, z in enumerate(axis):
        for w in axis[k + 1:]:
            if abs(z - w) <= EIG_CLUSTER * scale:
                repeated.append(z)
    if repeated:
        return CheckResult(name, False, f"{label} violated: A0 has repeated eigenvalue(s) "
                           f"{_fmt_eigs(np.array(repeated))} on the imaginary axis (not simple)",
                           maxre, fatal=False)
    return CheckResult(name, True, f"{label} holds: eigenvalues of A0 {_fmt_eigs(ev)} "
                       "(Re < 0, or Re = 0 and simple)", maxre)


def observer_condition(A0: np.ndarray, L1: np.ndarray, epsilon: float) -> CheckResult:
    """``max Re lambda(I_N (x) A0 - L1 (x) epsilon I_n) < 0``; the margin is ``-max Re``.

    The eigenvalues of this Kronecker sum are ``lambda_k(A0) - epsilon mu_j(L1)``,
    so only the ``N x N`` and ``n x n`` eigenproblems are solved.
    """
    A0 = np.atleast_2d(np.asarray(A0, float))
    L1 = np.atleast_2d(np.asarray(L1, float))
    ea = np.linalg.eigvals(A0)
    el = np.linalg.eigvals(L1)
    maxre = float(np.max((ea[:, None] - epsilon * el[None, :]).real))
    margin = -maxre
    if maxre < -EIG_ATOL * max(1.0, float(np.linalg.norm(A0, 2))):
        return CheckResult("observer", True,
                           f"observer condition holds: max Re lambda(I (x) A0 - L1 (x) "
                           f"epsilon I) = {maxre:.4g} (margin {margin:.4g}, epsilon = {epsilon:g})",
                           margin)
    return CheckResult("observer", False,
                       f"observer condition fails: max Re lambda(I (x) A0 - L1 (x) epsilon I) "
                       f"= {maxre:.4g} >= 0 (epsilon = {epsilon:g}); the distributed observer "
                       "does not converge", margin)
