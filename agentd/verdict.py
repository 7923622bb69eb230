"""The verdict of a live run: does it match its offline prediction, and did the host keep up?

Pure: summaries, comparison and stats in, a :class:`Verdict` out (no I/O);
``deploy/verdict.py`` is the command around it.

The prediction (``agentd simulate``) delivers every message on time: a release
at scenario instant ``r`` is used by the first tick at or after ``r``.  A live
run is faithful to that only while the host's transport fits in the slack the
time grid leaves it:

* **netem -> agent.**  Releases sit half a tick after the publication ticks
  (:attr:`netem.wiring.TimeGrid.release_offset_ns`), so a delivery has half a
  tick of *wall clock*, ``1 / (2 tick_hz)`` (2.5 ms at 200 Hz), whatever the
  time scale.  One that arrives later waits for the next tick: ``dt =
  s / tick_hz`` scenario seconds more delay.  Every agent counts these
  (``deliveries`` in its stats, :func:`agentd.runtime_stats.delivery_stats`).
* **agent -> netem.**  A sample must reach netem before the release instant
  that selects it (its link's delay, ``tau / s`` of wall clock); one that
  arrives later misses that instant and the receiver holds an older sample for
  a publication period or more.  netem counts these (``late_in`` per link).

Both cost scenario time in proportion to the time scale: the same wall-clock
misses add ``s`` times more delay at time scale ``s``.  The host **kept up**
when, on every link, the delay the misses added is at most
:data:`DELIVERY_BUDGET` of the link's mean delay (its profile's mean over the run) (a relative change
of the delay of that size moves the RMS errors of the paper's scenarios by
well under the 5 % tolerance), and when the agents' median tick lateness
adds at most :data:`LATENESS_BUDGET_S` of scenario time.

The verdict (``exit`` code):

* ``0``: the RMS errors match within the tolerance (a host that did not keep
  up is noted, but the run matched anyway);
* ``4``: they do not match *and* the host did not keep up: the prediction's
  premise (on-time deliveries) failed, not the controller.  The line names the
  figures and the largest time scale the same misses would fit at
  (:func:`hold_scale`);
* ``3``: they do not match although the host kept up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["DELIVERY_BUDGET", "LATENESS_BUDGET_S", "HostReport", "Verdict", "host_report",
           "nominal_delays", "delay_stats",
           "hold_scale", "judge", "EXIT_MATCH", "EXIT_MISMATCH", "EXIT_HOST"]

#: Largest delay the missed deliveries may add to a link, relative to its mean delay.
DELIVERY_BUDGET = 0.02
#: Largest scenario time the agents' median tick lateness may add (s).
LATENESS_BUDGET_S = 0.05
#: Margin of the time scale proposed when the host did not keep up.
HOLD_MARGIN = 0.8
EXIT_MATCH, EXIT_MISMATCH, EXIT_HOST = 0, 3, 4


@dataclass(frozen=True)
class HostReport:
    """Did the deliveries of a live run reach their ticks?  (:func:`host_report`)

    Attributes
    ----------
    time_scale : float
        The run's time scale.
    links : dict
        Per link (``kind/src/dst``): ``deliveries`` (stamped with their release
        instant), ``missed`` (arrived after the tick that should use them),
        ``late_in`` (reached netem after the instant that should release them),
        ``added_s`` (the mean scenario delay both added per delivery),
        ``mean_delay_s`` (the receiver's mean measured age) and ``relative``
        (``added_s / mean_delay_s``).
    missed_fraction : float
        All links: (missed + late_in) / deliveries.
    worst_link : str or None
        The link of the largest ``relative``.
    worst_relative : float
        Its ``relative``.
    wall_p99_ms, slack_ms : float or None
        The agents' largest p99 of release -> arrival (wall ms) and half a tick.
    lateness_p50_ms : float
        The agents' largest median tick lateness (wall ms).
    kept_up : bool
        Within :data:`DELIVERY_BUDGET` and :data:`LATENESS_BUDGET_S`.
    reasons : list of str
        What did not keep up, one phrase each.
    hold_scale : float or None
        When not kept up: the largest time scale at which the same wall-clock
        misses fit the budgets (:func:`hold_scale`).
    """

    time_scale: float
    links: dict
    missed_fraction: float
    worst_link: str | None
    worst_relative: float
    wall_p99_ms: float | None
    slack_ms: float | None
    lateness_p50_ms: float
    kept_up: bool
    reasons: list = field(default_factory=list)
    hold_scale: float | None = None

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass(frozen=True)
class Verdict:
    """The one-line verdict, its exit code and the record kept in the summary."""

    code: int
    line: str
    record: dict


def _num(v) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) \
        and math.isfinite(v) else None


def host_report(summary: dict, agent_stats: dict, time_scale: float, *,
                nominal: dict | None = None, budget: float = DELIVERY_BUDGET,
                lateness_budget_s: float = LATENESS_BUDGET_S) -> HostReport:
    """Judge the host from the agents' stats and netem's counters in the live summary.

    Parameters
    ----------
    summary : dict
        The monitor's live summary (``agents[i].delays`` for the mean ages,
        ``counters.netem.shards[*].links`` for netem's ``late_in``).
    agent_stats : dict
        ``agent id -> stats`` (``agentd run --stats``); missing agents count nothing.
    time_scale : float
        The run's time scale.
    nominal : dict, optional
        ``link -> mean delay`` of its profile over the run (:func:`nominal_delays`): the
        delay the misses are measured against.  Without it, the receiver's mean measured
        age, which an outage inflates (a killed netem leaves the agents holding ever older
        samples), so that the same misses would look smaller on a run with faults.
    """
    links: dict[str, dict] = {}

    def link(name: str) -> dict:
        return links.setdefault(name, {"deliveries": 0, "missed": 0, "late_in": 0,
                                       "added_s": 0.0, "mean_delay_s": None, "relative": 0.0})

    p99s, slacks, p50s = [], [], [0.0]
    for i, st in agent_stats.items():
        lat = _num((st.get("lateness_ms") or {}).get("p50"))
        if lat is not None:
            p50s.append(lat)
        dv = st.get("deliveries") or {}
        p99 = _num((dv.get("wall_ms") or {}).get("p99"))
        if p99 is not None:
            p99s.append(p99)
        if _num(dv.get("slack_ms")) is not None:
            slacks.append(dv["slack_ms"])
        for key, d in (dv.get("links") or {}).items():
            kind, _, src = key.partition("_")
            rec = link(f"{kind}/{src}/{i}")
            n = int(d.get("n") or 0)
            rec["deliveries"] += n
            rec["missed"] += int(d.get("missed") or 0)
            if n:
                rec["added_s"] += float(d.get("added_s") or 0.0) / n
    netem = ((summary.get("counters") or {}).get("netem") or {}).get("shards") or {}
    for shard in netem.values():
        for name, c in (shard.get("links") or {}).items():
            late = int(c.get("late_in") or 0)
            if name not in links and not late:
                continue
            rec = link(name)
            rec["late_in"] += late
            out = int(c.get("out") or 0)
            if out and late:
                rec["added_s"] += float(c.get("late_in_added_s") or 0.0) / out
    agents = summary.get("agents") or {}
    worst, worst_link = 0.0, None
    for name, rec in links.items():
        kind, src, dst = name.split("/")
        ages = (agents.get(dst) or {}).get("delays") or {}
        mean = _num((nominal or {}).get(name))
        if mean is None:
            mean = _num((ages.get("act" if kind == "act" else src) or {}).get("mean"))
        rec["mean_delay_s"] = mean
        rec["relative"] = rec["added_s"] / mean if mean else None   # no age measured
        if rec["relative"] is not None and rec["relative"] > worst:
            worst, worst_link = rec["relative"], name
    n = sum(r["deliveries"] for r in links.values())
    missed = sum(r["missed"] + r["late_in"] for r in links.values())
    frac = missed / n if n else 0.0
    p99 = max(p99s) if p99s else None
    slack = min(slacks) if slacks else None
    late = max(p50s)
    reasons = []
    if worst > budget:
        r = links[worst_link]
        what = f"{100 * frac:.1f} % of deliveries missed their tick ({worst_link}: " \
               f"{r['missed'] + r['late_in']} of {r['deliveries']}, adding " \
               f"{r['added_s']:.3g} s = {100 * worst:.1f} % to its mean delay"
        if r["mean_delay_s"]:
            what += f" of {r['mean_delay_s']:.3g} s"
        what += f" > {100 * budget:g} %"
        if p99 is not None and slack is not None:
            what += f"; netem -> agent p99 {p99:.2f} ms wall against half a tick, {slack:.2f} ms"
        reasons.append(what + ")")
    if late * time_scale > lateness_budget_s * 1e3:
        reasons.append(f"median tick lateness {late:.2f} ms wall adds {late * time_scale / 1e3:.3f} s "
                       f"of scenario time > {lateness_budget_s:g} s")
    kept = not reasons
    hold = None if kept else hold_scale(time_scale, worst, late, budget=budget,
                                        lateness_budget_s=lateness_budget_s)
    return HostReport(time_scale, links, frac, worst_link, worst, p99, slack, late, kept,
                      reasons, hold)


def delay_stats(links, duration: float, points: int = 2001) -> dict:
    """``link name -> (smallest, mean)`` of its delay profile over [0, duration] (scenario s)."""
    n = max(2, points)
    out = {}
    for lk in links:
        f = lk.profile.compile()
        v = [f(duration * k / (n - 1)) for k in range(n)]
        out[lk.name] = (min(v), sum(v) / n)
    return out


def nominal_delays(links, duration: float, points: int = 2001) -> dict:
    """``link name -> mean of its delay profile over [0, duration]`` (scenario s)."""
    return {name: mean for name, (_, mean) in delay_stats(links, duration, points).items()}


def hold_scale(time_scale: float, worst_relative: float, lateness_p50_ms: float, *,
               budget: float = DELIVERY_BUDGET,
               lateness_budget_s: float = LATENESS_BUDGET_S) -> float:
    """The largest time scale (>= 1, one decimal) at which the same misses fit the budgets.

    The misses' wall-clock figures do not depend on the time scale (the slack
    is half a tick of wall clock), and each costs scenario time in proportion
    to it, so the delay they add scales with ``s``: ``s * budget / worst``,
    and ``lateness_budget / lateness``, both times :data:`HOLD_MARGIN`.
    """
    s = time_scale
    cands = [s]
    if worst_relative > 0:
        cands.append(s * budget / worst_relative * HOLD_MARGIN)
    if lateness_p50_ms > 0:
        cands.append(lateness_budget_s * 1e3 / lateness_p50_ms * HOLD_MARGIN)
    return max(1.0, math.floor(min(cands) * 10) / 10)


def judge(cmp: dict, tolerance: float, host: HostReport) -> Verdict:
    """The verdict from ``agentd compare --json`` (simulation A, live B) and the host report."""
    worst, where = 0.0, ""
    for i, ag in cmp["agents"].items():
        for ph in ag["phases"]:
            for m in ("rms_tracking", "rms_observer"):
                r = ph[m].get("rel")
                if r is not None and r > worst:
                    worst, where = r, f"agent {i} {m} [{ph['start']:g}, {ph['stop']:g})"
    missing = list(cmp.get("missing") or ())
    partial = sorted(set(cmp.get("only_a", ())) | set(cmp.get("only_b", ()))
                     | set(cmp.get("not_compared", ())))
    match = worst <= tolerance and not missing
    rms = f"worst relative difference {100 * worst:.2f} % ({where})" if where else \
        "worst relative difference 0 %"
    s = host.time_scale
    if match:
        line = (f"live run matches the prediction: worst relative difference "
                f"{100 * worst:.2f} % <= {100 * tolerance:g} %")
        if not host.kept_up:
            line += f" (although the host did not keep up at time scale {s:g}: " \
                    + "; ".join(host.reasons) + ")"
        code = EXIT_MATCH
    elif not host.kept_up:
        line = (f"the host did not keep up at time scale {s:g}: " + "; ".join(host.reasons)
                + (f"; --time-scale {host.hold_scale:g} would hold" if host.hold_scale < s
                   else "; no time scale would: lighten the host")
                + f" (the prediction assumes on-time deliveries; {rms})")
        code = EXIT_HOST
    else:
        reasons = []
        if worst > tolerance:
            reasons.append(f"worst relative difference {100 * worst:.1f} % ({where}) > "
                           f"{100 * tolerance:g} %")
        reasons += [f"{m}" for m in missing]
        line = "live run does NOT match the prediction: " + "; ".join(reasons)
        code = EXIT_MISMATCH
    record = {"match": match, "exit": code, "worst_relative": worst, "where": where,
              "tolerance": tolerance, "host_kept_up": host.kept_up, "host": host.as_dict(),
              "missing": missing, "phases_not_compared": partial, "line": line}
    return Verdict(code, line, record)
