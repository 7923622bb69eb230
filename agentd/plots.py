"""Static figures of runs (matplotlib, Agg backend): tracking errors in the paper's style.

The paper's Fig. 2 and Fig. 3 plot the output consensus tracking error
``x~_i(t) = y_i(t) - y_0(t)`` of an agent against time, one curve per output
component (``x~_11, x~_12`` for agent 1).  These functions draw the same from
:class:`agentd.simulate.SimResult` records (or any ``(t, error)`` series).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _decimate(t: np.ndarray, e: np.ndarray, max_points: int = 20000):
    """Keep every k-th sample plus the per-bucket extremes so peaks survive."""
    m = t.size
    if m <= max_points:
        return t, e
    k = int(math.ceil(m / (max_points / 2)))
    n = (m // k) * k
    tb = t[:n].reshape(-1, k)
    out_t, out_e = [], []
    eb = e[:n].reshape(-1, k, *e.shape[1:])
    lo_idx = np.argmin(eb, axis=1)
    hi_idx = np.argmax(eb, axis=1)
    for j in range(tb.shape[0]):
        idx = sorted(set(np.ravel(lo_idx[j]).tolist()) | set(np.ravel(hi_idx[j]).tolist()))
        for q in idx:
            out_t.append(tb[j, q])
            out_e.append(eb[j, q])
    return np.asarray(out_t), np.asarray(out_e)


def _symlog_or_linear(ax, e: np.ndarray) -> None:
    finite = e[np.isfinite(e)]
    if finite.size and np.max(np.abs(finite)) > 1e3:
        ax.set_yscale("symlog", linthresh=1.0)


def plot_tracking(result, path: str | Path, agents: Sequence[int] | None = None,
                  title: str | None = None, shade: Sequence[tuple[float, float]] = ()) -> Path:
    """Tracking error components of ``agents`` (default all followers), one panel each.

    Parameters
    ----------
    result : agentd.simulate.SimResult
    path : path
        PNG file to write.
    agents : sequence of int, optional
    title : str, optional
    shade : sequence of (start, stop)
        Intervals to shade (e.g. where disturbances act).
    """
    plt = _plt()
    ids = list(agents or result.scenario.ids)
    # one column up to 8 followers, then as many columns as keep the figure readable (16: 2
    # columns of 8, 32: 4 of 8), at most 8 rows
    ncols = max(1, math.ceil(len(ids) / 8))
    nrows = math.ceil(len(ids) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(8 * min(ncols, 2) if ncols < 3 else 4 * ncols,
                                                     2.0 * nrows + 1.0),
                             sharex=True, squeeze=False)
    for ax in axes.ravel()[len(ids):]:
        ax.set_visible(False)
    for ax, i in zip(axes.T.ravel(), ids):
        t = result.agents[i].t
        e = result.tracking[i]
        _draw_error(ax, t, e, i, shade, legend_size=7, output_labels=True)
        ax.set_ylabel(f"follower {i}\n(units of y)", fontsize=8)
    for ax in axes[-1, :]:
        ax.set_xlabel("t (scenario s)")
    if shade:
        fig.text(0.01, 0.005, "shaded: the disturbance acts (scenario's disturbance window)",
                 fontsize=7, color="0.4")
    return _save(plt, fig, path, title or r"tracking error $y_i - y_0$ per output component "
                 r"(the paper's $\tilde x_{ik}$)")


def _draw_error(ax, t, e, agent, shade, legend_size, output_labels: bool = False) -> None:
    """One panel of tracking-error components, in the style of the paper's figures
    (``output_labels``: the legend says ``y_i[k] - y_0[k]``, else the paper's symbol)."""
    td, ed = _decimate(t, e)
    for k in range(e.shape[1]):
        lab = (rf"$y_{{{agent}}}[{k}] - y_0[{k}]$" if output_labels
               else rf"$\tilde x_{{{agent}{k + 1}}}$")
        ax.plot(td, ed[:, k], lw=0.8, label=lab)
    for a, b in shade:
        ax.axvspan(a, b, color="0.9", zorder=0)
    ax.axhline(0.0, color="0.5", lw=0.5)
    _symlog_or_linear(ax, e)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=legend_size, ncol=e.shape[1])


def _save(plt, fig, path, title) -> Path:
    if title:
        fig.suptitle(title, fontsize=10)
        # leave the title its own band, whatever the number of rows (it overlapped the
        # first panel at 16 followers)
        top = 1.0 - 0.45 / fig.get_size_inches()[1]
        fig.tight_layout(rect=(0, 0.02, 1, top))
    else:
        fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_panels(panels: Sequence[Mapping], path: str | Path, ncols: int = 3,
                title: str | None = None, sharey: bool = False) -> Path:
    """A grid of tracking-error panels, as the paper's Fig. 2 (a)-(f) and Fig. 3 (a)-(f).

    Each panel is a mapping with ``t`` (m,), ``e`` (m, q), ``title`` and
    optionally ``note`` (a line of text in the corner), ``shade`` (intervals)
    and ``agent`` (for the legend).
    """
    plt = _plt()
    n = len(panels)
    nrows = int(math.ceil(n / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 2.8 * nrows), squeeze=False,
                             sharey=sharey)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    for ax, p in zip(axes.ravel(), panels):
        t, e = np.asarray(p["t"]), np.asarray(p["e"])
        _draw_error(ax, t, e, p.get("agent", 1), p.get("shade", ()), legend_size=7)
        head = p.get("title", "")
        if p.get("note"):
            head += "\n" + p["note"]
        ax.set_title(head, fontsize=8)
        ax.set_xlabel("t (s)", fontsize=8)
        ax.tick_params(which="both", labelsize=7)
    return _save(plt, fig, path, title)


def plot_xy(series: Sequence[Mapping], path: str | Path, xlabel: str, ylabel: str,
            title: str | None = None, logx: bool = False, logy: bool = False) -> Path:
    """Line plot of several ``{x, y, label, marker}`` series (benchmarks, sweeps)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for s in series:
        ax.plot(s["x"], s["y"], marker=s.get("marker", "o"), lw=1.0, label=s.get("label"))
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    if any(s.get("label") for s in series):
        ax.legend(fontsize=8)
    return _save(plt, fig, path, None)


def _bins_series(agent: Mapping) -> tuple[np.ndarray, np.ndarray]:
    b = agent.get("tracking_bins") or {}
    rms = b.get("rms") or []
    if not rms:
        return np.zeros(0), np.zeros(0)
    t = float(b["start"]) + float(b["width"]) * (np.arange(len(rms)) + 0.5)
    v = np.array([np.nan if x is None else float(x) for x in rms])
    return t, v


def plot_run(live: Mapping, predicted: Mapping | None, path: str | Path,
             title: str = "") -> Path:
    """A run's figure: per follower, the live tracking error beside its prediction.

    ``live`` and ``predicted`` are mas-summaries (the monitor's and ``agentd simulate``'s);
    each curve is the RMS of ``||y_i - y_0||`` per 0.5 s bin of scenario time
    (``tracking_bins``). Every fault of the live summary is shaded over its window and
    named; the phases are marked.
    """
    plt = _plt()
    ids = sorted(live["agents"], key=int)
    ncol = 1 if len(ids) <= 4 else 2 if len(ids) <= 16 else 4
    nrow = math.ceil(len(ids) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(7.5 * ncol if ncol < 4 else 18,
                                                  1.9 * nrow + 1.0),
                             squeeze=False, sharex=True, constrained_layout=True)
    faults = live.get("faults") or []
    for n, i in enumerate(ids):
        ax = axes[n // ncol][n % ncol]
        if predicted is not None and i in predicted.get("agents", {}):
            t, v = _bins_series(predicted["agents"][i])
            ax.plot(t, v, color="#4e79a7", lw=1.0, label="predicted (agentd simulate)")
        t, v = _bins_series(live["agents"][i])
        ax.plot(t, v, color="#e15759", lw=1.0, alpha=0.85, label="live")
        _shade_faults(ax, faults, named=n == 0)
        for p in live.get("phases", [])[1:]:
            ax.axvline(p[0], color="0.6", lw=0.6, ls=":")
        if np.any(np.isfinite(v) & (v > 0)):
            ax.set_yscale("log")
        ax.set_ylabel(f"follower {i}", fontsize=8)
        ax.tick_params(which="both", labelsize=7)
        ax.grid(alpha=0.3)
        if n == 0:
            ax.legend(fontsize=7, loc="upper right")
    return _finish(plt, fig, axes, len(ids), path,
                   title or "tracking error ||y_i - y_0||, RMS per 0.5 s: live and predicted"
                   + ("; faults shaded" if faults else ""))


def _shade_faults(ax, faults, named: bool) -> None:
    """Each fault's window shaded (a fault without a stop over 1 s), named when ``named``."""
    for f in faults:
        stop = f.get("stop")
        stop = f["start"] + 1.0 if stop is None or not math.isfinite(stop) else stop
        ax.axvspan(f["start"], stop, color="#f28e2b", alpha=0.18, lw=0)
        if named:
            ax.text(f["start"], 1.0, f" {f.get('label', f.get('kind', ''))}", fontsize=6,
                    va="top", rotation=90, transform=ax.get_xaxis_transform())


def _finish(plt, fig, axes, used: int, path: str | Path, title: str) -> Path:
    """The unused panels off, the time axis labelled, the title; saved to ``path``."""
    ncol = len(axes[0])
    for n in range(used, len(axes) * ncol):
        axes[n // ncol][n % ncol].axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("scenario time (s)", fontsize=8)
    fig.suptitle(title, fontsize=9)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _delay_series(d: Mapping) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    b = d.get("bins") or {}
    if not b.get("mean") or b.get("start") is None:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    w = float(b["width"])
    t = float(b["start"]) + w * (np.arange(len(b["mean"])) + 0.5)
    f = [np.nan if v is None else float(v) for v in b["mean"]]
    m = [np.nan if v is None else float(v) for v in b["max"]]
    return t, np.asarray(f), np.asarray(m)


def plot_delays(live: Mapping, scenario, path: str | Path, title: str = "") -> Path:
    """A run's delays: per in-link of every follower, the age the receiver measured (mean and
    max per 0.5 s bin of scenario time, the summary's ``delays.<src>.bins``) against the
    delay the link's profile prescribes, ``tau(t)``; faults shaded and named.

    The measured age is the age of the freshest sample held, so it runs from ``tau`` up
    to ``tau`` plus a publication interval between two arrivals.
    """
    plt = _plt()
    profiles = {(lk.kind, lk.src, lk.dst): lk.profile for lk in scenario.links}
    panels = []
    for i in sorted(live["agents"], key=int):
        for src in live["agents"][i].get("delays", {}):
            key = ("act", int(i), int(i)) if src == "act" else ("obs", int(src), int(i))
            panels.append((i, src, key))
    ncol = 1 if len(panels) <= 6 else 2 if len(panels) <= 24 else 4
    nrow = max(1, math.ceil(len(panels) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(7.5 * ncol if ncol < 4 else 18,
                                                  1.6 * nrow + 1.0),
                             squeeze=False, sharex=True, constrained_layout=True)
    faults = live.get("faults") or []
    for n, (i, src, key) in enumerate(panels):
        ax = axes[n // ncol][n % ncol]
        t, mean, mx = _delay_series(live["agents"][i]["delays"][src])
        prof = profiles.get(key)
        if prof is not None and t.size:
            tt = np.linspace(0.0, float(np.nanmax(t)) + 0.25, 800)
            ax.plot(tt, [prof.tau(x) for x in tt], color="0.25", lw=1.0,
                    label="profile tau(t)")
        ax.plot(t, mean, color="#e15759", lw=0.9, label="measured age, mean per 0.5 s")
        ax.fill_between(t, mean, mx, color="#e15759", alpha=0.2, lw=0, label="... up to its max")
        _shade_faults(ax, faults, named=n == 0)
        name = f"act {i}->{i}" if src == "act" else f"obs {src}->{i}"
        ax.set_ylabel(f"{name}\n(s)", fontsize=7)
        ax.tick_params(which="both", labelsize=7)
        ax.grid(alpha=0.3)
        if n == 0:
            ax.legend(fontsize=6, loc="upper right", ncol=3)
    return _finish(plt, fig, axes, len(panels), path,
                   title or "delay per in-link: measured by the receiver and as the profile says"
                   + ("; faults shaded" if faults else ""))

