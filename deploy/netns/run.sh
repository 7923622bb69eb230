#!/usr/bin/env bash
# A run with every process in its own network namespace (root, iproute2): the router,
# the Rerun sink, netem, the monitor, the leader and each follower talk over veth links
# to one bridge, agents reaching the router at its namespace address, never loopback.
# Secure mode as run_cluster.sh's default: the run's CA and certificates in RUN_DIR/tls
# (the router's names its namespace address, which every client verifies on connect),
# TLS with mutual authentication across the bridge, the router's access control;
# --insecure for plain TCP.
#
#   sudo deploy/netns/run.sh [SCENARIO] [--hosts H] [run_cluster.sh options]
#
# --hosts H: the routed layout instead, H namespace hosts each with its own
# router (the routers meshed), netem shard and agents (agent i on host i % H); see
# deploy/netns/up.sh and docs/deploy.md.
#
# e.g. sudo deploy/netns/run.sh --time-scale 20 --viewer none --run-dir /tmp/nsrun
# The namespaces are removed on exit, on Ctrl-C and on failure.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
# shellcheck source=deploy/lib.sh
. "$here/../lib.sh"

scenario="$MAS_ROOT/deploy/scenarios/paper_a.toml"
if [ $# -gt 0 ] && [[ "$1" != -* ]]; then scenario="$1"; shift; fi
hosts=
if [ $# -gt 1 ] && [ "$1" = --hosts ]; then hosts="$2"; shift 2; fi
prefix="${MAS_NETNS_PREFIX:-mas$(($$ % 100000))}"
plan="$(mktemp "${TMPDIR:-/tmp}/mas-netns-plan.XXXXXX")"
cleanup() {
  "$here/down.sh" "$prefix"
  rm -f "$plan"
}
trap cleanup EXIT
trap 'exit 130' INT TERM HUP
"$here/up.sh" "$prefix" "$scenario" "$plan" ${hosts:+"$hosts"}
# run_cluster.sh stops its processes itself; its exit code is ours.
"$MAS_ROOT/deploy/run_cluster.sh" "$scenario" --netns-plan "$plan" "$@"
