"""The LMIs of Lemma ``chap_7_theorem`` (Algorithm 1) and Algorithm 2, their solution
and their certification.

Conventions
-----------
Variables (all ``n x n`` unless stated): ``Pbar, Qbar, Rbar, Sbar`` symmetric,
``S12, M`` general, ``Y`` (``p x n``), the scalar ``gamma`` and, for Algorithm 2,
the scalar ``mu``.  ``e = exp(-2 delta tau_bar)``.  ``Phi_2`` is the ``5n x 5n``
matrix of (lmi_phi5), ``Phi_2' = [[Rbar, S12], [S12^T, Rbar]]`` (chap_7_lmi_S12),
``Phi_3 = [[4 delta chi, gamma, mu], [gamma, 1, 0], [mu, 0, 1]]`` (lmi_add) and
``Phi_4 = [[Pbar, M^T], [M, mu I]]`` (barP).  The gain is ``K = Y M^{-1}`` and the
Lyapunov matrix ``P = M^{-T} Pbar M^{-1}``.

Normalisation
-------------
``Phi_2`` is linear in the variables except for its constant ``I_n, epsilon I_n``
blocks, so the map ``(vars, gamma) -> (a vars, gamma / a)`` (``a > 0``) is the
congruence ``D Phi_2 D`` with ``D = diag(sqrt(a) I_4n, I_n / sqrt(a))``: it keeps
feasibility, ``K``, and the bound ``gamma / (2 delta lambda_min(P))``.  Algorithm 1
therefore fixes ``gamma = 1`` without loss of generality, which fixes the scale of
the problem: with ``gamma = 1``, ``max eig(Phi_2) >= -1`` (interlacing with the
``-gamma I`` block), so the margins below are relative to that unit block.
In Algorithm 2 the scale is fixed by ``Phi_3`` (``gamma, mu <= 2 sqrt(delta chi)``)
and ``gamma`` stays a variable.  (The same scaling shows that Algorithm 2 is
Algorithm 1 plus the constraint ``gamma / (2 delta lambda_min(P)) <= chi``: it can
only shrink the feasible set.)

Strict inequalities
-------------------
Solved as ``Phi_2 <= -margin I``, ``Pbar, Qbar, Rbar, Sbar >= margin I``,
``Phi_2' >= cert_margin I`` (``margin = 1e-3``, ``cert_margin = 1e-4`` by
default).  A result is **certified** only if the solver reports ``optimal`` (not
``optimal_inaccurate``) and, re-evaluated in numpy from the returned matrices,
``max eig(Phi_2) <= -cert_margin``, ``min eig(Pbar, Rbar, Sbar) >= cert_margin``,
``min eig(Qbar) >= 0``, ``min eig(Phi_2') >= 0``, ``M`` is well conditioned and
``A + B K`` is Hurwitz (implied by the LMIs; checked as a consistency test).

Best effort
-----------
Where the LMIs are not strictly feasible, ``best_effort=True`` minimises ``t``
subject to ``Phi_2 <= t I`` and the other constraints, with every variable bounded
by ``radius`` (``Pbar..Sbar <= radius I``, ``||M||_2, ||S12||_2, ||Y||_2 <= radius``;
default ``1e4``: certified solutions at ``gamma = 1`` have ``||Pbar||`` of order
``1e3``-``1e4`` for the paper's plants, and ``1e5`` makes Clarabel slow and
inaccurate).
The gain comes back ``UNCERTIFIED`` with ``t`` unless it passes the certification
above anyway.

Backends
--------
The default backend writes the conic problem for Clarabel (or SCS) directly
(:mod:`design.sdp`, by probing :func:`phi2_matrix` and the other numpy LMI
functions); ``backend="cvxpy"`` builds the same LMIs as a cvxpy model (DPP,
re-solved without recompiling).  Both hand the same problem to the same solver
and the tests check that they return the same point.  cvxpy is imported only for
that backend (its import alone takes 1.5-4 s).  Solver statuses map to
``optimal``, ``optimal_inaccurate``, ``infeasible(_inaccurate)``, ``unbounded``,
``solver_error``: infeasible -> :class:`InfeasibleError`; anything but optimal ->
the fallback solver; nothing usable -> :class:`InfeasibleError` (inaccurate) or
:class:`SolverError`.  Never ``None``.

Length: this module is longer than the project's ~400-line guide on purpose.
It holds one job, Algorithms 1 and 2: their records (parameters, options,
certificate), the numpy evaluation of the LMIs that certifies a solution
independently of the solver, and the two model backends; the certificate and
the models must be read side by side (same block layout), so they stay together.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from design.delays import DelayCoverage
from design.exceptions import InfeasibleError, SolverError
from mascore import validators as val
from mascore.errors import ConfigError
from mascore.jsonio import float_of

__all__ = [
    "LmiParams", "SolverOptions", "LmiVariables", "Certificate", "LmiResult",
    "phi2_matrix", "phi2p_matrix", "certify", "solve_lmi", "CERTIFIED", "UNCERTIFIED",
]

CERTIFIED = "CERTIFIED"
UNCERTIFIED = "UNCERTIFIED"

#: ``cond(M)`` above this makes ``K = Y M^-1`` and ``P`` meaningless.
M_COND_MAX = 1e10


@dataclass(frozen=True)
class LmiParams:
    """Parameters of the LMIs.

    Attributes
    ----------
    tau_bar : float
        Upper bound of the input delay (>= 0).
    tau_hat : float
        Upper bound of its derivative (>= 0); ``Qbar = 0`` when ``tau_hat >= 1``.
    delta : float
        Decay rate (> 0).
    varepsilon : float
        Descriptor scalar, ``P3 = varepsilon P2``.
    algorithm : int
        1 or 2.
    chi : float, optional
        Algorithm 2's bound on ``gamma / (2 delta lambda_min(P))`` (required for 2).
    """

    tau_bar: float
    tau_hat: float
    delta: float
    varepsilon: float
    algorithm: int = 1
    chi: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.tau_bar) and self.tau_bar >= 0):
            raise ValueError(f"tau_bar must be finite and >= 0, got {self.tau_bar}")
        if not (math.isfinite(self.tau_hat) and self.tau_hat >= 0):
            raise ValueError(f"tau_hat must be finite and >= 0, got {self.tau_hat}")
        if not (math.isfinite(self.delta) and self.delta > 0):
            raise ValueError(f"delta must be > 0, got {self.delta}")
        if not (math.isfinite(self.varepsilon) and self.varepsilon > 0):
            raise ValueError(f"varepsilon must be > 0, got {self.varepsilon}")
        if self.algorithm not in (1, 2):
            raise ValueError(f"algorithm must be 1 or 2, got {self.algorithm}")
        if self.algorithm == 2 and not (self.chi is not None and self.chi > 0):
            raise ValueError("algorithm 2 needs chi > 0")

    @property
    def q_zero(self) -> bool:
        return self.tau_hat >= 1.0


@dataclass(frozen=True)
class SolverOptions:
    """How to solve and certify.

    Attributes
    ----------
    solver : str
        ``"CLARABEL"`` (interior point, default) or ``"SCS"``.
    fallback : str or None
        Tried when the first solver errors or returns an inaccurate status.
    margin : float
        Margin of the strict inequalities in the solve.
    cert_margin : float
        Margin required by the certificate (re-evaluated in numpy).
    best_effort : bool
        Minimise ``t`` with ``Phi_2 <= t I`` instead of requiring ``t <= -margin``.
    radius : float
        Bound on every variable in best-effort mode.
    backend : str
        ``"direct"`` (default): the conic problem is written for Clarabel/SCS
        directly (:mod:`design.sdp`); ``"cvxpy"``: the same LMIs modelled in cvxpy
        (the reference; slower to import and compile).  Both give the same
        problem to the same solver.
    """

    solver: str = "CLARABEL"
    fallback: str | None = "SCS"
    margin: float = 1e-3
    cert_margin: float = 1e-4
    best_effort: bool = False
    radius: float = 1e4
    backend: str = "direct"

    def __post_init__(self) -> None:
        if self.backend not in ("direct", "cvxpy"):
            raise ValueError(f"backend must be direct or cvxpy, got {self.backend!r}")
        for s in (self.solver, self.fallback):
            if s is not None and s not in ("CLARABEL", "SCS"):
                raise ValueError(f"solver must be CLARABEL or SCS, got {s!r}")
        if not (0 < self.cert_margin <= self.margin):
            raise ValueError("need 0 < cert_margin <= margin")


@dataclass(frozen=True)
class LmiVariables:
    """The numerical values of the LMI variables."""

    Pbar: np.ndarray
    Qbar: np.ndarray
    Rbar: np.ndarray
    Sbar: np.ndarray
    S12: np.ndarray
    M: np.ndarray
    Y: np.ndarray
    gamma: float
    mu: float | None = None


@dataclass(frozen=True)
class Certificate:
    """The numbers behind a gain's status.

    Attributes
    ----------
    status : str
        ``CERTIFIED`` or ``UNCERTIFIED``.
    reasons : tuple of str
        Why it is not certified (empty when certified).
    solver, solver_status : str
    gamma, mu : float
    lambda_min_P : float
        ``lambda_min(M^-T Pbar M^-1)``.
    bound : float
        ``gamma / (2 delta lambda_min(P))`` (the ISS gain of eq. chap_7_error2).
    max_eig_phi2 : float
    max_eig_phi2_unit_gamma : float
        ``max eig(Phi_2)`` after the exact rescaling to ``gamma = 1`` (equal to
        ``max_eig_phi2`` for Algorithm 1): comparable between algorithms.
    min_eig_phi2p : float
    min_eig_pos : float
        ``min eig`` over ``Pbar, Rbar, Sbar``.
    min_eig_q : float
    cond_M : float
    closed_loop_max_re : float
        ``max Re eig(A + B K)`` (zero delay).
    t : float or None
        Best-effort objective (``Phi_2 <= t I``).
    cert_margin : float
    mode : str or None
        ``feasibility`` or ``best_effort`` (set when the gain is recorded).
    solve_seconds : float or None
        Time of the solve that produced it (set when the gain is recorded).
    delays : design.delays.DelayCoverage or None
        What the certificate covers of the scenario's input delays (set by
        :func:`design.api.design_scenario`; None in gains files written before
        it was recorded, and for certificates of a bare LMI solve).
    """

    status: str
    reasons: tuple[str, ...]
    solver: str
    solver_status: str
    gamma: float
    mu: float | None
    lambda_min_P: float
    bound: float
    max_eig_phi2: float
    max_eig_phi2_unit_gamma: float
    min_eig_phi2p: float
    min_eig_pos: float
    min_eig_q: float
    cond_M: float
    closed_loop_max_re: float
    t: float | None
    cert_margin: float
    mode: str | None = None
    solve_seconds: float | None = None
    delays: "DelayCoverage | None" = None

    @property
    def certified(self) -> bool:
        """The LMIs are certified at the design's ``tau_bar, tau_hat``."""
        return self.status == CERTIFIED

    def as_dict(self) -> dict:
        return {
            "status": self.status, "reasons": list(self.reasons), "solver": self.solver,
            "solver_status": self.solver_status, "gamma": self.gamma, "mu": self.mu,
            "lambda_min_P": self.lambda_min_P, "bound": self.bound,
            "max_eig_phi2": self.max_eig_phi2,
            "max_eig_phi2_unit_gamma": self.max_eig_phi2_unit_gamma,
            "min_eig_phi2p": self.min_eig_phi2p,
            "min_eig_pos": self.min_eig_pos, "min_eig_q": self.min_eig_q,
            "cond_M": self.cond_M, "closed_loop_max_re": self.closed_loop_max_re,
            "t": self.t, "cert_margin": self.cert_margin,
            **({"mode": self.mode} if self.mode is not None else {}),
            **({"solve_seconds": self.solve_seconds} if self.solve_seconds is not None else {}),
            **({"delays": self.delays.as_dict()} if self.delays is not None else {}),
        }

    @classmethod
    def from_dict(cls, d: Mapping, where: str = "certificate",
                  error: type[ConfigError] = ConfigError) -> "Certificate":
        """The inverse of :meth:`as_dict` (after :func:`mascore.jsonio.to_json`).

        Floats may be numbers, ``null`` (NaN) or ``"inf"``/``"-inf"``/``"nan"``;
        ``mu``, ``t``, ``mode``, ``solve_seconds`` and ``delays`` may be absent or null.
        """
        val.table(d, where, error=error)
        def num(k: str) -> float:
            val.table(d, where, required=(k,), error=error)
            return float_of(d[k], f"{where}.{k}", error=error)

        def opt(k: str) -> float | None:
            return None if d.get(k) is None else num(k)

        return cls(
            status=val.key(d, "status", where, val.choice, (CERTIFIED, UNCERTIFIED), error=error),
            reasons=tuple(str(r) for r in val.key(d, "reasons", where, val.array, error=error)),
            solver=val.key(d, "solver", where, val.string, nonempty=False, error=error),
            solver_status=val.key(d, "solver_status", where, val.string, nonempty=False,
                                  error=error),
            gamma=num("gamma"), mu=opt("mu"), lambda_min_P=num("lambda_min_P"),
            bound=num("bound"), max_eig_phi2=num("max_eig_phi2"),
            max_eig_phi2_unit_gamma=num("max_eig_phi2_unit_gamma"),
            min_eig_phi2p=num("min_eig_phi2p"), min_eig_pos=num("min_eig_pos"),
            min_eig_q=num("min_eig_q"), cond_M=num("cond_M"),
            closed_loop_max_re=num("closed_loop_max_re"), t=opt("t"),
            cert_margin=num("cert_margin"),
            mode=None if d.get("mode") is None else str(d["mode"]),
            solve_seconds=opt("solve_seconds"),
            delays=(None if d.get("delays") is None
                    else DelayCoverage.from_dict(d["delays"], f"{where}.delays", error)))


@dataclass(frozen=True)
class LmiResult:
    """A solved LMI: the gain, the variables and the certificate."""

    K: np.ndarray
    variables: LmiVariables
    certificate: Certificate
    params: LmiParams
    solve_time: float
    mode: str = "feasibility"
    warnings: tuple[str, ...] = field(default=())


# ---------------------------------------------------------------------------
# numpy evaluation (independent of the cvxpy model)

def _T(X: np.ndarray) -> np.ndarray:
    return np.swapaxes(X, -1, -2)


def _blk(rows: list[list[np.ndarray]]) -> np.ndarray:
    """``np.block`` for 2-D blocks that may carry common leading (batch) axes."""
    lead = np.broadcast_shapes(*(b.shape[:-2] for r in rows for b in r))
    rows = [[np.broadcast_to(b, lead + b.shape[-2:]) for b in r] for r in rows]
    return np.concatenate([np.concatenate(r, axis=-1) for r in rows], axis=-2)


def _scal(x, n: int) -> np.ndarray:
    """A scalar (or a batch of scalars) times ``I_n``."""
    x = np.asarray(x, float)
    return x[..., None, None] * np.eye(n)


def phi2_matrix(A: np.ndarray, B: np.ndarray, v: LmiVariables, prm: LmiParams) -> np.ndarray:
    """``Phi_2`` of (lmi_phi5), evaluated in numpy (symmetrised).

    The variables may carry leading batch axes (used to probe the affine map).
    """
    n = A.shape[0]
    e = math.exp(-2 * prm.delta * prm.tau_bar)
    ve, tb, th, d = prm.varepsilon, prm.tau_bar, prm.tau_hat, prm.delta
    P, Q, R, S, S12, M, Y = v.Pbar, v.Qbar, v.Rbar, v.Sbar, v.S12, v.M, v.Y
    I, Z = np.eye(n), np.zeros((n, n))
    BY = B @ Y
    MtAt = _T(M) @ A.T
    p11 = 2 * d * P + S + Q - e * R + A @ M + _T(A @ M)
    p12 = P - M + ve * MtAt
    p14 = BY + e * (R - S12)
    p22 = tb ** 2 * R - ve * _T(M) - ve * M
    p33 = -e * (S + R)
    p34 = e * (R - _T(S12))
    p44 = e * (-2 * R + S12 + _T(S12))
    if not prm.q_zero:
        p44 = p44 - (1 - th) * e * Q
    Phi = _blk([
        [p11, p12, e * S12, p14, I],
        [_T(p12), p22, Z, ve * BY, ve * I],
        [e * _T(S12), Z, p33, p34, Z],
        [_T(p14), ve * _T(BY), _T(p34), p44, Z],
        [I, ve * I, Z, Z, -_scal(v.gamma, n)],
    ])
    return 0.5 * (Phi + _T(Phi))


def phi2p_matrix(v: LmiVariables) -> np.ndarray:
    """``Phi_2' = [[Rbar, S12], [S12^T, Rbar]]`` (chap_7_lmi_S12)."""
    M = _blk([[v.Rbar, v.S12], [_T(v.S12), v.Rbar]])
    return 0.5 * (M + _T(M))


def _min_eig(X: np.ndarray) -> float:
    if X.size == 0:
        return float("inf")
    return float(np.linalg.eigvalsh(0.5 * (X + X.T))[0])


def certify(A: np.ndarray, B: np.ndarray, v: LmiVariables, prm: LmiParams, *,
            solver: str, solver_status: str, t: float | None = None,
            cert_margin: float = 1e-4) -> tuple[np.ndarray, Certificate]:
    """Re-evaluate the LMIs in numpy and decide the status.

    Returns
    -------
    K : ndarray
        ``Y M^-1``.
    Certificate
    """
    reasons: list[str] = []
    if solver_status != "optimal":
        reasons.append(f"solver status {solver_status}")
    try:
        cond_M = float(np.linalg.cond(v.M))
    except np.linalg.LinAlgError:
        cond_M = float("inf")
    if not np.isfinite(cond_M) or cond_M > M_COND_MAX:
        reasons.append(f"M ill-conditioned (cond {cond_M:.3g})")
        Minv = np.linalg.pinv(v.M)
    else:
        Minv = np.linalg.inv(v.M)
    K = v.Y @ Minv
    P = Minv.T @ v.Pbar @ Minv
    lam_P = _min_eig(P)
    phi2 = phi2_matrix(A, B, v, prm)
    max_phi2 = float(np.linalg.eigvalsh(phi2)[-1])
    if v.gamma == 1.0:
        max_phi2_u = max_phi2
    elif v.gamma > 0:
        g = float(v.gamma)
        vu = LmiVariables(Pbar=g * v.Pbar, Qbar=g * v.Qbar, Rbar=g * v.Rbar, Sbar=g * v.Sbar,
                          S12=g * v.S12, M=g * v.M, Y=g * v.Y, gamma=1.0, mu=None)
        max_phi2_u = float(np.linalg.eigvalsh(phi2_matrix(A, B, vu, prm))[-1])
    else:
        max_phi2_u = float("nan")
    min_phi2p = _min_eig(phi2p_matrix(v))
    min_pos = min(_min_eig(v.Pbar), _min_eig(v.Rbar), _min_eig(v.Sbar))
    min_q = _min_eig(v.Qbar) if not prm.q_zero else 0.0
    cl = float(np.max(np.linalg.eigvals(A + B @ K).real))
    bound = v.gamma / (2 * prm.delta * lam_P) if lam_P > 0 else float("inf")
    if max_phi2 > -cert_margin:
        reasons.append(f"max eig(Phi_2) = {max_phi2:.3g} > -{cert_margin:g}")
    if min_phi2p < 0:
        reasons.append(f"min eig(Phi_2') = {min_phi2p:.3g} < 0")
    if min_pos < cert_margin:
        reasons.append(f"min eig(Pbar, Rbar, Sbar) = {min_pos:.3g} < {cert_margin:g}")
    if min_q < 0:
        reasons.append(f"min eig(Qbar) = {min_q:.3g} < 0")
    if not lam_P > 0:
        reasons.append(f"lambda_min(P) = {lam_P:.3g} <= 0")
    if not cl < 0:
        reasons.append(f"A + B K not Hurwitz at zero delay (max Re {cl:.3g})")
    cert = Certificate(
        status=CERTIFIED if not reasons else UNCERTIFIED, reasons=tuple(reasons),
        solver=solver, solver_status=solver_status, gamma=float(v.gamma),
        mu=None if v.mu is None else float(v.mu), lambda_min_P=lam_P, bound=float(bound),
        max_eig_phi2=max_phi2, max_eig_phi2_unit_gamma=max_phi2_u, min_eig_phi2p=min_phi2p, min_eig_pos=min_pos, min_eig_q=min_q,
        cond_M=cond_M, closed_loop_max_re=cl, t=None if t is None else float(t),
        cert_margin=cert_margin)
    return K, cert


# ---------------------------------------------------------------------------
# cvxpy model (DPP: tau_bar, tau_hat, delta, varepsilon, chi are parameters, so
# a bisection re-solves without re-compiling)

class _Model:
    def __init__(self, A: np.ndarray, B: np.ndarray, algorithm: int, best_effort: bool,
                 q_zero: bool, margin: float, cert_margin: float, radius: float) -> None:
        import cvxpy as cp

        self.cp = cp
        n, p = B.shape
        self.n, self.p = n, p
        self.algorithm, self.best_effort, self.q_zero = algorithm, best_effort, q_zero
        sym = lambda name: cp.Variable((n, n), symmetric=True, name=name)  # noqa: E731
        self.P, self.R, self.S = sym("Pbar"), sym("Rbar"), sym("Sbar")
        self.Q = None if q_zero else sym("Qbar")
        self.S12 = cp.Variable((n, n), name="S12")
        self.M = cp.Variable((n, n), name="M")
        self.Y = cp.Variable((p, n), name="Y")
        self.e = cp.Parameter(nonneg=True, name="e")          # exp(-2 delta tau_bar)
        self.tb2 = cp.Parameter(nonneg=True, name="tb2")      # tau_bar^2
        self.eq = cp.Parameter(nonneg=True, name="eq")        # (1 - tau_hat) e
        self.ve = cp.Parameter(name="ve")                     # varepsilon
        self.d2 = cp.Parameter(nonneg=True, name="d2")        # 2 delta
        I, Z = np.eye(n), np.zeros((n, n))
        if algorithm == 1:
            self.gamma = None
            g_block = -I
        else:
            self.gamma = cp.Variable(name="gamma")
            self.mu = cp.Variable(name="mu")
            self.c4 = cp.Parameter(nonneg=True, name="c4")    # 4 delta chi
            g_block = -self.gamma * I
        P, R, S, S12, M, Y = self.P, self.R, self.S, self.S12, self.M, self.Y
        e, ve = self.e, self.ve
        BY = B @ Y
        p11 = self.d2 * P + S - e * R + A @ M + M.T @ A.T
        p44 = e * (-2 * R + S12 + S12.T)
        if self.Q is not None:
            p11 = p11 + self.Q
            p44 = p44 - self.eq * self.Q
        p12 = P - M + ve * (M.T @ A.T)
        p14 = BY + e * (R - S12)
        p22 = self.tb2 * R - ve * M.T - ve * M
        p33 = -e * (S + R)
        p34 = e * (R - S12.T)
        Phi = cp.bmat([
            [p11, p12, e * S12, p14, I],
            [p12.T, p22, Z, ve * BY, ve * I],
            [e * S12.T, Z, p33, p34, Z],
            [p14.T, ve * BY.T, p34.T, p44, Z],
            [I, ve * I, Z, Z, g_block],
        ])
        Phi = 0.5 * (Phi + Phi.T)
        Phip = cp.bmat([[R, S12], [S12.T, R]])
        Phip = 0.5 * (Phip + Phip.T)
        In5 = np.eye(5 * n)
        cons = [Phip >> cert_margin * np.eye(2 * n), P >> margin * I, R >> margin * I,
                S >> margin * I]
        if self.Q is not None:
            cons.append(self.Q >> margin * I)
        if algorithm == 2:
            c4, g, mu = (cp.reshape(x, (1, 1), order="F") for x in (self.c4, self.gamma,
                                                                     self.mu))
            one, zero = np.ones((1, 1)), np.zeros((1, 1))
            phi3 = cp.bmat([[c4, g, mu], [g, one, zero], [mu, zero, one]])
            phi4 = cp.bmat([[P, M.T], [M, self.mu * I]])
            cons += [0.5 * (phi3 + phi3.T) >> 0, 0.5 * (phi4 + phi4.T) >> 0,
                     self.gamma >= margin, self.mu >= margin]
        if best_effort:
            self.t = cp.Variable(name="t")
            cons.append(Phi << self.t * In5)
            for X in (P, R, S) + ((self.Q,) if self.Q is not None else ()):
                cons.append(X << radius * I)
            for X in (M, S12, Y):
                cons.append(cp.sigma_max(X) <= radius)
            objective = cp.Minimize(self.t)
        else:
            self.t = None
            cons.append(Phi << -margin * In5)
            objective = cp.Minimize(0)
        self.problem = cp.Problem(objective, cons)

    def set(self, prm: LmiParams) -> None:
        e = math.exp(-2 * prm.delta * prm.tau_bar)
        self.e.value = e
        self.tb2.value = prm.tau_bar ** 2
        self.eq.value = max(0.0, (1 - prm.tau_hat)) * e
        self.ve.value = prm.varepsilon
        self.d2.value = 2 * prm.delta
        if self.algorithm == 2:
            self.c4.value = 4 * prm.delta * float(prm.chi)

    def values(self) -> LmiVariables:
        n = self.n
        f = lambda X: np.asarray(X.value, float)  # noqa: E731
        Q = f(self.Q) if self.Q is not None else np.zeros((n, n))
        if self.algorithm == 1:
            gamma, mu = 1.0, None
        else:
            gamma, mu = float(self.gamma.value), float(self.mu.value)
        return LmiVariables(Pbar=f(self.P), Qbar=Q, Rbar=f(self.R), Sbar=f(self.S),
                            S12=f(self.S12), M=f(self.M), Y=f(self.Y), gamma=gamma, mu=mu)


class _Direct:
    """The same LMIs written straight into conic form (see :mod:`design.sdp`)."""

    def __init__(self, A: np.ndarray, B: np.ndarray, prm: LmiParams, opt: SolverOptions,
                 K: np.ndarray | None = None) -> None:
        n, p = B.shape
        self.A, self.B, self.prm, self.opt = A, B, prm, opt
        self.n, self.p = n, p
        #: A fixed gain: ``Y = K M`` (affine in ``M``) instead of a free ``Y``.
        self.K = None if K is None else np.asarray(K, float)
        iu = np.triu_indices(n)
        self.iu = iu
        ns = len(iu[0])
        layout = [("Pbar", ns)] + ([] if prm.q_zero else [("Qbar", ns)]) + [
            ("Rbar", ns), ("Sbar", ns), ("S12", n * n), ("M", n * n)]
        if self.K is None:
            layout += [("Y", p * n)]
        if prm.algorithm == 2:
            layout += [("gamma", 1), ("mu", 1)]
        if opt.best_effort:
            layout += [("t", 1)]
        self.slices, k = {}, 0
        for name, size in layout:
            self.slices[name] = slice(k, k + size)
            k += size
        self.nvar = k

    def _sym(self, x: np.ndarray, name: str) -> np.ndarray:
        n = self.n
        X = np.zeros(x.shape[:-1] + (n, n))
        X[..., self.iu[0], self.iu[1]] = x[..., self.slices[name]]
        return X + _T(np.triu(X, 1))

    def _vars(self, x: np.ndarray):
        """Variables from ``x`` of shape ``(..., nvar)`` (batched)."""
        n, p, sl = self.n, self.p, self.slices
        lead = x.shape[:-1]
        Q = self._sym(x, "Qbar") if "Qbar" in sl else np.zeros(lead + (n, n))
        gamma = x[..., sl["gamma"]][..., 0] if "gamma" in sl else np.ones(lead)
        mu = x[..., sl["mu"]][..., 0] if "mu" in sl else None
        t = x[..., sl["t"]][..., 0] if "t" in sl else None
        M = x[..., sl["M"]].reshape(lead + (n, n))
        Y = x[..., sl["Y"]].reshape(lead + (p, n)) if self.K is None else self.K @ M
        v = LmiVariables(Pbar=self._sym(x, "Pbar"), Qbar=Q, Rbar=self._sym(x, "Rbar"),
                         Sbar=self._sym(x, "Sbar"),
                         S12=x[..., sl["S12"]].reshape(lead + (n, n)),
                         M=M, Y=Y, gamma=gamma, mu=mu)
        return v, t

    def unpack(self, x: np.ndarray) -> tuple[LmiVariables, float | None]:
        v, t = self._vars(np.asarray(x, float))
        v = LmiVariables(Pbar=v.Pbar, Qbar=v.Qbar, Rbar=v.Rbar, Sbar=v.Sbar, S12=v.S12, M=v.M,
                         Y=v.Y, gamma=float(v.gamma),
                         mu=None if v.mu is None else float(v.mu))
        return v, (None if t is None else float(t))

    def lmis(self, x: np.ndarray) -> list[np.ndarray]:
        """Every LMI (``>= 0``) at ``x`` of shape ``(..., nvar)`` (batched)."""
        n, p, prm, opt = self.n, self.p, self.prm, self.opt
        v, t = self._vars(x)
        I = np.eye(n)
        eta, eta_c, rho = opt.margin, opt.cert_margin, opt.radius
        phi = phi2_matrix(self.A, self.B, v, prm)
        out = [(_scal(t, 5 * n) - phi) if t is not None else (-phi - eta * np.eye(5 * n)),
               phi2p_matrix(v) - eta_c * np.eye(2 * n),
               v.Pbar - eta * I, v.Rbar - eta * I, v.Sbar - eta * I]
        if not prm.q_zero:
            out.append(v.Qbar - eta * I)
        if prm.algorithm == 2:
            g, mu = v.gamma[..., None, None], v.mu[..., None, None]
            one, zero = np.ones_like(g), np.zeros_like(g)
            c4 = 4 * prm.delta * float(prm.chi) * one
            out.append(_blk([[c4, g, mu], [g, one, zero], [mu, zero, one]]))
            out.append(_blk([[v.Pbar, _T(v.M)], [v.M, _scal(v.mu, n)]]))
        if t is not None:
            for X in (v.Pbar, v.Rbar, v.Sbar) + (() if prm.q_zero else (v.Qbar,)):
                out.append(rho * I - X)
            for X in (v.M, v.S12) + ((v.Y,) if self.K is None else ()):
                r, c = X.shape[-2:]
                out.append(_blk([[rho * np.eye(r), X], [_T(X), rho * np.eye(c)]]))
        return out

    def scalars(self, x: np.ndarray) -> np.ndarray:
        if self.prm.algorithm != 2:
            return np.zeros(x.shape[:-1] + (0,))
        v, _ = self._vars(x)
        return np.stack([v.gamma - self.opt.margin, v.mu - self.opt.margin], axis=-1)

    def solve(self, solver: str) -> tuple[str, LmiVariables | None, float | None]:
        from design.sdp import probe, solve_affine

        c = np.zeros(self.nvar)
        if "t" in self.slices:
            c[self.slices["t"]] = 1.0
        prob = probe(self.nvar, self.lmis, self.scalars if self.prm.algorithm == 2 else None, c,
                     batched=True)
        status, x = solve_affine(prob, solver)
        if x is None:
            return status, None, None
        v, t = self.unpack(x)
        return status, v, t


_MODELS: dict[tuple, _Model] = {}
_MODELS_MAX = 64


def _model(A, B, prm: LmiParams, opt: SolverOptions) -> _Model:
    key = (A.shape, B.shape, A.tobytes(), B.tobytes(), prm.algorithm, opt.best_effort,
           prm.q_zero, opt.margin, opt.cert_margin, opt.radius)
    m = _MODELS.get(key)
    if m is None:
        if len(_MODELS) >= _MODELS_MAX:
            _MODELS.pop(next(iter(_MODELS)))
        m = _Model(A, B, prm.algorithm, opt.best_effort, prm.q_zero, opt.margin,
                   opt.cert_margin, opt.radius)
        _MODELS[key] = m
    return m


_SOLVER_KW = {
    "CLARABEL": {},
    "SCS": {"eps_abs": 1e-8, "eps_rel": 1e-8, "max_iters": 50000, "time_limit_secs": 5.0},
}


def _run(model: _Model, solver: str) -> tuple[str, list[str]]:
    """Solve; return (status, warnings).  Solver exceptions become status 'solver_error'."""
    cp = model.cp
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            model.problem.solve(solver=solver, **_SOLVER_KW[solver])
            status = str(model.problem.status)
        except cp.error.SolverError as exc:
            status = f"solver_error ({str(exc).splitlines()[0] if str(exc) else 'no detail'})"
    return status, [str(w.message).splitlines()[0] for w in caught]


def solve_lmi(A: np.ndarray, B: np.ndarray, prm: LmiParams,
              opt: SolverOptions | None = None, *, K: np.ndarray | None = None) -> LmiResult:
    """Solve Algorithm 1 or 2 for one plant ``(A, B)`` and certify the result.

    Parameters
    ----------
    A, B : ndarray
        ``n x n`` and ``n x p``.
    prm : LmiParams
    opt : SolverOptions, optional
    K : ndarray, optional
        ``p x n``: certify this gain instead of designing one.  ``Y`` is then
        not a variable but ``K M``, which is linear in ``M``, so the problem is
        still an LMI; a feasible point proves that Lemma ``chap_7_theorem``
        holds for this ``K`` at ``prm`` (the returned ``K`` is ``K`` itself,
        recomputed as ``Y M^-1``).  Direct backend only.

    Returns
    -------
    LmiResult
        With ``certificate.status`` ``CERTIFIED``; or, only in best-effort mode,
        possibly ``UNCERTIFIED`` (with ``certificate.t``).

    Raises
    ------
    InfeasibleError
        The solver proves infeasibility, or (feasibility mode) returns no point that
        passes the certificate; ``.status`` is the solver status.
    SolverError
        No usable answer from any solver (errors, unbounded).
    """
    opt = opt or SolverOptions()
    A = np.atleast_2d(np.asarray(A, float))
    B = np.atleast_2d(np.asarray(B, float))
    if B.shape[0] != A.shape[0] or A.shape[0] != A.shape[1]:
        raise ValueError(f"incompatible shapes A{A.shape} B{B.shape}")
    if K is not None:
        K = np.atleast_2d(np.asarray(K, float))
        if K.shape != (B.shape[1], A.shape[0]):
            raise ValueError(f"K must be {B.shape[1]}x{A.shape[0]}, got {K.shape}")
        if opt.backend != "direct":
            raise ValueError("a fixed gain K is supported by the direct backend only")
    t0 = time.perf_counter()
    if opt.backend == "direct":
        model = _Direct(A, B, prm, opt, K)
        run = lambda s: model.solve(s) + ([],)  # noqa: E731
    else:
        model = _model(A, B, prm, opt)
        model.set(prm)

        def run(s):
            status, w = _run(model, s)
            if not status.startswith("optimal"):
                return status, None, None, w
            t = float(model.t.value) if model.t is not None else None
            return status, model.values(), t, w
    solvers = [opt.solver] + ([opt.fallback] if opt.fallback and opt.fallback != opt.solver
                              else [])
    tried: list[str] = []
    notes: list[str] = []
    accepted: tuple[str, str] | None = None
    v = t = None
    for s in solvers:
        status, vs, ts, w = run(s)
        notes += w
        tried.append(f"{s}: {status}")
        if status == "optimal":
            accepted, v, t = (s, status), vs, ts
            break
        if status in ("infeasible", "infeasible_inaccurate"):
            raise InfeasibleError(
                f"LMIs infeasible at tau_bar = {prm.tau_bar:g} (algorithm {prm.algorithm}; "
                f"{s} reports {status})", status)
        if status == "optimal_inaccurate" and opt.best_effort and accepted is None:
            # Best effort is uncertified anyway; an optimum on the boundary of the cone
            # is typically reported inaccurate.  Do not spend the fallback's time on it.
            accepted, v, t = (s, status), vs, ts
            break
    if accepted is None or v is None:
        if any("optimal_inaccurate" in t for t in tried):
            raise InfeasibleError(
                f"LMIs not certifiable at tau_bar = {prm.tau_bar:g} (algorithm "
                f"{prm.algorithm}; {'; '.join(tried)})", "optimal_inaccurate")
        raise SolverError(f"no usable solution at tau_bar = {prm.tau_bar:g} "
                          f"({'; '.join(tried)})")
    K, cert = certify(A, B, v, prm, solver=accepted[0], solver_status=accepted[1], t=t,
                      cert_margin=opt.cert_margin)
    dt = time.perf_counter() - t0
    if not cert.certified and not opt.best_effort:
        raise InfeasibleError(
            f"LMI solution at tau_bar = {prm.tau_bar:g} fails the certificate: "
            f"{'; '.join(cert.reasons)}", accepted[1])
    return LmiResult(K=K, variables=v, certificate=cert, params=prm, solve_time=dt,
                     mode="best_effort" if opt.best_effort else "feasibility",
                     warnings=tuple(notes))
