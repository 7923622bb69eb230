"""What a run scored, per follower, from its summary: the same rule live and simulated.

A run of either backend leaves a mas-summary (:mod:`agentd.summary`, the monitor's and the
simulation's format), so the experiment judges both from it, with nothing else:

- ``rms_<k>``: the RMS tracking error of phase ``k`` of the base scenario;
- ``final``: the tracking error norm at the last sample;
- ``late``, ``early``: the largest tracking error over the last half window and the half
  window before it: the run's phases are extended with ``T - window`` and
  ``T - window / 2`` (:func:`judged_phases`), so the summary holds them;
- ``converged``: :class:`agentd.sweep.ConvergenceCriterion`'s rule on ``late`` and
  ``early`` (finite, ``late <= threshold``, and ``late <= early`` or below ``floor``); with
  ``relative``, the threshold is times the largest error of the first half window
  (``first``; the phases then also start a boundary at ``window / 2``);
- ``settling``: the end of the last bin (0.5 s) whose tracking RMS exceeds the threshold;
  NaN when the error is above it at the end.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

from agentd.sweep import ConvergenceCriterion

__all__ = ["judged_phases", "score", "METRIC_COLUMNS"]

#: The per-follower columns :func:`score` gives (``rms_<k>`` come first, one per phase).
METRIC_COLUMNS = ("final", "late", "early", "first", "converged", "settling", "finite")


def judged_phases(phases: tuple[float, ...], duration: float,
                  crit: ConvergenceCriterion) -> tuple[float, ...]:
    """``phases`` with ``T - window`` and ``T - window / 2`` added (``T``: the duration)."""
    extra = {duration - crit.window, duration - crit.window / 2.0}
    if crit.relative:
        extra.add(crit.window / 2.0)
    out = sorted({float(p) for p in phases if p <= duration} | {max(0.0, e) for e in extra}
                 | {0.0, float(duration)})
    return tuple(out)


def _phase_max(agent: Mapping, a: float, b: float) -> float:
    best = -math.inf
    for ph in agent["phases"]:
        if ph["start"] >= a - 1e-9 and ph["stop"] <= b + 1e-9 and ph["samples"]:
            v = ph["max_tracking"]
            best = max(best, math.inf if v is None else float(v))
    return best


def score(summary: Mapping, base_phases: tuple[float, ...],
          crit: ConvergenceCriterion) -> dict[int, dict[str, Any]]:
    """Per follower id: the metrics of the module docstring.

    ``summary`` comes from a run whose phases are :func:`judged_phases` of ``base_phases``.
    """
    T = float(summary["planned_duration"])
    half = crit.window / 2.0
    out: dict[int, dict[str, Any]] = {}
    for key, ag in summary["agents"].items():
        i = int(key)
        row: dict[str, Any] = {}
        for k, (a, b) in enumerate(zip(base_phases[:-1], base_phases[1:])):
            ss, n = 0.0, 0
            for ph in ag["phases"]:
                if ph["start"] >= a - 1e-9 and ph["stop"] <= b + 1e-9 and ph["samples"]:
                    r = ph["rms_tracking"]
                    ss += (math.inf if r is None else float(r)) ** 2 * ph["samples"]
                    n += ph["samples"]
            row[f"rms_{k}"] = math.sqrt(ss / n) if n else math.nan
        finite = bool(ag.get("finite", True))
        late = _phase_max(ag, T - half, T)
        early = _phase_max(ag, T - crit.window, T - half)
        fin = ag.get("final_tracking")
        row["final"] = math.nan if fin is None else float(fin)
        row["late"], row["early"] = late, early
        thr = crit.threshold
        if crit.relative:
            first = _phase_max(ag, 0.0, half)
            row["first"] = first
            thr = crit.threshold * first
        row["finite"] = finite
        row["converged"] = bool(finite and late <= thr
                                and (late <= early or late <= crit.floor))
        row["settling"] = _settling(ag.get("tracking_bins"), thr)
        out[i] = row
    return out


def _settling(bins: Mapping | None, threshold: float) -> float:
    rms = list(bins.get("rms") or ()) if bins else []
    known = [(k, float(v)) for k, v in enumerate(rms) if v is not None]
    if not known or known[-1][1] > threshold:
        return math.nan
    above = [k for k, v in known if v > threshold]
    if not above:
        return float(bins["start"])
    return float(bins["start"]) + (above[-1] + 1) * float(bins["width"])
