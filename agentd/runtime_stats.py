"""The agent runtime's final counters (``agentd run --stats``, the exit line).

:func:`runtime_stats` reads an :class:`agentd.runtime.AgentRuntime`: ticks,
lateness, overruns, publications, wire counters, the model's counters, the
restore (``restored_from``, ``rejoined_at``), checkpoints, CPU, memory, Rerun.
"""

from __future__ import annotations

import os
import resource
from array import array

import numpy as np

from mascore.host import host_steal, steal_fraction

__all__ = ["percentiles_ms", "runtime_stats", "delivery_stats"]


def percentiles_ms(values_ns) -> dict:
    """p50/p99/max (ms) of a sequence of ns values."""
    a = np.frombuffer(values_ns, dtype=np.int64) if isinstance(values_ns, array) else np.asarray(values_ns)
    if a.size == 0:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    return {"p50": float(np.percentile(a, 50)) / 1e6, "p99": float(np.percentile(a, 99)) / 1e6,
            "max": float(a.max()) / 1e6, "n": int(a.size)}


def runtime_stats(rt) -> dict:
    """The final counters of an :class:`agentd.runtime.AgentRuntime` (the stats JSON)."""
    t1 = os.times()
    wall_s = max(1e-9, (rt.clock.wall_ns() - rt.started_wall_ns) * 1e-9) \
        if rt.started_wall_ns else 0.0
    cpu_s = (t1.user - rt.cpu0.user) + (t1.system - rt.cpu0.system)
    with rt._lock:
        links = {name: c.as_dict() for name, c in rt.counters.items()}
        for name, (peak,) in rt.peaks.items():
            if name in links:           # the largest |x_k| accepted on the link
                links[name]["max_abs"] = peak
    accepted = sum(c["accepted"] for c in links.values())
    rejected: dict[str, int] = {}
    for c in links.values():
        for r, n in c["rejected"].items():
            rejected[r] = rejected.get(r, 0) + n
    st = rt.state
    out = {
        "agent": rt.id,
        "run": rt.run,
        "ticks": rt.k,
        "scenario_time": rt.t_ns(rt.k) * 1e-9,
        "catch_up_ticks": rt.catch_up_ticks,
        "restored_from": rt.restored_from,
        "rejoined_at": rt.rejoined_at,
        "restores": rt.restores,
        "lost_before_rejoin": rt.lost_before_rejoin,
        "overruns": rt.overruns,
        "overrun_ticks": list(rt.overrun_ticks),    # the first OVERRUN_LOG, in order
        "wakes": rt.wakes,
        "lateness_ms": percentiles_ms(rt.lateness_ns),
        # sequence numbers used; a restored agent's go on as if it had published
        # while away (those are seq_skipped)
        "published": dict(rt.seq),
        "seq_skipped": dict(rt.seq_skipped),
        "publish_errors": rt.publish_errors,
        "handler_errors": rt.handler_errors,
        "held_back": rt.held_back,
        "deliveries": delivery_stats(rt),
        "wire": {"accepted": accepted, "rejected": rejected,
                 "total_rejected": sum(rejected.values()), "links": links},
        "model": {"stale": dict(st.stale), "unexpected": st.unexpected,
                  "stale_ticks": _stale_ticks(rt.model, st)},
        "wall_seconds": wall_s,
        "cpu_seconds": cpu_s,
        "cpu_fraction": cpu_s / wall_s if wall_s else None,
        # CPU the hypervisor stole from the whole host while the loop ran (None: unknown)
        "host_steal_fraction": _finite(steal_fraction(rt.steal0, host_steal())),
        "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }
    if rt.checkpoints is not None:
        out["checkpoints"] = rt.checkpoints.stats()
    if rt.logger is not None:
        lg = rt.logger.stats()
        lg["loop_us_per_publish_tick"] = (rt.log_submit_ns / 1e3 / rt.log_submits
                                          if rt.log_submits else 0.0)
        out["rerun"] = lg
    return out


def delivery_stats(rt) -> dict:
    """Did netem's deliveries reach this agent by the tick that should use them?

    ``links``: per in-link (``kind_src``) the deliveries stamped with their release
    instant (netem's bundles), how many arrived after the first tick at or after
    it (``missed``: they wait for a later tick), the scenario seconds they waited
    beyond it in all (``added_s``) and the longest (``max_added_s``);
    ``wall_ms``: percentiles of release -> arrival in wall ms (the netem -> agent
    hop, the release loop's own error included; over the newest
    :data:`agentd.runtime.HOP_KEEP` deliveries), against a slack of half a tick;
    ``first_missed_t``: the scenario times of the first 20 misses.
    """
    with rt._lock:
        links = {name: list(v) for name, v in rt.deliveries.items()}
        hop = array("q", rt.delivery_wall_ns)
    return {
        "links": {name: {"n": n, "missed": m, "added_s": a * 1e-9, "max_added_s": mx * 1e-9}
                  for name, (n, m, a, mx) in links.items()},
        "wall_ms": percentiles_ms(hop),
        "slack_ms": rt.dt_ns / rt.clock.scale / 2e6,
        "first_missed_t": list(rt.missed_at),
    }


def _finite(v: float) -> float | None:
    return v if v == v else None


def _stale_ticks(model, state) -> dict:
    """``{"obs_<src>": ticks}``: the ticks each in-link's sample was stale."""
    return {f"obs_{s}": n for s, n in zip(getattr(model, "in_links", ()), state.stale_ticks)}
