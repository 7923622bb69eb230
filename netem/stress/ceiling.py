"""``netem stress --ceiling``: the highest rate one proxy process (or ``--shards N``) sustains.

The rate doubles from ``--ceiling-from`` (default 1,000 msg/s) until a run is
not sustained, then bisects between the highest sustained rate and the
lowest failed one until they are within 10 % (rates rounded to 100 msg/s).
Every step is a whole ``netem stress`` run with the configuration's shards (one:
the proxy is the router; N: N proxy processes behind a router), with its floor
(the bare transport at the same rate, interleaved: :mod:`netem.stress.paired`)
unless ``--no-floor``.  A rate is sustained when (:func:`failures`):

* nothing is lost unexpectedly and every copy arrives;
* the receiver's throughput is at least 97 % of the rate (no growing backlog);
* the release error's p99 is at most ``--ceiling-p99-ms`` (default 20 ms: a
  backlog, not the host's jitter);
* the busiest proxy's CPU while traffic ran is below 95 % of one core;
* with ``--budget-ratio``: the proxy's p99 is within that many times the floor's.

When the floor itself fails at a rate (it loses messages or falls behind) the
limit is the host's (publisher, receiver, router), not the proxy's, and the
search says so.  :func:`failures` and :func:`next_rate` are pure.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable

from mascore.errors import ConfigError
from netem.stress.paired import Paired, result_json
from netem.stress.report import StressResult
from netem.stress.spec import StressConfig

__all__ = ["Criteria", "Step", "Ceiling", "failures", "next_rate", "search_ceiling"]

#: Throughput below this fraction of the rate is a backlog.
KEEP_UP = 0.97


@dataclass(frozen=True)
class Criteria:
    """What a sustained rate must meet (see the module docstring).

    Attributes
    ----------
    p99_ms : float
        Largest release-error p99.
    cpu_share : float
        The proxy's CPU while traffic ran must stay below this fraction of one core.
    budget_ratio : float or None
        Largest proxy p99 / floor p99 (None: not judged).
    """

    p99_ms: float = 20.0
    cpu_share: float = 0.95
    budget_ratio: float | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.p99_ms, (int, float)) and math.isfinite(self.p99_ms)
                and self.p99_ms > 0):
            raise ConfigError(f"--ceiling-p99-ms: must be a number > 0, got {self.p99_ms!r}")
        if not 0 < self.cpu_share <= 1:
            raise ConfigError(f"cpu_share: must be in (0, 1], got {self.cpu_share!r}")


@dataclass(frozen=True)
class Step:
    """One rate tried: its runs and why it was not sustained (empty: sustained)."""

    rate: float
    proxy: StressResult
    floor: StressResult | None
    failed: tuple[str, ...]

    @property
    def host_limit(self) -> bool:
        """The floor itself failed at this rate."""
        return any(f.startswith("the bare transport") for f in self.failed)

    def line(self) -> str:
        p = self.proxy
        out = (f"[ceiling] {self.rate:g} msg/s: proxy throughput {p.throughput:.0f} msg/s, "
               f"lost {p.lost}, p50 {p.p50_ms:.3f} ms, p99 {p.p99_ms:.3f} ms, CPU "
               f"{100 * p.cpu_share:.0f} % of one core")
        if self.floor is not None:
            pair = Paired(self.floor, p)
            out += (f"; floor p99 {self.floor.p99_ms:.3f} ms, ratio p99 "
                    f"{pair.ratio_p99:.2f}x")
        out += f"; steal {100 * p.steal:.1f} %: "
        return out + ("sustained" if not self.failed else "NOT sustained (" +
                      "; ".join(self.failed) + ")")


@dataclass(frozen=True)
class Ceiling:
    """The search's steps, the highest sustained rate (0: none) and why it stopped."""

    steps: tuple[Step, ...]
    sustained: float
    reason: str
    shards: int = 1

    def report(self) -> str:
        who = "one proxy process" if self.shards == 1 else f"{self.shards} proxy shards"
        head = (f"ceiling, {who}: {self.sustained:g} msg/s sustained"
                if self.sustained else f"ceiling, {who}: no rate sustained")
        return head + f"; stopped: {self.reason}"

    def to_json(self) -> dict:
        return {"sustained": self.sustained, "reason": self.reason, "shards": self.shards,
                "steps": [{"rate": s.rate, "failed": list(s.failed),
                           "proxy": result_json(s.proxy),
                           "floor": result_json(s.floor) if s.floor is not None else None}
                          for s in self.steps]}


def failures(proxy: StressResult, floor: StressResult | None,
             criteria: Criteria) -> tuple[str, ...]:
    """Why ``proxy`` (with its ``floor``) is not sustained at its rate; empty if it is."""
    out = []
    if floor is not None and (floor.lost or not floor.throughput >= KEEP_UP * floor.rate):
        out.append(f"the bare transport itself lost {floor.lost} and carried "
                   f"{floor.throughput:.0f} msg/s: the host's limit")
    if proxy.lost or proxy.missing_copies:
        out.append(f"lost {proxy.lost}, copies missing {proxy.missing_copies}")
    if not proxy.throughput >= KEEP_UP * proxy.rate:
        out.append(f"throughput {proxy.throughput:.0f} msg/s below {100 * KEEP_UP:.0f} % of the "
                   "rate (a backlog)")
    if not proxy.p99_ms <= criteria.p99_ms:
        out.append(f"p99 {proxy.p99_ms:.3f} ms above {criteria.p99_ms:g} ms")
    if proxy.cpu_share >= criteria.cpu_share:
        out.append(f"proxy CPU {100 * proxy.cpu_share:.0f} % of one core")
    if criteria.budget_ratio is not None and floor is not None:
        ratio = Paired(floor, proxy).ratio_p99
        if not ratio <= criteria.budget_ratio:
            out.append(f"p99 ratio to the floor {ratio:.2f}x above {criteria.budget_ratio:g}x")
    return tuple(out)


def next_rate(start: float, lo: float, hi: float | None, *, rel_tol: float = 0.1,
              grain: float = 100.0) -> float | None:
    """The next rate to try, or None when the search is done.

    Parameters
    ----------
    start : float
        The first rate.
    lo : float
        The highest sustained rate so far (0: none).
    hi : float or None
        The lowest rate not sustained so far (None: none yet).
    rel_tol : float
        Stop when ``hi - lo <= rel_tol * lo``.
    grain : float
        Rates are rounded to multiples of this.
    """
    if hi is None:
        return start if lo == 0 else 2 * lo
    if lo == 0 or hi - lo <= rel_tol * lo:
        return None
    mid = round((lo + hi) / 2 / grain) * grain
    return None if mid <= lo or mid >= hi else mid


Measure = Callable[[StressConfig], "tuple[StressResult, StressResult | None]"]


def _measure(with_floor: bool) -> Measure:
    """``cfg -> (proxy, floor)``: one run with its floor, or the proxy alone."""
    from netem.stress.orchestrate import run_paired, run_stress

    def measure(cfg: StressConfig):
        if with_floor:
            pair = run_paired(cfg)
            return pair.proxy, pair.floor
        return run_stress(cfg), None

    return measure


def search_ceiling(config: StressConfig, criteria: Criteria = Criteria(), *,
                   start: float = 1000.0, with_floor: bool = True, max_runs: int = 10,
                   measure: Measure | None = None,
                   on_step: Callable[[Step], None] | None = None) -> Ceiling:
    """Ramp ``config``'s rate with its shards (see the module docstring).

    Parameters
    ----------
    config : StressConfig
        Links, payload, profile, duration, impairments, shards; its rate is replaced.
    criteria : Criteria
    start : float
        The first rate (msg/s).
    with_floor : bool
        Run the floor at every rate.
    max_runs : int
        At most this many rates.
    measure : callable, optional
        ``config -> (proxy result, floor result or None)``; by default
        :func:`netem.stress.orchestrate.run_paired` (or ``run_stress`` without
        the floor).  Tests pass a fake.
    on_step : callable, optional
        Called with each :class:`Step` as it is measured (the command prints it).
    """
    if measure is None:
        measure = _measure(with_floor)
    if not (isinstance(start, (int, float)) and math.isfinite(start) and start > 0):
        raise ConfigError(f"--ceiling-from: must be a rate > 0, got {start!r}")
    steps: list[Step] = []
    lo, hi, bad = 0.0, None, None
    rate = next_rate(start, lo, hi)
    while rate is not None and len(steps) < max_runs:
        cfg = dataclasses.replace(config, rate=float(rate))
        proxy, floor = measure(cfg)
        step = Step(rate=float(rate), proxy=proxy, floor=floor,
                    failed=failures(proxy, floor, criteria))
        steps.append(step)
        if on_step is not None:
            on_step(step)
        if step.failed:
            hi, bad = rate, step
            if step.host_limit:
                break
        else:
            lo = rate
        rate = next_rate(start, lo, hi)
    if bad is None:
        reason = f"every rate up to {lo:g} msg/s sustained (after {len(steps)} runs)"
    elif bad.host_limit:
        reason = (f"at {bad.rate:g} msg/s the bare transport itself failed: the host's limit, "
                  f"not the proxy's ({'; '.join(bad.failed)})")
    else:
        reason = f"at {bad.rate:g} msg/s: " + "; ".join(bad.failed)
    return Ceiling(steps=tuple(steps), sustained=lo, reason=reason, shards=config.shards)
