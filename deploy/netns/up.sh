#!/usr/bin/env bash
# Put every process of a run in its own network namespace, all linked by veth pairs to
# one bridge (itself in a namespace of its own, so the host's network is not touched).
#
#   deploy/netns/up.sh PREFIX SCENARIO PLAN [HOSTS]
#
# Creates the namespaces PREFIX-sw (the bridge), PREFIX-router, PREFIX-viewer,
# PREFIX-netem, PREFIX-monitor and PREFIX-agent<i> for the leader (0) and every follower
# of SCENARIO, each with lo and eth0 = 10.77.0.<n>/24 on the bridge, and writes PLAN:
# one line "role namespace address" per process, read by run_cluster.sh --netns-plan.
# With HOSTS, the routed layout instead (docs/deploy.md): HOSTS namespaces
# PREFIX-h<k> (10.77.0.<k+1>), each a host with its own router (router, router1, ...)
# and netem shard (netem, netem1, ...), agent i on host i % HOSTS, the sink and the
# monitor on host 0.
# Needs root and iproute2.  deploy/netns/down.sh PREFIX removes everything.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
# shellcheck source=deploy/lib.sh
. "$here/../lib.sh"

[ $# -eq 3 ] || [ $# -eq 4 ] || mas_die "usage: deploy/netns/up.sh PREFIX SCENARIO PLAN [HOSTS]"
prefix="$1" scenario="$2" plan="$3" hosts="${4:-}"
[ -z "$hosts" ] || [[ "$hosts" =~ ^[1-9][0-9]?$ ]] || mas_die "HOSTS: a number of hosts 1-99 (got '$hosts')"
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
spaces=("${roles[@]}")
if [ -n "$hosts" ]; then
  spaces=()
  for ((k = 0; k < hosts; k++)); do spaces+=("h$k"); done
fi
: >"$plan"
echo "# role namespace address (deploy/netns/up.sh $prefix${4:+ $scenario $plan $hosts})" >>"$plan"
n=0
for space in "${spaces[@]}"; do
  n=$((n + 1))
  ns="$prefix-$space"
  addr="$subnet.$n"
  host_if="${prefix}v$n"            # <= 15 characters: prefix <= 8
  ip netns add "$ns"
  ip link add "$host_if" type veth peer name eth0 netns "$ns"
  ip link set "$host_if" netns "$sw"
  ip -n "$sw" link set "$host_if" master br0 up
  ip -n "$ns" link set lo up
  ip -n "$ns" addr add "$addr/24" dev eth0
  ip -n "$ns" link set eth0 up
  if [ -z "$hosts" ]; then
    echo "$space $ns $addr" >>"$plan"
    continue
  fi
  k=$((n - 1))
  if [ "$k" -eq 0 ]; then
    printf '%s %s %s\n' router "$ns" "$addr" netem "$ns" "$addr" viewer "$ns" "$addr" \
      monitor "$ns" "$addr" >>"$plan"
  else
    printf '%s %s %s\n' "router$k" "$ns" "$addr" "netem$k" "$ns" "$addr" >>"$plan"
  fi
  for i in 0 $ids; do
    if [ $((i % hosts)) -eq "$k" ]; then echo "agent$i $ns $addr" >>"$plan"; fi
  done
done
trap - ERR
echo "up.sh: ${#spaces[@]} namespaces on bridge $sw/br0 ($subnet.0/24), plan in $plan"
