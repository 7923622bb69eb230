"""The scale bench's budgets, stop rule, table and plot (bench/bench_scale.py)."""

from __future__ import annotations

import math

#: What one size must meet: the latency budgets of docs/agentd.md ("Footprint"), the
#: release error against its floor measured in the same invocation (2 ms without one).
#: The CPU is what grows with N: the host's cores bound it (:data:`SATURATION`), not a
#: budget (the 80 % of one core of "Footprint" is the default four-follower run's).
BUDGETS = {"lateness_p99_ms": 2.0, "overrun_pct": 0.1, "release_p99_ms": 2.0,
           "release_vs_floor": 1.5}
#: The host saturates at this fraction of its cores (total CPU).
SATURATION = 0.9


def budget_misses(r: dict) -> list[str]:
    """The budgets size ``r`` misses, one phrase each (empty: it meets them all)."""
    out = _latency_misses(r)
    p99 = r["release"]["p99_ms"]
    fl = (r.get("floor") or {}).get("release_p99_ms")
    if fl is not None:
        lim = BUDGETS["release_vs_floor"] * fl
        if not p99 <= lim:
            out.append(f"release error p99 {p99:.2f} ms > {BUDGETS['release_vs_floor']:g}x "
                       f"its floor {fl:.2f} ms")
    elif not p99 <= BUDGETS["release_p99_ms"]:
        out.append(f"release error p99 {p99:.2f} ms > {BUDGETS['release_p99_ms']:g} ms")
    return out


def slope_per_follower(rows: list[dict]) -> float | None:
    """CPU (% of one core) per added follower: the least-squares slope of the total
    against N over the sizes that kept up (None with fewer than two)."""
    pts = [(r["N"], r["total"]) for r in rows if r.get("kept_up") is not False]
    if len(pts) < 2:
        return None
    mx = sum(n for n, _ in pts) / len(pts)
    my = sum(c for _, c in pts) / len(pts)
    sxx = sum((n - mx) ** 2 for n, _ in pts)
    return sum((n - mx) * (c - my) for n, c in pts) / sxx if sxx else None


def _latency_misses(r: dict) -> list[str]:
    out = []
    if r.get("kept_up") is False:       # run_cluster.sh's exit 4: deliveries missed ticks
        notes = [n for n in r.get("run_notes", ()) if not n.startswith("the host did not")]
        out.append("the host did not keep up (run_cluster.sh exit 4)"
                   + (f": {'; '.join(notes)}" if notes else ""))
    if not r["lateness_p99_ms"] <= BUDGETS["lateness_p99_ms"]:
        out.append(f"tick lateness p99 {r['lateness_p99_ms']:.2f} ms > "
                   f"{BUDGETS['lateness_p99_ms']:g} ms")
    if not r["overrun_pct"] <= BUDGETS["overrun_pct"]:
        out.append(f"overruns {r['overrun_pct']:.3f} % > {BUDGETS['overrun_pct']:g} % of ticks")
    return out


def saturation(r: dict, cores: int) -> list[str]:
    """Why the host saturated at size ``r`` (empty: it did not): total CPU at
    :data:`SATURATION` of the cores or more, or the lateness or overrun budget blown."""
    out = []
    if r["total"] >= SATURATION * 100.0 * cores:
        out.append(f"total CPU {r['total']:.1f} % >= {100 * SATURATION:g} % of {cores} cores")
    return out + _latency_misses(r)


def run_log_reasons(text: str, most: int = 3) -> list[str]:
    """Why a run went wrong, from run_cluster.sh's output: its supervisor's lines about a
    process declared hung or killed (the first ``most``, with how many more) and its
    verdict that the host did not keep up (the sentence, cut at 240 characters)."""
    events, late = [], None
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("run_cluster.sh: ") and (" is hung " in line or " exited with " in line):
            events.append(line[len("run_cluster.sh: "):])
        elif line.startswith("the host did not keep up"):
            late = line if len(line) <= 240 else line[:239] + "…"
    out = events[:most]
    if len(events) > most:
        out.append(f"{len(events) - most} more such lines")
    return out + ([late] if late else [])


def _f(v, fmt: str) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


COLUMNS = ("N", "edges", "total %", "floor %", "agent % mean/max", "netem %", "monitor %",
           "RSS MB mean/max", "msg/s", "lateness p99 ms", "floor ms", "overruns % window/run",
           "release p99 ms", "floor ms", "live-sim worst %", "steal %", "probe %", "others %",
           "load")


def row_cells(r: dict) -> list[str]:
    sim = r.get("live_vs_sim")
    fl = r.get("floor") or {}
    return [str(r["N"]), str(r["edges"]), f"{r['total']:.1f}", _f(fl.get("total"), ".1f"),
            f"{r['agent_cpu_mean']:.1f} / {r['agent_cpu_max']:.1f}",
            _f(r["cpu"].get("netem"), ".1f"), _f(r["cpu"].get("monitor"), ".1f"),
            f"{r['rss_mean']:.0f} / {r['rss_max']:.0f}", f"{r['msgs']['total']:.0f}",
            f"{r['lateness_p99_ms']:.2f}", _f(fl.get("lateness_p99_ms"), ".2f"),
            f"{r['overrun_pct']:.3f} / {r.get('overrun_pct_run', r['overrun_pct']):.3f}", _f(r["release"]["p99_ms"], ".2f"),
            _f(fl.get("release_p99_ms"), ".2f"), _f(None if sim is None else 100 * sim, ".2f"),
            f"{r['steal']:.1f}", f"{r['bench_self']:.1f}", f"{r['others']:.1f}",
            f"{r['load_before']:.2f} / {r['load_window']:.2f}"]


def table(rows: list[dict], markdown: bool = False) -> str:
    """The fixed-width (or Markdown) table of every size run."""
    cells = [list(COLUMNS)] + [row_cells(r) for r in rows]
    if markdown:
        lines = ["| " + " | ".join(c) + " |" for c in cells]
        return "\n".join([lines[0], "|" + "---|" * len(COLUMNS), *lines[1:]])
    w = [max(len(c[k]) for c in cells) for k in range(len(COLUMNS))]
    lines = ["  ".join(c[k].rjust(w[k]) for k in range(len(COLUMNS))) for c in cells]
    return "\n".join([lines[0], "-" * len(lines[0]), *lines[1:]])


def verdict_lines(rows: list[dict], best: int | None, after: dict | None, stop: dict | None,
                  cores: int) -> list[str]:
    """The conclusion: the largest size within the budgets, what the next missed, where
    and why the bench stopped."""
    out = ["(floor: bench/floor_cluster.py on the same scenario, the same processes and "
           "messages with no work: its CPU, wake lateness p99 and delivery error p99; "
           "probe: this bench's own CPU, its independent subscriber; others: CPU of the "
           "host outside the run and this bench in the window, % of one core; load: "
           "1-minute load average before the run / at the end of the window; "
           "msg/s: through netem, in + out + telemetry routed)"]
    if best is None:
        out.append("largest N within every budget: none"
                   + (f" (N = {after['N']}: {'; '.join(budget_misses(after))})" if after else ""))
    else:
        out.append(f"largest N within every budget: {best}"
                   + (f"; at N = {after['N']}: {'; '.join(budget_misses(after))}"
                      if after else " (the largest size run)"))
    if stop:
        out.append(f"stopped at N = {stop['N']}: {'; '.join(stop['reasons'])}")
    elif rows:
        out.append(f"not saturated up to N = {rows[-1]['N']} ({cores} cores): add larger --sizes")
    k = slope_per_follower(rows)
    if k is not None:
        out.append(f"CPU per added follower: {k:.2f} % of one core (least-squares slope of "
                   "the total over the sizes that kept up)")
    return out


def plot(rows: list[dict], path: str, cores: int, conditions: dict) -> None:
    """Cost against N: CPU (total, netem, monitor, agents) and the latency budgets."""
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["N"] for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 5.0))
    a.plot(n, [r["total"] for r in rows], "o-", label="total")
    a.plot(n, [r["cpu"].get("netem", float("nan")) for r in rows], "s-", label="netem (router)")
    a.plot(n, [r["cpu"].get("monitor", float("nan")) for r in rows], "^-", label="monitor")
    a.plot(n, [sum(v for k, v in r["cpu"].items() if k.startswith("agent")) for r in rows],
           "d-", label="all agents")
    fl = [r.get("floor") or {} for r in rows]
    if any(fl):
        a.plot(n, [f.get("total", float("nan")) for f in fl], "o--", color="tab:blue",
               alpha=0.5, label="total, floor run")
    a.axhline(100.0 * cores, color="k", ls=":", lw=1, label=f"{cores} cores")
    a.set(xlabel="followers N", ylabel="CPU, % of one core", xscale="log", title="CPU")
    b.plot(n, [r["lateness_p99_ms"] for r in rows], "o-", label="tick lateness p99 (worst agent)")
    b.plot(n, [r["release"]["p99_ms"] for r in rows], "s-", label="release error p99")
    if any(fl):
        b.plot(n, [f.get("lateness_p99_ms", float("nan")) for f in fl], "o--",
               color="tab:blue", alpha=0.5, label="lateness p99, floor run")
        b.plot(n, [f.get("release_p99_ms", float("nan")) for f in fl], "s--",
               color="tab:orange", alpha=0.5, label="delivery error p99, floor run")
    b.axhline(BUDGETS["lateness_p99_ms"], color="tab:red", ls="--", lw=1, label="budget 2 ms")
    b2 = b.twinx()
    b2.plot(n, [r["overrun_pct"] for r in rows], "x:", color="tab:gray", label="overruns %")
    b2.axhline(BUDGETS["overrun_pct"], color="tab:gray", ls="--", lw=1,
               label=f"overrun budget {BUDGETS['overrun_pct']:g} %")
    b2.set_ylabel("overruns, % of ticks")
    b2.set_ylim(bottom=0)
    b.set(xlabel="followers N", ylabel="ms (log)", xscale="log", yscale="log",
          title="latency")
    for ax in (a, b):
        ax.set_xticks(n, [str(x) for x in n])
        ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ax.grid(alpha=0.3)
    below = {"fontsize": 8, "loc": "upper center", "bbox_to_anchor": (0.5, -0.14), "ncol": 3}
    a.legend(**below)
    h1, l1 = b.get_legend_handles_labels()
    h2, l2 = b2.get_legend_handles_labels()
    b.legend(h1 + h2, l1 + l2, **below)
    steal = max(r["steal"] for r in rows)
    others = max(r["others"] for r in rows)
    extra = " ".join(conditions.get("extra") or ())
    fig.suptitle(f"bench/bench_scale.py --sizes {','.join(map(str, conditions['sizes']))} "
                 f"--seconds {conditions['seconds']:g} --publication "
                 f"{conditions.get('publication', 'aligned')}" + (f" -- {extra}" if extra else "")
                 + f"\n{conditions['types']} plant types, "
                 f"degree {conditions['degree']:g}, {conditions['duration']:g} s runs; "
                 f"steal up to {steal:.1f} %, other work up to {others:.0f} % of a core",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
