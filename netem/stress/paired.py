"""The proxy beside its floor, measured in the same run, and their ratio.

The floor is the bare transport at the same rate, links, payload, duration
and warmup: the publisher's raw messages through a standalone router process
(:mod:`netem.stress.router`) to the same receiver, no proxy work
(:func:`floor_config`).  With one shard the proxy is the router
(``publisher -> proxy -> receiver``), so both paths cross two Zenoh hops
between the same kinds of processes.  The publisher alternates between the
two paths in short segments (:mod:`netem.stress.schedule`;
:func:`netem.stress.orchestrate.run_paired`), so that both meet the same host.

Both errors are taken at the receiver in the same way: the arrival time,
read first thing in the Zenoh callback, minus the time the message was due
there (the floor: its send time, i.e. plain latency; the proxy: its release
target ``t_s + tau(t_s)``, i.e. release error).  With ``--jitter`` the
proxy's error is its own (publish time minus each message's target, from its
stats; :mod:`netem.stress`), not the receiver's, and no ratio is formed.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from mascore.errors import ConfigError
from netem.stress.report import StressResult
from netem.stress.spec import Impairments, StressConfig

__all__ = ["Paired", "floor_config", "check_ratio_options", "result_json"]


def floor_config(config: StressConfig) -> StressConfig:
    """The bare transport's run for ``config``: same rate, links, payload, duration, warmup."""
    return dataclasses.replace(config, direct=True, impairments=Impairments(), shards=1,
                               spin_us=None, receive=None)


def check_ratio_options(config: StressConfig, *, floor: bool,
                        budget_ratio: float | None) -> None:
    """Refuse a ratio budget that cannot be judged (one line naming the option).

    Raises
    ------
    ConfigError
        ``--budget-ratio`` not a number > 0, or given with ``--direct``,
        ``--no-floor`` or ``--jitter`` (no receiver-side release error).
    """
    if budget_ratio is None:
        return
    if isinstance(budget_ratio, bool) or not isinstance(budget_ratio, (int, float)) \
            or not math.isfinite(budget_ratio) or not budget_ratio > 0:
        raise ConfigError(f"--budget-ratio: must be a number > 0, got {budget_ratio!r}")
    if config.direct:
        raise ConfigError("--budget-ratio: compares the proxy with its floor; not with --direct")
    if not floor:
        raise ConfigError("--budget-ratio: needs the floor; not with --no-floor")
    if config.impairments.jitter is not None:
        raise ConfigError("--budget-ratio: with --jitter the proxy's error is its own, not the "
                          "receiver's; no ratio to the floor")


@dataclass(frozen=True)
class Paired:
    """The floor's run and the proxy's, measured in the same invocation.

    Attributes
    ----------
    floor : StressResult
        The bare transport (``direct``).
    proxy : StressResult
        The proxy run.
    """

    floor: StressResult
    proxy: StressResult

    @property
    def comparable(self) -> bool:
        """Both errors taken at the receiver (not with jitter, not with nothing measured)."""
        return (self.proxy.error_source == "receiver" and self.proxy.measured > 0
                and self.floor.measured > 0)

    def _ratio(self, a: float, b: float) -> float:
        return a / b if self.comparable and b > 0 else math.nan

    @property
    def ratio_p99(self) -> float:
        """proxy p99 / floor p99 (NaN when not :attr:`comparable`)."""
        return self._ratio(self.proxy.p99_ms, self.floor.p99_ms)

    @property
    def ratio_p50(self) -> float:
        """proxy p50 / floor p50 (NaN when not :attr:`comparable`)."""
        return self._ratio(self.proxy.p50_ms, self.floor.p50_ms)

    def within_ratio(self, budget: float) -> bool:
        """``ratio_p99 <= budget`` and the floor delivered everything."""
        return self.floor.lost == 0 and self.ratio_p99 <= budget

    def summary(self) -> str:
        """Lines setting the proxy beside its floor."""
        f, p = self.floor, self.proxy
        lines = [
            f"floor ({f.path}, same rate, links, payload, duration): p50 {f.p50_ms:.3f} ms, "
            f"p99 {f.p99_ms:.3f} ms, max {f.max_ms:.3f} ms, lost {f.lost}; steal "
            f"{100 * f.steal:.1f} %",
            f"proxy ({p.path}): p50 {p.p50_ms:.3f} ms, p99 {p.p99_ms:.3f} ms, max "
            f"{p.max_ms:.3f} ms, lost {p.lost}; steal {100 * p.steal:.1f} %",
        ]
        if self.comparable:
            lines.append(f"ratio proxy / floor (both at the receiver; release error against "
                         f"latency): p50 {self.ratio_p50:.2f}x, p99 {self.ratio_p99:.2f}x")
        else:
            lines.append("ratio proxy / floor: not formed (the proxy's error is its own with "
                         "--jitter, or nothing was measured)")
        if f.lost:
            lines.append(f"floor: {f.lost} messages lost by the bare transport itself")
        return "\n".join(lines)

    def to_json(self) -> dict:
        """The proxy's result at the top level, the floor's under ``floor``, the ratios."""
        d = result_json(self.proxy)
        d["floor"] = result_json(self.floor)
        d["ratio_p50"] = self.ratio_p50
        d["ratio_p99"] = self.ratio_p99
        return d


def result_json(res: StressResult) -> dict:
    """A result as ``--json`` prints it (without the proxies' raw stats)."""
    d = {k: v for k, v in res.__dict__.items() if k != "proxy_stats"}
    d["missing_copies"] = res.missing_copies
    own = res.proxy_release_error()
    d["own_p50_ms"], d["own_p99_ms"] = own if own is not None else (math.nan, math.nan)
    return d
