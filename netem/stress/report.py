"""What a ``netem stress`` run measured (:class:`StressResult`), its verdict and its report."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

from netem.stress.spec import describe_table

__all__ = ["StressResult"]


@dataclass(frozen=True)
class StressResult:
    """What one stress run measured.  Times in ms (wall clock).

    ``lost`` is the unexpected loss: ``sent - received - dropped_loss``, the
    messages that went missing other than those the proxies dropped for the
    configured loss.  ``duplicates`` are the extra copies the receiver got,
    ``proxy_duplicated`` those the proxies made; they must be equal.
    ``error_source`` says what the release error is: ``receiver`` (receiver
    time minus the jitter-free target, warmup excluded) or ``proxy`` (with
    jitter: the proxies' publish time minus each message's own target, from
    their stats; the worst link's p50 / p99).
    """

    links: int
    rate: float
    shards: int
    duration: float
    direct: bool
    payload_bytes: int
    sent: int
    received: int
    lost: int
    duplicates: int
    reordered: int
    throughput: float
    p50_ms: float
    p99_ms: float
    max_ms: float
    mean_ms: float
    measured: int
    rss_peak_kb: tuple[int, ...] = ()
    proxy_stats: dict = field(default_factory=dict, compare=False)
    load: tuple[float, float, float] = (0.0, 0.0, 0.0)
    missing: tuple[tuple[int, int], ...] = ()
    #: CPU time the proxies spent per forwarded message (all shards), microseconds.
    cpu_us_per_msg: float = math.nan
    #: The link table keys put on every link (``Impairments.to_table()``).
    impairments: dict = field(default_factory=dict)
    #: Long-run loss rate of the configured loss model (0 without one).
    loss_configured: float = 0.0
    #: From the proxies' stats: messages offered to their links, dropped for the
    #: configured loss, and extra copies made for the configured duplication.
    proxy_in: int = 0
    dropped_loss: int = 0
    proxy_duplicated: int = 0
    error_source: str = "receiver"
    #: Fraction of the host's CPU stolen by the hypervisor while traffic ran (NaN: unknown).
    steal: float = math.nan
    #: The smallest release error (negative: a message arrived before its target), ms.
    min_ms: float = math.nan
    #: :attr:`netem.stress.StressConfig.topology` and its Zenoh hops, publisher to receiver.
    topology: str = "proxy-router"
    hops: int = 2
    #: CPU of the busiest process carrying the traffic (a proxy; the router of a direct
    #: run) while traffic ran, fraction of one core (NaN: unknown).
    cpu_share: float = math.nan

    @property
    def stats_final(self) -> bool:
        """Whether every proxy's accounting comes from the stats it sent as it stopped."""
        return all(d.get("final") for d in self.proxy_stats.values())

    @property
    def missing_copies(self) -> int:
        """Copies the proxies made that the receiver did not get (negative: extra copies)."""
        return self.proxy_duplicated - self.duplicates

    def proxy_release_error(self) -> tuple[float, float] | None:
        """The proxies' own release error (publish - target), worst link's (p50, p99) in ms."""
        errs = [st["error"] for d in self.proxy_stats.values()
                for st in d.get("links", {}).values() if st["error"]["count"]]
        if not errs:
            return None
        return (max(e["p50_ns"] for e in errs) * 1e-6, max(e["p99_ns"] for e in errs) * 1e-6)

    def ok(self, budget_p99_ms: float = 1.0, budget_p50_ms: float | None = None) -> bool:
        """Within budget: no unexpected loss, every copy delivered, p99 (and p50) in budget."""
        if self.lost or self.missing_copies or not self.measured:
            return False
        if not self.p99_ms <= budget_p99_ms:
            return False
        return budget_p50_ms is None or self.p50_ms <= budget_p50_ms

    @property
    def path(self) -> str:
        """The route of a message, e.g. ``publisher -> proxy (the router) -> receiver``."""
        if self.topology == "direct":
            return "publisher -> router -> receiver"
        if self.topology == "proxy-router":
            return "publisher -> proxy (the router) -> receiver"
        return f"publisher -> router -> {self.shards} proxies -> router -> receiver"

    def report(self) -> str:
        mode = "direct Zenoh pub/sub (no proxy)" if self.direct else f"{self.shards} shard(s)"
        imp = self.impairments
        lines = [
            f"stress: {self.links} links, {self.rate:g} msg/s total, {self.duration:g} s, "
            f"{self.payload_bytes} B payload, {mode}",
            f"  path: {self.path} ({self.hops} Zenoh hops)",
        ]
        if imp:
            lines.append(f"  impairments on every link: {describe_table(imp)}")
        expected = (f" (unexpected; {self.dropped_loss} dropped by the configured loss)"
                    if "loss" in imp else "")
        lines.append(
            f"  sent {self.sent}, received {self.received}, lost {self.lost}{expected}, "
            f"duplicates {self.duplicates}, reordered (receiver) {self.reordered}")
        if "loss" in imp:
            seen = (self.sent - self.received) / self.sent if self.sent else math.nan
            lines.append(
                f"  loss: configured {100 * self.loss_configured:.2f} % (long-run mean), "
                f"proxy dropped {self.dropped_loss} of {self.proxy_in} "
                f"({_pct(self.dropped_loss, self.proxy_in)}), receiver missed "
                f"{self.sent - self.received} of {self.sent} ({100 * seen:.2f} %)")
        if "duplicate" in imp or self.duplicates or self.proxy_duplicated:
            kept = self.proxy_in - self.dropped_loss
            lines.append(
                f"  duplication: configured {100 * float(imp.get('duplicate', 0.0)):.2f} %, "
                f"proxy duplicated {self.proxy_duplicated} of {kept} "
                f"({_pct(self.proxy_duplicated, kept)}), receiver got {self.duplicates} extra "
                f"copies ({self.missing_copies} missing)")
        lines.append(f"  throughput {self.throughput:.0f} msg/s")
        stats = (f"p50 {self.p50_ms:.3f} ms, p99 {self.p99_ms:.3f} ms, max {self.max_ms:.3f} ms, "
                 f"mean {self.mean_ms:.3f} ms")
        if self.error_source == "proxy":
            lines.append(
                f"  release error (proxy publish - per-message target with jitter, from the "
                f"proxy's stats; worst link's p50/p99 over its last 8192 releases, warmup "
                f"included, hop to the receiver excluded) over {self.measured} msgs: {stats}")
        else:
            target = ("send time" if self.direct else
                      "jitter-free fifo target" if imp.get("ordering") == "fifo" else
                      "jitter-free target")
            lines.append(f"  release error (receiver - target) over {self.measured} msgs, "
                         f"against the {target}: {stats}")
            own = self.proxy_release_error()
            if own is not None:
                lines.append(
                    f"  of which the proxy's own timing (publish - target, from its stats; "
                    f"worst link, last 8192 releases): p50 {own[0]:.3f} ms, "
                    f"p99 {own[1]:.3f} ms")
        if self.missing and self.lost:
            lines.append("  not received (src:seq"
                         + (", including those lost on purpose" if "loss" in imp else "")
                         + "): " + " ".join(f"{a}:{b}" for a, b in self.missing[:12]))
        if self.proxy_stats and not self.stats_final:
            lines.append("  proxy stats: a proxy's final stats did not arrive; its loss and "
                         "duplication counts are from its last periodic stats")
        if self.cpu_us_per_msg == self.cpu_us_per_msg:
            lines.append(f"  proxy CPU per message: {self.cpu_us_per_msg:.1f} us "
                         f"(one core saturates near {1e6 / self.cpu_us_per_msg:.0f} msg/s)")
        if self.cpu_share == self.cpu_share:
            who = "the router" if self.direct else "the busiest proxy"
            lines.append(f"  CPU of {who} while traffic ran: {100 * self.cpu_share:.0f} % of "
                         "one core")
        if self.rss_peak_kb:
            lines.append("  proxy peak RSS: " + ", ".join(f"{k / 1024:.1f} MiB"
                                                         for k in self.rss_peak_kb))
        steal = (f"; CPU stolen by the hypervisor while traffic ran: {100 * self.steal:.1f} %"
                 if self.steal == self.steal else "")
        lines.append(f"  load average {self.load[0]:.2f} {self.load[1]:.2f} {self.load[2]:.2f}"
                     f" on {os.cpu_count()} cores{steal}")
        return "\n".join(lines)


def _pct(n: int, d: int) -> str:
    return f"{100.0 * n / d:.2f} %" if d else "-"

