#!/usr/bin/env bash
# Remove the namespaces deploy/netns/up.sh PREFIX created (their veths go with them).
#   deploy/netns/down.sh PREFIX
set -uo pipefail
[ $# -eq 1 ] && [ -n "$1" ] || { echo "usage: deploy/netns/down.sh PREFIX" >&2; exit 2; }
prefix="$1"
for ns in $(ip netns list 2>/dev/null | awk '{print $1}' | grep -E "^$prefix-(sw|router|viewer|netem|monitor|agent[0-9]+|h[0-9]+)$"); do
  # any process still inside the namespace goes first
  for pid in $(ip netns pids "$ns" 2>/dev/null); do kill -TERM "$pid" 2>/dev/null; done
  sleep 0.2
  for pid in $(ip netns pids "$ns" 2>/dev/null); do kill -KILL "$pid" 2>/dev/null; done
  ip netns del "$ns" 2>/dev/null || echo "down.sh: could not delete $ns" >&2
done
exit 0
