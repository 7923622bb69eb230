#!/usr/bin/env bash
# Put every process of a run in its own network namespace, all linked by veth pairs to
# one bridge (itself in a namespace of its own, so the host's network is not touched).
#
#   deploy/netns/up.sh PREFIX SCENARIO PLAN
#
# Creates the namespaces PREFIX-sw (the bridge), PREFIX-router, PREFIX-viewer,
# PREFIX-netem, PREFIX-monitor and PREFIX-agent<i> for the leader (0) and every follower
# of SCENARIO, each with lo and eth0 = 10.77.0.<n>/24 on the bridge, and writes PLAN:
# one line "role namespace address" per process, read by run_cluster.sh --netns-plan.
# Needs root and iproute2.  deploy/netns/down.sh PREFIX removes everything.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
# shellcheck source=deploy/lib.sh
. "$here/../lib.sh"

[ $# -eq 3 ] || mas_die "usage: deploy/netns/up.sh PREFIX SCENARIO PLAN"
prefix="$1" scenario="$2" plan="$3"
[[ "$prefix" =~ ^[a-z][a-z0-9]{1,7}$ ]] || mas_die "PREFIX: 2-8 lowercase letters/digits, starting with a letter (got '$prefix')"
[ "$(id -u)" = 0 ] || mas_die "network namespaces need root"
command -v ip >/dev/null 2>&1 || mas_die "ip not found (Debian: apt-get install iproute2)"
[ -f "$scenario" ] || mas_die "$scenario: no such scenario file"
ensure_venv
ids="$("$MAS_PY" -c 'import sys; from scenario import load_scenario; print(*load_scenario(sys.argv[1]).ids)' "$scenario")" \
  || mas_die "$scenario: cannot load the scenario"

subnet=10.77.0
sw="$prefix-sw"
if ip netns list | grep -q "^$sw\b"; then
  mas_die "namespaces with prefix $prefix exist already (deploy/netns/down.sh $prefix)"
fi
trap 'echo "up.sh: failed; removing what was created" >&2; "$here/down.sh" "$prefix"' ERR

ip netns add "$sw"
ip -n "$sw" link set lo up
ip -n "$sw" link add br0 type bridge
ip -n "$sw" link set br0 up

roles=(router viewer netem monitor agent0)
for i in $ids; do roles+=("agent$i"); done
: >"$plan"
echo "# role namespace address (deploy/netns/up.sh $prefix)" >>"$plan"
n=0
for role in "${roles[@]}"; do
  n=$((n + 1))
  ns="$prefix-$role"
  addr="$subnet.$n"
  host_if="${prefix}v$n"            # <= 15 characters: prefix <= 8
  ip netns add "$ns"
  ip link add "$host_if" type veth peer name eth0 netns "$ns"
  ip link set "$host_if" netns "$sw"
  ip -n "$sw" link set "$host_if" master br0 up
  ip -n "$ns" link set lo up
  ip -n "$ns" addr add "$addr/24" dev eth0
  ip -n "$ns" link set eth0 up
  echo "$role $ns $addr" >>"$plan"
done
trap - ERR
echo "up.sh: ${#roles[@]} namespaces on bridge $sw/br0 ($subnet.0/24), plan in $plan"
