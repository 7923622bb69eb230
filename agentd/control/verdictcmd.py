"""The verdict as a command on a run's files: ``deploy/verdict.py`` and ``agentd launch``.

    python deploy/verdict.py COMPARISON.json SUMMARY.json TOLERANCE TIME_SCALE STATS_DIR [SCENARIO]

Reads ``agentd compare --json`` of the simulation (A) against the live summary (B),
the agents' stats (``STATS_DIR/agent<i>.json``: tick lateness, deliveries that missed
their tick) and netem's counters in the summary (samples that reached netem late),
judges them (:mod:`agentd.verdict`, pure), writes the verdict into the summary
(``verdict``) and prints one line.  Exit 0: the run matches; 3: it does not, although
the host kept up; 4: it does not and the host did not keep up (the line names the
figures and the time scale that would hold); 2: unreadable input.  With SCENARIO, the
misses are measured against each link's nominal mean delay (its profile), else against
the mean age the receivers measured.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from agentd.verdict import host_report, judge, nominal_delays

__all__ = ["main"]


def main(argv: list[str], out=sys.stdout) -> int:
    """The command (see the module docstring); returns its exit code."""
    try:
        if len(argv) not in (5, 6):
            raise ValueError(f"expected 5 or 6 arguments, got {len(argv)} (see the docstring)")
        cmp_path, summary_path, tol, scale, stats_dir = argv[:5]
        nominal = None
        if len(argv) == 6:
            from scenario import load_scenario
            from mascore.errors import ConfigError

            try:
                scn = load_scenario(argv[5])
            except ConfigError as exc:
                raise ValueError(f"{argv[5]}: {exc}") from None
        cmp = json.loads(Path(cmp_path).read_text())
        summary = json.loads(Path(summary_path).read_text())
        tol, scale = float(tol), float(scale)
        stats = {}
        for f in sorted(Path(stats_dir).glob("agent*.json")):
            try:
                stats[int(f.stem[5:])] = json.loads(f.read_text())
            except (ValueError, OSError):
                continue        # an agent killed before it wrote its stats: nothing counted
    except (ValueError, OSError) as exc:
        print(f"verdict: {exc}", file=sys.stderr)
        return 2
    try:
        if len(argv) == 6:
            d = summary.get("duration")
            nominal = nominal_delays(scn.links, float(d) if isinstance(d, (int, float)) and d > 0
                                     else scn.runtime.duration)
        host = host_report(summary, stats, scale, nominal=nominal)
        v = judge(cmp, tol, host)
    except (KeyError, TypeError, AttributeError, ValueError) as exc:
        print(f"verdict: {cmp_path}, {summary_path}: not a comparison and a summary "
              f"({type(exc).__name__}: {exc})", file=sys.stderr)
        return 2
    summary["verdict"] = v.record
    tmp = summary_path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(summary, f, indent=1)
    os.replace(tmp, summary_path)
    print(v.line, file=out)
    return v.code
