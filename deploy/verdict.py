"""run_cluster.sh's verdict: does the live run match its offline prediction?

    python deploy/verdict.py COMPARISON.json SUMMARY.json TOLERANCE KEPT_UP LATENESS_MS

Reads ``agentd compare --json`` of the simulation against the live summary, takes the
worst relative difference of the RMS tracking and observer errors over the phases both
runs covered (a phase that only one reached, as at a duration that ends on a phase
boundary, is listed, not judged), writes the verdict into the summary (``verdict``) and
prints one line.  Exit 0: the run matches (worst <= TOLERANCE and the host kept up);
3: it does not; 2: unreadable input.
"""

from __future__ import annotations

import json
import os
import sys


def main(argv: list[str]) -> int:
    try:
        cmp_path, summary_path, tol, kept_up, lateness = argv
        cmp = json.load(open(cmp_path))
        summary = json.load(open(summary_path))
        tol, kept_up, lateness = float(tol), kept_up == "1", float(lateness)
    except (ValueError, OSError) as exc:
        print(f"verdict: {exc}", file=sys.stderr)
        return 2
    worst, where, partial = 0.0, "", []
    for i, ag in cmp["agents"].items():
        for ph in ag["phases"]:
            for m in ("rms_tracking", "rms_observer"):
                d = ph[m]
                if d["a"] is None or d["b"] is None:
                    partial.append(f"{i}:{ph['start']:g}-{ph['stop']:g}")
                    continue
                r = d["rel"]
                if r is not None and r > worst:
                    worst, where = r, f"agent {i} {m} [{ph['start']:g}, {ph['stop']:g})"
    reasons = []
    if worst > tol:
        reasons.append(f"worst relative difference {100 * worst:.1f} % ({where}) > "
                       f"{100 * tol:g} %")
    if not kept_up:
        reasons.append(f"the host did not keep up (median tick lateness {lateness:g} ms wall)")
    summary["verdict"] = {"match": not reasons, "worst_relative": worst, "where": where,
                          "tolerance": tol, "host_kept_up": kept_up, "reasons": reasons,
                          "phases_not_compared": sorted(set(partial))}
    tmp = summary_path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(summary, f, indent=1)
    os.replace(tmp, summary_path)
    if reasons:
        print("live run does NOT match the prediction: " + "; ".join(reasons))
        return 3
    print(f"live run matches the prediction: worst relative difference {100 * worst:.2f} % "
          f"<= {100 * tol:g} %")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
