"""run_cluster.sh's verdict: does the live run match its offline prediction, and did the
host keep up?  The command of :mod:`agentd.control.verdictcmd` (its docstring has the
arguments and exit codes).

    python deploy/verdict.py COMPARISON.json SUMMARY.json TOLERANCE TIME_SCALE STATS_DIR [SCENARIO]
"""

from __future__ import annotations

import sys

from agentd.control.verdictcmd import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
