"""Compare two run summaries (e.g. a live run and its simulation), per agent and phase.

``agentd compare A.json B.json [--json] [--rtol R] [--atol A]`` reads two
mas-summary files (:mod:`agentd.summary`) and reports, for every follower and
every phase both have, each metric of A, of B, the difference ``B - A`` and
the relative difference ``|B - A| / max(|A|, |B|, atol)``.  A phase is compared
only when both runs reached it (each run's ``duration`` passes the phase's
start): a run that ends on a phase boundary, as a simulation of ``--duration
200`` does with one sample at ``t = 200``, leaves ``[200, 400)`` out on both
sides, listed under ``not_compared``; a phase only one run reached is listed
under ``only_a`` / ``only_b``.  A metric that one side has and the other has
not (it diverged: the summary stores non-finite values as null) gets no
relative difference but ``missing`` (``"a"`` or ``"b"``), which
:func:`missing_metrics` lists; no figure is ever infinite.  With ``--rtol``
the command exits 1 when any relative difference of an RMS tracking or
observer error exceeds it (a gate for scripts: 0 agree, 1 differ, 2 bad input).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from agentd.summary import validate_summary
from mascore.errors import ConfigError
from mascore.files import read_document
from mascore.jsonio import dumps

#: Metrics compared per phase; the gated ones are the RMS errors.
PHASE_METRICS = ("rms_tracking", "max_tracking", "rms_observer", "max_observer")
GATED = ("rms_tracking", "rms_observer")
FINAL_METRICS = ("final_tracking", "final_observer")


def load_summary(path: str | Path) -> dict:
    """Read and validate a summary file; :class:`ConfigError` (exit 2) names the problem."""
    p = Path(path)
    d = read_document(p, "json", "summary")
    try:
        return validate_summary(d)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None


def _diff(a: Any, b: Any, atol: float) -> dict:
    out = {"a": a, "b": b, "diff": None, "rel": None}
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        d = float(b) - float(a)
        out["diff"] = d
        scale = max(abs(float(a)), abs(float(b)), atol)
        out["rel"] = abs(d) / scale if scale > 0 else 0.0
    elif (a is None) != (b is None):
        out["missing"] = "a" if a is None else "b"  # that side diverged or is empty
    return out


def _reached(summary: dict, start: float) -> bool:
    """Did the run of ``summary`` get past ``start`` (scenario s)?  Without a duration: yes."""
    d = summary.get("duration")
    return not isinstance(d, (int, float)) or d > start + 1e-9


def compare(a: dict, b: dict, atol: float = 1e-6) -> dict:
    """Differences of two validated summaries (JSON-able dict).

    Phases are matched by their ``(start, stop)``; agents by id.  Agents or
    phases present in only one summary are listed under ``only_a`` / ``only_b``.
    """
    out: dict[str, Any] = {
        "a": {"scenario": a["scenario"], "source": a["source"], "duration": a.get("duration")},
        "b": {"scenario": b["scenario"], "source": b["source"], "duration": b.get("duration")},
        "same_scenario": a["scenario"] == b["scenario"] and a.get("scenario_hash") == b.get("scenario_hash"),
        "agents": {},
        "only_a": [],
        "only_b": [],
        "not_compared": [],
    }
    ids_a, ids_b = set(a["agents"]), set(b["agents"])
    out["only_a"] += [f"agent {i}" for i in sorted(ids_a - ids_b, key=_int_key)]
    out["only_b"] += [f"agent {i}" for i in sorted(ids_b - ids_a, key=_int_key)]
    for i in sorted(ids_a & ids_b, key=_int_key):
        aa, bb = a["agents"][i], b["agents"][i]
        pa = {(p["start"], p["stop"]): p for p in aa["phases"]}
        pb = {(p["start"], p["stop"]): p for p in bb["phases"]}
        phases = []
        for key in [k for k in pa if k in pb]:
            ra, rb = _reached(a, key[0]), _reached(b, key[0])
            if not (ra and rb):
                span = f"agent {i} phase {key[0]:g}-{key[1]:g}"
                if ra:
                    out["only_a"].append(f"{span} (B ended at {b.get('duration'):g} s)")
                elif rb:
                    out["only_b"].append(f"{span} (A ended at {a.get('duration'):g} s)")
                else:
                    out["not_compared"].append(span)
                continue
            row = {"start": key[0], "stop": key[1],
                   "samples": _diff(pa[key].get("samples"), pb[key].get("samples"), 1.0)}
            for m in PHASE_METRICS:
                row[m] = _diff(pa[key].get(m), pb[key].get(m), atol)
            phases.append(row)
        out["only_a"] += [f"agent {i} phase {k[0]:g}-{k[1]:g}" for k in pa if k not in pb]
        out["only_b"] += [f"agent {i} phase {k[0]:g}-{k[1]:g}" for k in pb if k not in pa]
        final = {m: _diff(aa.get(m), bb.get(m), atol) for m in FINAL_METRICS}
        delays = {}
        for src in sorted(set(aa.get("delays", {})) & set(bb.get("delays", {})), key=_int_key):
            delays[src] = {m: _diff(aa["delays"][src].get(m), bb["delays"][src].get(m), atol)
                           for m in ("mean", "max")}
        out["agents"][i] = {"finite": {"a": aa.get("finite"), "b": bb.get("finite")},
                            "phases": phases, "final": final, "delays": delays}
    return out


def _int_key(s: str):
    return (0, int(s), "") if str(s).isdigit() else (1, 0, str(s))


def worst_relative(cmp: dict, metrics: tuple[str, ...] = GATED) -> float:
    """Largest relative difference of ``metrics`` over every agent and phase."""
    worst = 0.0
    for ag in cmp["agents"].values():
        for ph in ag["phases"]:
            for m in metrics:
                r = ph[m]["rel"]
                if r is not None:
                    worst = max(worst, r)
    return worst


def missing_metrics(cmp: dict, metrics: tuple[str, ...] = GATED) -> list[str]:
    """``agent i metric [start, stop): missing in A|B`` for every compared phase where one
    side has no value of ``metrics`` (it diverged or is empty) and the other has one."""
    out = []
    for i, ag in cmp["agents"].items():
        for ph in ag["phases"]:
            for m in metrics:
                side = ph[m].get("missing")
                if side:
                    out.append(f"agent {i} {m} [{ph['start']:g}, {ph['stop']:g}): "
                               f"missing in {side.upper()}")
    return out


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def format_table(cmp: dict) -> str:
    """A human-readable table of :func:`compare`'s result."""
    lines = [f"A: {cmp['a']['scenario']} ({cmp['a']['source']}, {_fmt(cmp['a']['duration'])} s)   "
             f"B: {cmp['b']['scenario']} ({cmp['b']['source']}, {_fmt(cmp['b']['duration'])} s)"]
    if not cmp["same_scenario"]:
        lines.append("warning: the summaries are of different scenarios (name or hash differ)")
    head = f"{'agent':>5} {'phase':>11} {'metric':>13} {'A':>11} {'B':>11} {'B-A':>11} {'rel':>8}"
    lines.append(head)
    lines.append("-" * len(head))
    for i, ag in cmp["agents"].items():
        for ph in ag["phases"]:
            span = f"{ph['start']:g}-{ph['stop']:g}"
            for m in PHASE_METRICS:
                d = ph[m]
                lines.append(f"{i:>5} {span:>11} {m:>13} {_fmt(d['a']):>11} {_fmt(d['b']):>11} "
                             f"{_fmt(d['diff']):>11} {_fmt(d['rel']):>8}")
        for m, d in ag["final"].items():
            lines.append(f"{i:>5} {'final':>11} {m[6:]:>13} {_fmt(d['a']):>11} {_fmt(d['b']):>11} "
                         f"{_fmt(d['diff']):>11} {_fmt(d['rel']):>8}")
        for src, dd in ag["delays"].items():
            d = dd["mean"]
            lines.append(f"{i:>5} {'delay ' + src:>11} {'mean age':>13} {_fmt(d['a']):>11} "
                         f"{_fmt(d['b']):>11} {_fmt(d['diff']):>11} {_fmt(d['rel']):>8}")
    for side in ("only_a", "only_b"):
        if cmp[side]:
            lines.append(f"only in {side[-1].upper()}: " + ", ".join(cmp[side]))
    if cmp.get("not_compared"):
        lines.append("reached by neither run (not compared): " + ", ".join(cmp["not_compared"]))
    missing = missing_metrics(cmp)
    if missing:
        lines.append("no value on one side (diverged or empty): " + "; ".join(missing))
    lines.append(f"worst relative difference of RMS errors: {_fmt(worst_relative(cmp))}"
                 + (" (over the values both runs have)" if missing else ""))
    return "\n".join(lines)


def main(a_path: str | Path, b_path: str | Path, *, as_json: bool = False,
         rtol: float | None = None, atol: float = 1e-6, out=None) -> int:
    """Print the comparison; return the exit code (1 if ``rtol`` is exceeded)."""
    import sys

    out = out or sys.stdout
    if rtol is not None and not (math.isfinite(rtol) and rtol >= 0):
        raise ConfigError(f"--rtol: must be a non-negative number, got {rtol!r}")
    if not (math.isfinite(atol) and atol > 0):
        raise ConfigError(f"--atol: must be a positive number, got {atol!r}")
    a, b = load_summary(a_path), load_summary(b_path)
    cmp = compare(a, b, atol=atol)
    worst = worst_relative(cmp)
    cmp["worst_relative"] = worst
    cmp["missing"] = missing_metrics(cmp)
    if rtol is not None:
        cmp["rtol"] = rtol
        cmp["agree"] = worst <= rtol and not cmp["missing"]
    if as_json:
        out.write(dumps(cmp, indent=1) + "\n")
    else:
        out.write(format_table(cmp) + "\n")
        if rtol is not None:
            out.write(("agree" if cmp["agree"] else "DIFFER") + f" (rtol {rtol:g})\n")
    return 0 if rtol is None or cmp["agree"] else 1
