"""One figure per experiment: margins, curves or a map, simulated and live on the same axes.

- With a ``[bisect]``: per follower, the bisected interval of each backend found beside this
  one (``<out>/../simulate``, ``<out>/../live``); for the input delay
  (``links[act/{i}/{i}].profile.offset``) also the certified ``tau_bar`` and the exact
  constant-delay margin of the design (``design margin``).
- One axis: per follower, the last phase's RMS tracking error against the axis; filled
  markers converged, open ones did not.
- Two axes: per follower, a map of the last phase's RMS (log colour); a cross where the run
  did not converge; live points as circles, filled where they converged.
- An axis over ``design generate``'s parameters (``generate.followers``): one panel, the
  worst follower's RMS per point, filled where every follower converged.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

__all__ = ["draw"]

_COLOURS = {"simulate": "#4e79a7", "live": "#e15759"}


def _read(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return [{k: _value(v) for k, v in r.items()} for r in csv.DictReader(f)]


def _value(v: str) -> Any:
    if v in ("true", "false"):
        return v == "true"
    try:
        return float(v)
    except ValueError:
        try:
            return json.loads(v)
        except ValueError:
            return v


def _numeric(vals) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals)


def draw(exp, out_dir: Path, gains=None) -> Path:
    """Draw the experiment's figure from the tables in ``out_dir`` (and its siblings)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    root = out_dir.parent
    src = {b: root / b for b in ("simulate", "live") if (root / b / "runs.csv").is_file()}
    if out_dir.resolve() not in {d.resolve() for d in src.values()}:
        rec = out_dir / "experiment.json"
        mine = json.loads(rec.read_text()).get("backend", "simulate") if rec.is_file() \
            else "simulate"
        src[mine] = out_dir
    backends = list(src)
    ids = list(exp.base.ids)
    ncol = min(4, len(ids))
    nrow = math.ceil(len(ids) / ncol)
    path = out_dir / f"{exp.name}.png"
    if exp.bisect is not None:
        fig, ax = plt.subplots(figsize=(7.5, 4.2))
        width = 0.35
        for k, b in enumerate(backends):
            rows = [r for r in _read(src[b] / "margins.csv") if r["point"] == 0]
            for r in rows:
                x = ids.index(int(r["follower"])) + (k - 0.5) * width
                lo, hi = r["lo"], r["hi"]
                if isinstance(lo, float) and math.isfinite(lo):
                    ax.bar(x, lo - exp.bisect.lo, width * 0.9, bottom=exp.bisect.lo,
                           color=_COLOURS[b], alpha=0.8,
                           label=f"{b}: converged up to" if r is rows[0] else None)
                    ax.text(x, lo, f"{lo:.2f}", ha="center", va="bottom", fontsize=7)
        if gains is not None and exp.bisect.path.startswith("links[act/{i}/{i}]") \
                and exp.bisect.path.endswith(".profile.offset"):
            for n, i in enumerate(ids):
                a = gains.agent(i)
                if a.margin is not None and math.isfinite(a.margin.tau):
                    ax.plot(n, a.margin.tau, "k_", ms=28, mew=2,
                            label="exact constant-delay margin" if n == 0 else None)
                if a.certified:
                    ax.plot(n, exp.base.design.tau_bar, "_", color="#59a14f", ms=28, mew=2,
                            label="certified tau_bar" if n == 0 else None)
        ax.set_xticks(range(len(ids)), [f"follower {i}" for i in ids])
        ax.set_ylabel(exp.bisect.path.replace("{i}", "i") + " (s)")
        ax.set_title(f"{exp.name}: the largest value that still converges (time scale "
                     f"{exp.time_scale:g})", fontsize=10)
        ax.legend(fontsize=8, loc="best")
        ax.grid(axis="y", alpha=0.3)
    elif any(a.path.startswith("generate.") for a in exp.axes):
        # the followers differ from point to point: one panel, the worst follower per point
        a0 = next(a for a in exp.axes if a.path.startswith("generate."))
        last = len(exp.base.runtime.phases) - 2
        metric = f"rms_{last}"
        fig, ax = plt.subplots(figsize=(7, 4))
        for b in backends:
            by_point: dict = {}
            for r in _read(src[b] / "runs.csv"):
                by_point.setdefault((r["point"], r["replicate"]), []).append(r)
            pts = sorted(by_point.items(), key=lambda kv: kv[1][0][a0.path])
            xs = [rows[0][a0.path] for _, rows in pts]
            ys = [max(r[metric] for r in rows) for _, rows in pts]
            ax.plot(xs, ys, "-", color=_COLOURS[b], lw=1, alpha=0.6, label=b)
            for x, y, (_, rows) in zip(xs, ys, pts):
                ok = all(r["converged"] for r in rows)
                ax.plot(x, y, "o", color=_COLOURS[b], mfc=_COLOURS[b] if ok else "none")
        ax.set_yscale("log")
        ax.set_xlabel(a0.path)
        ax.set_ylabel(f"worst follower's RMS |y_i - y_0|, phase {last}")
        ax.set_title(f"{exp.name}: filled where every follower converged", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    else:
        last = len(exp.base.runtime.phases) - 2
        metric = f"rms_{last}"
        fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol + 1, 2.8 * nrow + 0.6),
                                 squeeze=False, constrained_layout=True)
        a0 = exp.axes[0]
        logs = [math.log10(r[metric]) for b in backends for r in _read(src[b] / "runs.csv")
                if isinstance(r.get(metric), float) and r[metric] > 0]
        lo_c, hi_c = (min(logs), max(logs)) if logs else (-3.0, 1.0)
        for n, i in enumerate(ids):
            ax = axes[n // ncol][n % ncol]
            for b in backends:
                rows = [r for r in _read(src[b] / "runs.csv") if int(r["follower"]) == i]
                if not rows:
                    continue
                if len(exp.axes) == 1:
                    xs = [r[a0.path] for r in rows]
                    if not _numeric(xs):
                        xs = [list(a0.values).index(x) if x in a0.values else k
                              for k, x in enumerate(xs)]
                    ys = [r[metric] for r in rows]
                    ax.plot(xs, ys, "-", color=_COLOURS[b], lw=1, alpha=0.6)
                    for x, y, r in zip(xs, ys, rows):
                        ax.plot(x, y, "o", color=_COLOURS[b],
                                mfc=_COLOURS[b] if r["converged"] else "none")
                    ax.set_yscale("log")
                    ax.set_xlabel(a0.path, fontsize=7)
                    ax.set_ylabel(f"RMS |y_i - y_0|, phase {last}", fontsize=7)
                else:
                    a1 = exp.axes[1]
                    if b == "simulate":
                        vals = [r[metric] for r in rows]
                        c = [math.log10(v) if isinstance(v, float) and v > 0 else math.nan
                             for v in vals]
                        sc = ax.scatter([r[a0.path] for r in rows], [r[a1.path] for r in rows],
                                        c=c, cmap="viridis", vmin=lo_c, vmax=hi_c, marker="s",
                                        s=260, edgecolors="none")
                        for r in rows:
                            if not r["converged"]:
                                ax.plot(r[a0.path], r[a1.path], "wx", ms=7, mew=1.5)
                        if n % ncol == ncol - 1 or n == len(ids) - 1:
                            cb = fig.colorbar(sc, ax=ax, fraction=0.08)
                            cb.set_label(f"log10 RMS, phase {last}", fontsize=7)
                            cb.ax.tick_params(labelsize=6)
                    else:
                        for r in rows:
                            ax.plot(r[a0.path], r[a1.path], "o", ms=9, mec=_COLOURS[b],
                                    mew=1.5, mfc=_COLOURS[b] if r["converged"] else "none")
                    ax.set_xlabel(a0.path, fontsize=7)
                    ax.set_ylabel(a1.path, fontsize=7)
            ax.set_title(f"follower {i}", fontsize=9)
            ax.tick_params(which="both", labelsize=7)
            ax.grid(alpha=0.3)
        for n in range(len(ids), nrow * ncol):
            axes[n // ncol][n % ncol].axis("off")
        how = ("filled: converged, open: not" if len(exp.axes) == 1 else
               "squares: simulated, colour log10 RMS of the last phase, x: did not converge; "
               "circles: live, filled where it converged")
        fig.suptitle(f"{exp.name} ({', '.join(backends)}): {how}", fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
