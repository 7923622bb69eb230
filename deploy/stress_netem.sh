#!/usr/bin/env bash
# Stress-test the delay proxy on its own: the proxy as the Zenoh router on a free
# loopback port (`netem run --listen`; several shards: a standalone router), a
# synthetic publisher and a receiver that measures each message's release error
# (receiver time minus target), beside the floor measured in the same run (the bare
# transport through a standalone router, the publisher alternating between the two).
#
#   deploy/stress_netem.sh                      # 10 links, 5000 msg/s, 10 s, 1 shard
#   deploy/stress_netem.sh --budget-ratio 1.5   # exit 1 if proxy p99 > 1.5x the floor's
#   deploy/stress_netem.sh --ceiling --duration 3   # the highest rate one process sustains
#   deploy/stress_netem.sh --profile sin:6,4,2 --duration 30 --budget-p99-ms 2
#   deploy/stress_netem.sh --direct             # plain Zenoh pub/sub alone: the floor
#
# Any `netem stress` option may be given (see `netem stress --help`); they override
# the defaults below.  Exit status: 0 within budget, 1 budget broken (p99 above
# --budget-p99-ms, default 1 ms, any unexpected loss, i.e. beyond what --loss
# configured, or the ratio to the floor above --budget-ratio), 2 bad option.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
# shellcheck source=deploy/lib.sh
. deploy/lib.sh
ensure_venv
defaults=(--links 10 --rate 5000 --duration 10 --payload 100 --profile sin:0.05,0.02,3)
exec "$MAS_VENV/bin/netem" stress "${defaults[@]}" "$@"
