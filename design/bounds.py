"""Certified delay bounds: bisection on ``tau_bar`` and a 1-D search over ``varepsilon``.

``max_certified_tau_bar`` finds the largest ``tau_bar`` for which Algorithm 1 (or
2) returns a *certified* gain (see :mod:`design.lmi`), for a given
``tau_hat, delta, varepsilon``.  Feasibility is monotone in ``tau_bar`` in
practice but not provably so for this LMI family; the bisection therefore
reports the largest certified value it evaluated (a lower bound of the true
supremum), and the bracket it ended with.

``search_varepsilon`` maximises that bound over the descriptor scalar with a
coarse logarithmic grid followed by a golden-section refinement, reporting
progress through a callback (the CLI prints it on stderr).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from design.exceptions import InfeasibleError, SolverError
from design.lmi import LmiParams, LmiResult, SolverOptions, solve_lmi

__all__ = ["TauSearch", "TauBound", "EpsSearch", "max_certified_tau_bar", "search_varepsilon"]

Progress = Callable[[str], None] | None


@dataclass(frozen=True)
class TauSearch:
    """How :func:`max_certified_tau_bar` searches and solves.

    Attributes
    ----------
    tol : float
        Absolute width of the final bracket.
    start : float
        First trial value; the bracket grows by doubling until a value fails or
        ``cap`` is reached.
    cap : float
        Largest value tried.
    options : SolverOptions or None
        Defaults to feasibility mode without the SCS fallback (SCS cannot meet the
        certificate's margins where Clarabel fails, and is slow).
    """

    tol: float = 1e-3
    start: float = 1.0
    cap: float = 100.0
    options: SolverOptions | None = None

    def __post_init__(self) -> None:
        if not (self.tol > 0 and math.isfinite(self.tol)):
            raise ValueError(f"tol must be a positive number, got {self.tol}")
        if not (self.start > 0 and self.cap >= self.start and math.isfinite(self.cap)):
            raise ValueError(f"need 0 < start <= cap < inf, got {self.start}, {self.cap}")


@dataclass(frozen=True)
class TauBound:
    """Largest certified ``tau_bar`` found by bisection.

    Attributes
    ----------
    tau_bar : float
        Largest certified value evaluated (0 if not even ``lo`` is certified; then
        ``result`` is None).
    upper : float
        Smallest value evaluated above ``tau_bar`` that was not certified
        (``inf`` if the cap was reached while still certified).
    varepsilon : float
    evaluations : int
        Number of LMI solves.
    result : LmiResult or None
        The certified solution at ``tau_bar``.
    """

    tau_bar: float
    upper: float
    varepsilon: float
    evaluations: int
    result: LmiResult | None


@dataclass(frozen=True)
class EpsSearch:
    """Result of :func:`search_varepsilon`: the best bound and every point tried."""

    best: TauBound
    tried: tuple[tuple[float, float], ...]  # (varepsilon, tau_bar)


def _certified(A, B, prm: LmiParams, opt: SolverOptions) -> LmiResult | None:
    try:
        r = solve_lmi(A, B, prm, opt)
    except (InfeasibleError, SolverError):
        return None
    return r if r.certificate.certified else None


def max_certified_tau_bar(A: np.ndarray, B: np.ndarray, *, tau_hat: float, delta: float,
                          varepsilon: float, algorithm: int = 1, chi: float | None = None,
                          search: TauSearch = TauSearch(), progress: Progress = None,
                          label: str = "") -> TauBound:
    """Bisection for the largest certified ``tau_bar``.

    Parameters
    ----------
    A, B : ndarray
        The plant.
    tau_hat, delta, varepsilon, algorithm, chi
        Fixed LMI parameters (see :class:`design.lmi.LmiParams`).
    search : TauSearch
        Bracket tolerance, first trial, cap and solver options.
    progress : callable, optional
        Receives one line per evaluation.
    label : str
        Prefix of the progress lines.

    Returns
    -------
    TauBound
    """
    tol, start, cap = search.tol, search.start, search.cap
    opt = search.options or SolverOptions(fallback=None)
    if opt.best_effort:
        opt = replace(opt, best_effort=False)
    evals = 0

    def test(tb: float) -> LmiResult | None:
        nonlocal evals
        evals += 1
        r = _certified(A, B, LmiParams(tb, tau_hat, delta, varepsilon, algorithm, chi), opt)
        if progress:
            progress(f"{label}varepsilon={varepsilon:.4g} tau_bar={tb:.5g}: "
                     f"{'certified' if r else 'not certified'}")
        return r

    lo, best = 0.0, None
    hi = max(start, tol)
    r = test(hi)
    if r is None:
        # Bisect downwards on [0, start]; 0 itself is never assumed certified.
        while hi > tol:
            mid = 0.5 * (lo + hi) if best is not None else 0.5 * hi
            r = test(mid)
            if r is None:
                hi = mid
            else:
                lo, best = mid, r
                break
        if best is None:
            return TauBound(0.0, hi, varepsilon, evals, None)
    else:
        lo, best = hi, r
        hi = min(2 * hi, cap)
        while True:
            if lo >= cap:
                return TauBound(lo, math.inf, varepsilon, evals, best)
            r = test(hi)
            if r is None:
                break
            lo, best = hi, r
            hi = min(2 * hi, cap)
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        r = test(mid)
        if r is None:
            hi = mid
        else:
            lo, best = mid, r
    return TauBound(lo, hi, varepsilon, evals, best)


def search_varepsilon(A: np.ndarray, B: np.ndarray, *, tau_hat: float, delta: float,
                      algorithm: int = 1, chi: float | None = None,
                      eps_range: tuple[float, float] = (0.02, 8.0), grid: int = 8,
                      refine: int = 6, tol: float = 2e-3,
                      options: SolverOptions | None = None, progress: Progress = None,
                      label: str = "") -> EpsSearch:
    """Maximise the certified ``tau_bar`` over ``varepsilon``.

    A logarithmic grid of ``grid`` points over ``eps_range`` is evaluated first;
    then ``refine`` golden-section steps (in ``log varepsilon``) around the best
    grid point.  Each evaluation is a bisection (:func:`max_certified_tau_bar`)
    started from the best bound so far.

    Returns
    -------
    EpsSearch
    """
    lo_e, hi_e = eps_range
    if not (0 < lo_e < hi_e):
        raise ValueError(f"eps_range must satisfy 0 < lo < hi, got {eps_range}")
    cache: dict[float, TauBound] = {}
    best_tb = [0.5]
    steps = grid + 2 + refine          # at most: the grid, the two golden points, the steps
    t_start = time.monotonic()

    def f(le: float) -> float:
        eps = float(math.exp(le))
        key = round(le, 12)
        if key not in cache:
            b = max_certified_tau_bar(
                A, B, tau_hat=tau_hat, delta=delta, varepsilon=eps, algorithm=algorithm,
                chi=chi, search=TauSearch(tol=tol, start=max(best_tb[0], tol), options=options))
            cache[key] = b
            best_tb[0] = max(best_tb[0], b.tau_bar)
            if progress:
                k = len(cache)
                el = time.monotonic() - t_start
                eta = f", ETA {el / k * (steps - k):.0f} s" if k < steps else ""
                progress(f"{label}step {k} of at most {steps}{eta}: varepsilon={eps:.4g}: "
                         f"certified tau_bar = {b.tau_bar:.4f} ({b.evaluations} solves; best "
                         f"so far {best_tb[0]:.4f})")
        return cache[key].tau_bar

    xs = np.linspace(math.log(lo_e), math.log(hi_e), grid)
    vals = [f(x) for x in xs]
    k = int(np.argmax(vals))
    a = xs[max(k - 1, 0)]
    b = xs[min(k + 1, grid - 1)]
    g = (math.sqrt(5) - 1) / 2
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(refine):
        if fc >= fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)
    best = max(cache.values(), key=lambda t: (t.tau_bar, -abs(math.log(t.varepsilon))))
    tried = tuple(sorted((t.varepsilon, t.tau_bar) for t in cache.values()))
    return EpsSearch(best=best, tried=tried)
