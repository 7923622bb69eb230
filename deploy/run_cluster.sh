#!/usr/bin/env bash
# One command to a live run: router, netem, leader, followers, monitor and the Rerun sink.
#
#   deploy/run_cluster.sh [SCENARIO] [--time-scale S] [--duration T]
#                         [--viewer native|web|none] [--run-dir DIR] [options]
#
# Default: deploy/scenarios/paper_a.toml, time scale 1, the scenario's duration (400 s),
# viewer native where there is a display and none (record only) where there is not.
# Secure by default (docs/security.md): a per-run CA and one certificate per process,
# TLS with mutual authentication and the router's access control; --insecure: plain TCP.
# Every run writes into its run directory (default runs/<time>): logs/<process>.log,
# recording.rrd, summary.json, simulation/ (the offline prediction), comparison.txt,
# events.jsonl, faults.json and plan.json (the declared run plan; --plan prints it).
#
# This script makes sure the project's virtual environment is installed (deploy/lib.sh)
# and hands over to `agentd launch` (agentd/control/): the plan, the supervisor, the
# watchdog, the summary, the prediction and the verdict.  Run with --help for every
# option and the exit codes (0 match, 1 failure, 2 bad input, 3 / 4 no match, 130 Ctrl-C).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
# shellcheck source=deploy/lib.sh
. "$here/lib.sh"

ensure_venv
export MAS_LAUNCH_PROG="${0##*/}"
exec "$MAS_VENV/bin/agentd" launch "$@"
