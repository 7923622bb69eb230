"""Exact constant-delay margin of ``x'(t) = A x(t) + A1 x(t - tau)``.

For the closed loop of a follower, ``A1 = B K``.  A characteristic root crosses
the imaginary axis at ``s = j omega`` for delay ``tau`` iff
``det(j omega I - A - A1 z) = 0`` with ``z = exp(-j omega tau)``, ``|z| = 1``.
Because ``A, A1`` are real, ``-j omega`` is then an eigenvalue of
``A + A1 conj(z) = A + A1 / z``, so the Kronecker sum
``(A + z A1) (+) (A + A1 / z)`` is singular; multiplying by ``z`` gives the
quadratic eigenvalue problem (Louisell; Chen, Gu and Nett 1995)::

    z^2 (A1 (x) I) + z (A (x) I + I (x) A) + (I (x) A1) = 0,

whose unit-modulus eigenvalues ``z`` contain every crossing.  For each candidate
``z = exp(-j theta)`` the eigenvalue of ``A + A1 exp(-j theta)`` on the imaginary
axis gives ``omega``; ``theta`` is then refined by root-finding on
``Re lambda(theta) = 0`` and the crossing delay is ``tau = theta / omega`` with
``theta`` in ``[0, 2 pi)``.  The delay margin of a system stable at zero delay
is the smallest crossing delay; without crossings it is stable for every
constant delay.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from mascore import validators as val
from mascore.errors import ConfigError
from mascore.jsonio import float_of

__all__ = ["DelayMargin", "Crossing", "delay_margin", "STABLE_ALL_DELAYS", "FINITE",
           "UNSTABLE_AT_ZERO"]

FINITE = "finite"
STABLE_ALL_DELAYS = "stable_for_all_delays"
UNSTABLE_AT_ZERO = "unstable_at_zero_delay"


@dataclass(frozen=True)
class Crossing:
    """An imaginary-axis root ``j omega`` at delay ``tau`` (the smallest of its family
    ``tau + 2 pi k / omega``)."""

    omega: float
    tau: float
    residual: float  # sigma_min(j omega I - A - A1 exp(-j omega tau)) / scale


@dataclass(frozen=True)
class DelayMargin:
    """Result of :func:`delay_margin`.

    Attributes
    ----------
    status : str
        ``finite``, ``stable_for_all_delays`` or ``unstable_at_zero_delay``.
    tau : float
        The delay margin (``inf`` if stable for all delays, ``0`` if unstable at
        zero delay).
    omega : float
        Crossing frequency at ``tau`` (``nan`` if none).
    zero_delay_max_re : float
        ``max Re eig(A + A1)``.
    crossings : tuple of Crossing
        Every crossing found, sorted by ``tau``.
    """

    status: str
    tau: float
    omega: float
    zero_delay_max_re: float
    crossings: tuple[Crossing, ...]

    def as_dict(self) -> dict:
        """Plain dict (floats as they are: write it with :func:`mascore.jsonio.to_json`).

        The crossings' residuals are left out.
        """
        return {"status": self.status, "tau": self.tau, "omega": self.omega,
                "zero_delay_max_re": self.zero_delay_max_re,
                "crossings": [{"omega": c.omega, "tau": c.tau} for c in self.crossings]}

    @classmethod
    def from_dict(cls, d: Mapping, where: str = "margin",
                  error: type[ConfigError] = ConfigError) -> "DelayMargin":
        """The inverse of :meth:`as_dict` after :func:`mascore.jsonio.to_json`
        (residuals come back as NaN)."""
        val.table(d, where, required=("status", "tau", "omega", "zero_delay_max_re"),
                  error=error)
        status = val.choice(d["status"], f"{where}.status",
                            (FINITE, STABLE_ALL_DELAYS, UNSTABLE_AT_ZERO), error=error)
        fl = lambda v, f: float_of(v, f, error=error)  # noqa: E731
        cr = []
        for k, c in enumerate(val.array(d.get("crossings", []), f"{where}.crossings",
                                        error=error)):
            w = f"{where}.crossings[{k}]"
            val.table(c, w, required=("omega", "tau"), error=error)
            cr.append(Crossing(fl(c["omega"], f"{w}.omega"), fl(c["tau"], f"{w}.tau"), math.nan))
        return cls(status, fl(d["tau"], f"{where}.tau"), fl(d["omega"], f"{where}.omega"),
                   fl(d["zero_delay_max_re"], f"{where}.zero_delay_max_re"), tuple(cr))


def _bisect(g, a: float, b: float, fa: float, iters: int = 200) -> float:
    """Root of ``g`` in ``[a, b]`` (``g(a) g(b) < 0``) by the Illinois method."""
    fb = g(b)
    for _ in range(iters):
        c = (a * fb - b * fa) / (fb - fa)
        fc = g(c)
        if fc == 0 or abs(b - a) <= 4 * np.finfo(float).eps * max(1.0, abs(c)):
            return c
        if fc * fb < 0:
            a, fa = b, fb
        else:
            fa *= 0.5
        b, fb = c, fc
    return b


def _pencil_eigs(L: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Finite eigenvalues ``z`` of ``L v = z R v`` with numpy only.

    With a shift ``s`` that is not an eigenvalue, ``(L - s R)^{-1} R v = w v`` with
    ``w = 1 / (z - s)``; ``w = 0`` are the infinite eigenvalues.  (This keeps
    scipy.linalg out of the import path of the command line.)
    """
    m = L.shape[0]
    for s in (0.4137 + 0.2791j, -0.3311 + 0.5923j, 1.9 - 0.7j):
        T = L - s * R
        if np.linalg.cond(T) < 1e10:
            w = np.linalg.eigvals(np.linalg.solve(T, R.astype(complex)))
            big = np.abs(w) > 1e-10 * max(1.0, float(np.max(np.abs(w))) if m else 1.0)
            return s + 1.0 / w[big]
    raise np.linalg.LinAlgError("no regular shift found for the crossing pencil")


def _re_eig_near(A: np.ndarray, A1: np.ndarray, theta: float, target: complex) -> complex:
    ev = np.linalg.eigvals(A + A1 * np.exp(-1j * theta))
    return ev[np.argmin(np.abs(ev - target))]


def _refine(A: np.ndarray, A1: np.ndarray, theta0: float, lam0: complex,
            scale: float) -> tuple[float, float] | None:
    """Refine ``theta`` so that the eigenvalue near ``lam0`` has zero real part."""
    def f(th: float, target=[lam0]) -> float:  # noqa: B006 - tracking state
        lam = _re_eig_near(A, A1, th, target[0])
        target[0] = lam
        return lam.real

    f0 = f(theta0)
    if abs(f0) <= 1e-14 * scale:
        th = theta0
    else:
        th = None
        for h in (1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2):
            a, b = theta0 - h, theta0 + h
            fa = f(a, [lam0])
            fb = f(b, [lam0])
            if fa == 0:
                th = a
                break
            if fb == 0:
                th = b
                break
            if fa * fb < 0:
                g = lambda x: _re_eig_near(A, A1, x, lam0).real  # noqa: E731
                th = _bisect(g, a, b, fa)
                break
        if th is None:
            return None  # a tangency without a sign change: keep the unrefined value
    lam = _re_eig_near(A, A1, th, lam0)
    return th, float(lam.imag)


def delay_margin(A: np.ndarray, A1: np.ndarray, *, ztol: float = 1e-6) -> DelayMargin:
    """Exact delay margin of ``x' = A x + A1 x(t - tau)`` for constant ``tau >= 0``.

    Parameters
    ----------
    A, A1 : ndarray
        ``n x n`` real matrices.
    ztol : float
        Eigenvalues ``z`` of the quadratic problem with ``| |z| - 1 | <= ztol``
        are candidate crossings (each is then refined and verified).

    Returns
    -------
    DelayMargin
    """
    A = np.atleast_2d(np.asarray(A, float))
    A1 = np.atleast_2d(np.asarray(A1, float))
    n = A.shape[0]
    if A.shape != (n, n) or A1.shape != (n, n):
        raise ValueError(f"A and A1 must be square and equal-sized, got {A.shape}, {A1.shape}")
    scale = max(1.0, float(np.linalg.norm(A, 2) + np.linalg.norm(A1, 2)))
    zero_re = float(np.max(np.linalg.eigvals(A + A1).real))
    I = np.eye(n)
    C2 = np.kron(A1, I)
    C1 = np.kron(A, I) + np.kron(I, A)
    C0 = np.kron(I, A1)
    m = n * n
    L = np.block([[np.zeros((m, m)), np.eye(m)], [-C0, -C1]])
    R = np.block([[np.eye(m), np.zeros((m, m))], [np.zeros((m, m)), C2]])
    z = _pencil_eigs(L, R)
    z = z[np.isfinite(z)]
    cand = z[np.abs(np.abs(z) - 1.0) <= ztol]
    crossings: list[Crossing] = []
    for zc in cand:
        theta0 = (-np.angle(zc / abs(zc))) % (2 * np.pi)
        ev = np.linalg.eigvals(A + A1 * np.exp(-1j * theta0))
        for lam in ev[np.abs(ev.real) <= 1e-4 * scale]:
            ref = _refine(A, A1, theta0, lam, scale)
            th, om = ref if ref is not None else (theta0, float(lam.imag))
            if abs(om) <= 1e-12 * scale:
                continue  # omega = 0: a root at s = 0 for every delay (see zero_re)
            if om < 0:  # the conjugate pair: z -> conj z, omega -> -omega
                om, th = -om, (-th) % (2 * np.pi)
            tau = float(th / om)
            res = float(np.linalg.svd(1j * om * I - A - A1 * np.exp(-1j * th),
                                      compute_uv=False)[-1]) / scale
            if res > 1e-6:
                continue
            if not any(abs(c.tau - tau) <= 1e-9 * max(1.0, tau) and abs(c.omega - om) <= 1e-9
                       * max(1.0, om) for c in crossings):
                crossings.append(Crossing(omega=om, tau=tau, residual=res))
    crossings.sort(key=lambda c: c.tau)
    ztol_re = 1e-10 * scale
    if zero_re >= -ztol_re:
        return DelayMargin(UNSTABLE_AT_ZERO, 0.0, float("nan"), zero_re, tuple(crossings))
    pos = [c for c in crossings if c.tau > 0]
    if not pos:
        return DelayMargin(STABLE_ALL_DELAYS, float("inf"), float("nan"), zero_re,
                           tuple(crossings))
    c = pos[0]
    return DelayMargin(FINITE, c.tau, c.omega, zero_re, tuple(crossings))
