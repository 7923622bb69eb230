"""Convergence of a simulated run, and the largest input delay that still converges.

:func:`converged` judges one follower of a :class:`agentd.simulate.SimResult`
by a :class:`ConvergenceCriterion`; :func:`input_delay_margins` bisects the
mean input delay ``tau_u`` per follower on simulated runs (the reproduction's
"largest tau_u converging" column).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from agentd.simulate import SimConfig, SimResult, simulate
from design.transforms import with_input_delay
from mascore.errors import ConfigError

__all__ = ["ConvergenceCriterion", "Verdict", "converged", "MarginResult", "input_delay_margins"]


@dataclass(frozen=True)
class ConvergenceCriterion:
    """When a run counts as converged (per follower).

    With ``E(a, b)`` the largest tracking-error norm ``||y_i - y_0||`` over
    ``[a, b]`` and ``T`` the run's end: the follower converged iff every sample
    is finite and ``E(T - window/2, T) <= threshold`` (times ``E(0, window/2)``
    when ``relative``) and the error is not growing,
    ``E(T - window/2, T) <= E(T - window, T - window/2)`` (or already below
    ``floor``).

    Attributes
    ----------
    window : float
        Scenario seconds at the end of the run that are judged.
    threshold : float
        Largest admissible error at the end.
    floor : float
        Below this the growth test is waived (numerical zero).
    relative : bool
        Threshold relative to the largest error of the first ``window/2``.
    """

    window: float = 100.0
    threshold: float = 0.05
    floor: float = 1e-6
    relative: bool = False


@dataclass(frozen=True)
class Verdict:
    """The judgement of one follower's run."""

    converged: bool
    late: float      # E(T - window/2, T)
    early: float     # E(T - window, T - window/2)
    finite: bool


def converged(result: SimResult, i: int, crit: ConvergenceCriterion = ConvergenceCriterion()) -> Verdict:
    """Judge follower ``i`` of ``result`` by ``crit`` (see :class:`ConvergenceCriterion`)."""
    t = result.agents[i].t
    e = result.tracking_norm(i)
    finite = bool(np.all(np.isfinite(e)))
    if not finite:
        return Verdict(False, math.inf, math.inf, False)
    T = float(t[-1])
    half = crit.window / 2.0
    late_sel = t >= T - half
    early_sel = (t >= T - crit.window) & ~late_sel
    late = float(np.max(e[late_sel])) if np.any(late_sel) else math.inf
    early = float(np.max(e[early_sel])) if np.any(early_sel) else math.inf
    thr = crit.threshold
    if crit.relative:
        first = t <= float(t[0]) + half
        thr = thr * float(np.max(e[first]))
    ok = late <= thr and (late <= early or late <= crit.floor)
    return Verdict(ok, late, early, True)


@dataclass(frozen=True)
class MarginResult:
    """Largest tolerated mean input delay per follower, from bisection on simulations.

    ``lo[i]`` converged, ``hi[i]`` did not (``hi[i] = inf`` if even the upper
    end of the search converged, ``lo[i] = nan`` if even the lower end
    failed).  ``runs`` simulations were needed.
    """

    lo: Mapping[int, float]
    hi: Mapping[int, float]
    runs: int
    criterion: ConvergenceCriterion
    config: SimConfig


def input_delay_margins(scenario, gains, config: SimConfig, *, lo: float = 0.0, hi: float = 8.0,
                        tol: float = 0.05, crit: ConvergenceCriterion = ConvergenceCriterion(),
                        agents: Sequence[int] | None = None) -> MarginResult:
    """Bisect the mean input delay ``tau_u`` per follower on simulated runs.

    Every follower's plant loop depends only on its own input delay (the
    observers do not depend on the plants), so one simulation tests a
    different ``tau_u`` for each follower: all followers are bisected at once,
    ``ceil(log2((hi - lo) / tol)) + 2`` runs in all.

    Parameters
    ----------
    scenario : scenario.Scenario
        Its act profiles keep their amplitude and frequency; the offset is
        bisected (see :func:`with_input_delay`).
    gains : design.gains.Gains
    config : SimConfig
        Rates and horizon of each run (the criterion's window must fit).
    lo, hi : float
        Search interval of ``tau_u`` (scenario seconds).
    tol : float
        Width at which the bisection stops.
    """
    ids = tuple(agents or scenario.ids)
    if config.duration < crit.window:
        raise ConfigError(f"duration: {config.duration} is shorter than the convergence window {crit.window}")
    runs = 0

    def run(tau: Mapping[int, float]) -> dict[int, bool]:
        nonlocal runs
        runs += 1
        res = simulate(with_input_delay(scenario, tau), gains, config)
        return {i: converged(res, i, crit).converged for i in ids}

    ok_hi = run({i: hi for i in ids})
    ok_lo = run({i: lo for i in ids})
    L = {i: lo for i in ids}
    H = {i: hi for i in ids}
    active = {i for i in ids if ok_lo[i] and not ok_hi[i]}
    while active and max(H[i] - L[i] for i in active) > tol:
        mid = {i: (0.5 * (L[i] + H[i]) if i in active else L[i] if ok_lo[i] else lo) for i in ids}
        ok = run(mid)
        for i in list(active):
            if ok[i]:
                L[i] = mid[i]
            else:
                H[i] = mid[i]
            if H[i] - L[i] <= tol:
                active.discard(i)
    out_lo = {i: (L[i] if ok_lo[i] else math.nan) for i in ids}
    out_hi = {i: (math.inf if ok_hi[i] else (H[i] if ok_lo[i] else lo)) for i in ids}
    return MarginResult(out_lo, out_hi, runs, crit, config)
