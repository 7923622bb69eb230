#!/usr/bin/env bash
# One command to a live run: router, netem, leader, followers, monitor and the Rerun sink.
#
#   deploy/run_cluster.sh [SCENARIO] [--time-scale S] [--duration T]
#                         [--viewer native|web|none] [--run-dir DIR] [options]
#
# Default: deploy/scenarios/paper_a.toml, time scale 1, the scenario's duration (400 s),
# viewer native where there is a display and none (record only) where there is not.
# Secure by default (docs/security.md): a per-run CA and one certificate per process in
# RUN_DIR/tls (mode 0600), TLS with mutual authentication to the router, and the router's
# access control (deny by default; each identity only its own keys); --insecure: plain TCP.
# Every run writes into its run directory (default runs/<time>): logs/<process>.log,
# recording.rrd (the whole Rerun recording, every mode), summary.json (the monitor's),
# simulation/ (the offline prediction of the same scenario) and comparison.txt.
# Run with --help for every option.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
# shellcheck source=deploy/lib.sh
. "$here/lib.sh"

usage() {
  cat <<'EOF'
usage: deploy/run_cluster.sh [SCENARIO] [options]

  SCENARIO              scenario file (default deploy/scenarios/paper_a.toml)
  --time-scale S        scenario seconds per wall second, >= 1 (default 1); auto: the
                        largest the host holds, measured first by a 2 s probe of a router
                        configured as the run's (agentd probe; at most 20)
  --duration T          scenario seconds to run (default: the scenario's runtime.duration)
  --viewer MODE         native | web | none (default native with a display, else none);
                        every mode records RUN_DIR/recording.rrd
  --run-dir DIR         where logs, recording and summaries go (default runs/<time>);
                        a directory that holds a run already is refused
  --overwrite           replace the run in --run-dir
  --gains FILE          gains file: used as it is, refused (exit 2) when missing, corrupt
                        or computed for another scenario; default runs/gains/<scenario>.json,
                        a cache computed with `design gains` when missing or stale
  --listen ADDR         address the router, the Rerun gRPC server and the web viewer bind
                        (default 127.0.0.1: nothing listens beyond loopback)
  --router-port P       Zenoh router port (default 7447)
  --grpc-port P         Rerun gRPC port (default 9876)
  --web-port P          Rerun web viewer port (default 9090)
  --connect EP          use this Zenoh router (e.g. tcp/10.0.0.5:7447) instead of starting one
  --roles LIST          start only these processes (several machines, docs/deploy.md):
                        comma-separated from router, viewer, netem, monitor, agents, or
                        agent ids (0 = leader); default all
  --run-id ID           the run's id (default: generated; give the same on every machine)
  --epoch-ns NS         the run's epoch, wall-clock ns (default: now + --start-delay)
  --rerun-url URL       log to this Rerun gRPC server instead of starting one
  --start-delay S       fix the epoch S wall seconds after launch (default: a start barrier,
                        the epoch set once every process is ready)
  --no-compare          skip the offline simulation and the comparison at the end
  --tolerance R         the verdict: the live run matches the prediction when the worst
                        relative difference of its RMS errors is <= R (default 0.05);
                        otherwise the last line says why and the script exits 4 when the
                        host did not keep up (deliveries that missed their tick; the line
                        names the time scale that would hold) or 3 when it did
                        (start-up and process failures exit 1, bad options 2)
  --keep-viewer         after the run, keep the viewer serving until Ctrl-C
                        (default when the viewer is native or web and stdin is a terminal)
  --netns-plan FILE     start every process in its network namespace (deploy/netns/up.sh)
  --rt-priority P       run netem and the agents under SCHED_FIFO at priority P (1..99;
                        needs root or CAP_SYS_NICE; default 0: normal priority)
  --tls-dir DIR         the run's certificates, made beforehand by `agentd certs` (several
                        machines: the same files on each, docs/security.md); default: a new
                        CA and certificates in RUN_DIR/tls
  --insecure            no TLS, no authentication, no access control (plain TCP: anyone who
                        reaches the router can publish as any agent); default: secure mode
  --restart POLICY      restart policy of every process: never | on-failure | always
                        (default: the scenario's [runtime.supervision], whose default is
                        on-failure for the agents, netem and the router, never for the
                        monitor; docs/faults.md)
  --restart-limit N     restarts per process before the run gives up (default: the
                        scenario's, 5)
  -h, --help            this help
EOF
}

scenario="$MAS_ROOT/deploy/scenarios/paper_a.toml"
time_scale=1
duration=""
viewer=""
run_dir=""
gains=""
listen=127.0.0.1
router_port=7447
grpc_port=9876
web_port=9090
connect=""
start_delay=auto
roles="all"
opt_run_id=""
opt_epoch_ns=""
opt_rerun_url=""
compare=1
tolerance=0.05
keep_viewer=""
netns_plan=""
rt_priority=0
secure=1
opt_tls_dir=""
opt_restart=""
opt_restart_limit=""
overwrite=0
user_gains=0

need_arg() { [ $# -ge 2 ] && [ -n "$2" ] || mas_die "$1: missing value"; }
while [ $# -gt 0 ]; do
  case "$1" in
    -h | --help) usage; exit 0 ;;
    --time-scale) need_arg "$@"; time_scale="$2"; shift 2 ;;
    --duration) need_arg "$@"; duration="$2"; shift 2 ;;
    --viewer) need_arg "$@"; viewer="$2"; shift 2 ;;
    --run-dir) need_arg "$@"; run_dir="$2"; shift 2 ;;
    --gains) need_arg "$@"; gains="$2"; user_gains=1; shift 2 ;;
    --overwrite) overwrite=1; shift ;;
    --listen) need_arg "$@"; listen="$2"; shift 2 ;;
    --router-port) need_arg "$@"; router_port="$2"; shift 2 ;;
    --grpc-port) need_arg "$@"; grpc_port="$2"; shift 2 ;;
    --web-port) need_arg "$@"; web_port="$2"; shift 2 ;;
    --connect) need_arg "$@"; connect="$2"; shift 2 ;;
    --roles) need_arg "$@"; roles="$2"; shift 2 ;;
    --run-id) need_arg "$@"; opt_run_id="$2"; shift 2 ;;
    --epoch-ns) need_arg "$@"; opt_epoch_ns="$2"; shift 2 ;;
    --rerun-url) need_arg "$@"; opt_rerun_url="$2"; shift 2 ;;
    --start-delay) need_arg "$@"; start_delay="$2"; shift 2 ;;
    --no-compare) compare=0; shift ;;
    --tolerance) need_arg "$@"; tolerance="$2"; shift 2 ;;
    --keep-viewer) keep_viewer=1; shift ;;
    --netns-plan) need_arg "$@"; netns_plan="$2"; shift 2 ;;
    --rt-priority) need_arg "$@"; rt_priority="$2"; shift 2 ;;
    --tls-dir) need_arg "$@"; opt_tls_dir="$2"; shift 2 ;;
    --insecure) secure=0; shift ;;
    --restart) need_arg "$@"; opt_restart="$2"; shift 2 ;;
    --restart-limit) need_arg "$@"; opt_restart_limit="$2"; shift 2 ;;
    --*) mas_die "$1: unknown option (see --help)" ;;
    *)
      [ "$scenario" = "$MAS_ROOT/deploy/scenarios/paper_a.toml" ] || mas_die "$1: only one SCENARIO"
      scenario="$1"; shift ;;
  esac
done

is_number() { awk -v x="$1" 'BEGIN { exit !(x == x + 0 && x ~ /^[0-9.eE+-]+$/) }'; }
is_port() { [[ "$1" =~ ^[0-9]+$ ]] && [ "$1" -ge 1 ] && [ "$1" -le 65535 ]; }
is_number "$tolerance" && awk -v r="$tolerance" 'BEGIN { exit !(r >= 0) }' \
  || mas_die "--tolerance: expected a number >= 0, got '$tolerance'"
[ "$time_scale" = auto ] || { is_number "$time_scale" && awk -v s="$time_scale" 'BEGIN { exit !(s >= 1) }'; } \
  || mas_die "--time-scale: expected a number >= 1 or auto, got '$time_scale'"
[ -z "$duration" ] || { is_number "$duration" && awk -v d="$duration" 'BEGIN { exit !(d > 0) }'; } \
  || mas_die "--duration: expected a positive number of scenario seconds, got '$duration'"
[ "$start_delay" = auto ] || { is_number "$start_delay" && awk -v d="$start_delay" 'BEGIN { exit !(d >= 0.5) }'; } \
  || mas_die "--start-delay: expected a number >= 0.5, got '$start_delay'"
[[ "$rt_priority" =~ ^[0-9]+$ ]] && [ "$rt_priority" -le 99 ] \
  || mas_die "--rt-priority: expected 0 (off) .. 99, got '$rt_priority'"
rt_args=()
[ "$rt_priority" = 0 ] || rt_args=(--rt-priority "$rt_priority")
for p in router_port grpc_port web_port; do
  is_port "${!p}" || mas_die "--${p//_/-}: expected a port 1..65535, got '${!p}'"
done
[[ "$listen" =~ ^[0-9.]+$|^[0-9a-fA-F:]+$ ]] || mas_die "--listen: expected an IP address, got '$listen'"
[ -f "$scenario" ] || mas_die "$scenario: no such scenario file"
scenario="$(cd "$(dirname "$scenario")" && pwd)/$(basename "$scenario")"
if [ -z "$viewer" ]; then
  if [ -n "${DISPLAY:-}${WAYLAND_DISPLAY:-}" ] || [ "$(uname)" = Darwin ]; then viewer=native; else viewer=none; fi
fi
case "$viewer" in native | web | none) ;; *) mas_die "--viewer: expected native, web or none, got '$viewer'" ;; esac
[ -z "$netns_plan" ] || [ -f "$netns_plan" ] || mas_die "--netns-plan: $netns_plan: no such file"
[ -z "$opt_run_id" ] || [[ "$opt_run_id" =~ ^[A-Za-z0-9_-]+$ ]] \
  || mas_die "--run-id: letters, digits, _ and - only (a Zenoh key chunk), got '$opt_run_id'"
[ "$secure" = 1 ] || [ -z "$opt_tls_dir" ] || mas_die "--tls-dir: not with --insecure"
if [ -n "$opt_tls_dir" ]; then
  [ -d "$opt_tls_dir" ] || mas_die "--tls-dir: $opt_tls_dir: no such directory (make it with agentd certs)"
  opt_tls_dir="$(cd "$opt_tls_dir" && pwd)"
  [ -f "$opt_tls_dir/run_id" ] || mas_die "--tls-dir: $opt_tls_dir/run_id: no such file (make the directory with agentd certs)"
  tls_run_id="$(head -n 1 "$opt_tls_dir/run_id")"
  [ -z "$opt_run_id" ] || [ "$opt_run_id" = "$tls_run_id" ] \
    || mas_die "--run-id: $opt_run_id, but the certificates of --tls-dir are for run $tls_run_id"
  opt_run_id="$tls_run_id"
fi
[ -z "$opt_epoch_ns" ] || [[ "$opt_epoch_ns" =~ ^[0-9]{16,20}$ ]] \
  || mas_die "--epoch-ns: expected wall-clock nanoseconds (date +%s%N), got '$opt_epoch_ns'"
[ -z "$opt_rerun_url" ] || [[ "$opt_rerun_url" =~ ^rerun\+https?://.+/proxy$ ]] \
  || mas_die "--rerun-url: expected rerun+http://HOST:PORT/proxy, got '$opt_rerun_url'"
if [ "$user_gains" = 1 ]; then
  [ -f "$gains" ] || mas_die "--gains: $gains: no such file (compute it with: design gains SCENARIO -o $gains)"
  gains="$(cd "$(dirname "$gains")" && pwd)/$(basename "$gains")"
fi
case "$opt_restart" in '' | never | on-failure | always) ;;
  *) mas_die "--restart: expected never, on-failure or always, got '$opt_restart'" ;; esac
[ -z "$opt_restart_limit" ] || [[ "$opt_restart_limit" =~ ^[0-9]+$ ]] \
  || mas_die "--restart-limit: expected a number of restarts >= 0, got '$opt_restart_limit'"

ensure_venv
bin="$MAS_VENV/bin"

# -- the scenario: name, followers, duration (a bad file stops here, one line, exit 2)
info="$("$MAS_PY" - "$scenario" <<'EOF'
import sys
from mascore.errors import ConfigError
try:
    from design.scenario import load_scenario
    s = load_scenario(sys.argv[1])
except ConfigError as e:
    print(f"{sys.argv[1]}: {e}", file=sys.stderr)
    sys.exit(2)
print(s.name, s.runtime.duration, " ".join(str(i) for i in s.ids))
sv = s.runtime.supervision
print(sv.agents, sv.netem, sv.router, sv.monitor, sv.limit, round(sv.backoff * 1000),
      round(sv.backoff_max * 1000))
for f in s.faults:
    if f.kind == "kill":
        print(f.index, f.target, repr(f.start), repr(f.down))
EOF
)" || exit 2
{
  read -r scen_name scen_duration follower_ids
  read -r pol_agents pol_netem pol_router pol_monitor sv_limit sv_backoff_ms sv_backoff_max_ms
  kill_faults="$(cat)"
} <<<"$info"
if [ -n "$opt_restart" ]; then
  pol_agents="$opt_restart" pol_netem="$opt_restart" pol_router="$opt_restart" pol_monitor="$opt_restart"
fi
sv_limit="${opt_restart_limit:-$sv_limit}"
duration="${duration:-$scen_duration}"
stem="$(basename "$scenario" .toml)"

# -- which processes this invocation starts
declare -A WANT=()
IFS=, read -r -a role_list <<<"$roles"
for r in "${role_list[@]}"; do
  case "$r" in
    all) for x in router viewer netem monitor agent0; do WANT[$x]=1; done
         for i in $follower_ids; do WANT[agent$i]=1; done ;;
    router | viewer | netem | monitor) WANT[$r]=1 ;;
    agents) WANT[agent0]=1; for i in $follower_ids; do WANT[agent$i]=1; done ;;
    *)
      [[ "$r" =~ ^[0-9]+$ ]] && { [ "$r" = 0 ] || [[ " $follower_ids " == *" $r "* ]]; } \
        || mas_die "--roles: '$r' is not router, viewer, netem, monitor, agents or an agent id of $scen_name (0 $follower_ids)"
      WANT[agent$r]=1 ;;
  esac
done
[ -z "$connect" ] || unset 'WANT[router]'
[ -z "$opt_rerun_url" ] || unset 'WANT[viewer]'
wants() { [ -n "${WANT[$1]:-}" ]; }
[ "$time_scale" != auto ] || { wants router && [ -z "$netns_plan" ]; } \
  || mas_die "--time-scale auto: needs this machine to start the run's router (not with --connect, --roles without router or --netns-plan); give a number"
wants_followers() { local i; for i in $follower_ids; do wants "agent$i" && return 0; done; return 1; }

# -- run directory, ids
stamp="$(date -u +%Y%m%dT%H%M%SZ)"
if [ -z "$run_dir" ]; then
  run_dir="$MAS_ROOT/runs/$stamp"
  [ ! -e "$run_dir" ] || run_dir="$run_dir-$$"
fi
# a finished (or running) run is never written over without --overwrite
held=()
for f in summary.json recording.rrd events.jsonl pids run.env comparison.txt simulation stats; do
  [ ! -e "$run_dir/$f" ] || held+=("$f")
done
if [ ${#held[@]} -gt 0 ]; then
  [ "$overwrite" = 1 ] || mas_die "--run-dir: $run_dir already holds a run (${held[*]}); pick another directory or pass --overwrite to replace it"
  for f in summary.json summary.json.tmp recording.rrd events.jsonl pids run.env run.md \
           comparison.txt comparison.json faults.json epoch gains.json simulation stats \
           checkpoints logs tls; do
    rm -rf "${run_dir:?}/$f"
  done
fi
mkdir -p "$run_dir/logs" || mas_die "--run-dir: cannot create $run_dir"
run_dir="$(cd "$run_dir" && pwd)"
run_id="${opt_run_id:-${MAS_RUN_ID:-r${stamp//[^0-9]/}$$}}"
recording_id="$run_id"

# -- network namespaces (deploy/netns/up.sh writes the plan: role namespace address)
declare -A NS=() ADDR=()
if [ -n "$netns_plan" ]; then
  while read -r role ns addr; do
    case "$role" in '' | \#*) continue ;; esac
    NS[$role]="$ns"; ADDR[$role]="$addr"
  done <"$netns_plan"
  for role in router viewer netem monitor agent0; do
    [ -n "${NS[$role]:-}" ] || mas_die "--netns-plan: no line for '$role' in $netns_plan"
  done
  for i in $follower_ids; do
    [ -n "${NS[agent$i]:-}" ] || mas_die "--netns-plan: no line for 'agent$i' in $netns_plan"
  done
fi
router_addr="${ADDR[router]:-$listen}"
viewer_addr="${ADDR[viewer]:-$listen}"
bracket() { case "$1" in *:*) echo "[$1]" ;; *) echo "$1" ;; esac; }
if [ "$secure" = 1 ]; then proto=tls; else proto=tcp; fi
router_ep="$proto/$(bracket "$router_addr"):$router_port"
connect_ep="${connect:-$router_ep}"
rerun_url="${opt_rerun_url:-rerun+http://$(bracket "$viewer_addr"):$grpc_port/proxy}"

if [ -z "$netns_plan" ]; then
  ! wants router || ! port_in_use "$router_addr" "$router_port" \
    || mas_die "--router-port: $router_addr:$router_port is already in use (another run? pick another port)"
  ! wants viewer || ! port_in_use "$viewer_addr" "$grpc_port" \
    || mas_die "--grpc-port: $viewer_addr:$grpc_port is already in use (pick another port)"
  ! wants viewer || [ "$viewer" != web ] || ! port_in_use "$viewer_addr" "$web_port" \
    || mas_die "--web-port: $viewer_addr:$web_port is already in use (pick another port)"
fi

# -- security: the run's CA and certificates (or those of --tls-dir), TLS everywhere
tls_args=()
router_tls_args=()
if [ "$secure" = 1 ]; then
  if [ -n "$opt_tls_dir" ]; then
    tls_dir="$opt_tls_dir"
  elif ! wants router; then
    mas_die "--tls-dir: this machine starts no router (--roles or --connect): give the run's certificates, made once with agentd certs and copied (docs/security.md), or --insecure"
  else
    tls_dir="$run_dir/tls"
    hosts=()
    for h in "$router_addr" 127.0.0.1 ::1 localhost; do
      [[ " ${hosts[*]-} " == *" $h "* ]] || hosts+=("$h")
    done
    host_args=()
    for h in "${hosts[@]}"; do host_args+=(--router-host "$h"); done
    "$bin/agentd" certs "$scenario" --run-id "$run_id" --tls-dir "$tls_dir" "${host_args[@]}" \
      >"$run_dir/logs/certs.log" 2>&1 || {
      cat "$run_dir/logs/certs.log" >&2
      mas_die "agentd certs failed (log: $run_dir/logs/certs.log)"
    }
  fi
  tls_args=(--tls-dir "$tls_dir")
  router_tls_args=(--tls-dir "$tls_dir" --access-control "$tls_dir/access_control.json")
  security_note="TLS with mutual authentication, router access control (certificates: $tls_dir)"
else
  tls_dir=""
  security_note="INSECURE: plain TCP, no authentication, no access control"
  mas_note "--insecure: plain TCP without authentication; any process that reaches $router_ep can publish as any agent and change links (docs/security.md)"
fi

# -- gains: computed when missing or stale (the gains file stores the scenario hash)
gains="${gains:-$MAS_ROOT/runs/gains/$stem.json}"
mkdir -p "$(dirname "$gains")"
gains_ok() {
  [ -f "$gains" ] && "$MAS_PY" - "$gains" "$scenario" <<'EOF' 2>"$run_dir/logs/gains-check.log"
import sys
from design.exceptions import GainsError
from design.gains import load_gains
from design.scenario import load_scenario
try:
    load_gains(sys.argv[1], load_scenario(sys.argv[2]))
except GainsError as e:
    print(e, file=sys.stderr)
    sys.exit(1)
EOF
}
if wants_followers && [ "$user_gains" = 1 ] && ! gains_ok; then
  # a file the user named is input: refused, never written over
  mas_die "--gains: $(head -n 1 "$run_dir/logs/gains-check.log" | cut -c1-300) (recompute it with design gains, or leave --gains out for the cache)"
fi
if wants_followers && ! gains_ok; then
  if [ -f "$gains" ]; then
    mas_note "gains $gains are stale ($(head -c 200 "$run_dir/logs/gains-check.log")); recomputing"
  else
    mas_note "computing gains for $scen_name -> $gains (design gains)"
  fi
  # written aside and moved into place: a concurrent run never reads half a file
  "$bin/design" gains "$scenario" -o "$gains.$$.tmp" >"$run_dir/logs/design.log" 2>&1 || {
    rm -f "$gains.$$.tmp"
    tail -n 20 "$run_dir/logs/design.log" >&2
    mas_die "design gains failed (log: $run_dir/logs/design.log)"
  }
  mv -f "$gains.$$.tmp" "$gains"
fi
[ ! -f "$gains" ] || cp "$gains" "$run_dir/gains.json"

# -- --time-scale auto: a router configured as the run's (security, access control) on a
# free port of the same address, the transport probed through it, then stopped
if [ "$time_scale" = auto ]; then
  probe_port="$("$MAS_PY" -c 'import socket, sys
s = socket.socket(socket.AF_INET6 if ":" in sys.argv[1] else socket.AF_INET)
s.bind((sys.argv[1], 0)); print(s.getsockname()[1])' "$router_addr")"
  probe_ep="$proto/$(bracket "$router_addr"):$probe_port"
  "$bin/agentd" router --listen "$probe_ep" ${router_tls_args[@]+"${router_tls_args[@]}"} \
    >"$run_dir/logs/probe-router.log" 2>&1 &
  probe_pid=$!
  probe_ok=0
  for _ in $(seq 1 200); do
    grep -q 'listening' "$run_dir/logs/probe-router.log" 2>/dev/null && { probe_ok=1; break; }
    kill -0 "$probe_pid" 2>/dev/null || break
    sleep 0.1
  done
  probe_args=("$scenario" --run-id "$run_id" --connect "$probe_ep")
  [ "$secure" = 0 ] || probe_args+=(--tls-dir "$tls_dir")
  if [ "$probe_ok" = 1 ] && time_scale="$("$bin/agentd" probe "${probe_args[@]}" 2>"$run_dir/logs/probe.log" | tail -n 1)" \
      && is_number "$time_scale"; then
    kill "$probe_pid" 2>/dev/null || true
    wait "$probe_pid" 2>/dev/null || true
    sed -n 's/^time scale auto: /time scale auto: /p' "$run_dir/logs/probe.log"
  else
    kill "$probe_pid" 2>/dev/null || true
    wait "$probe_pid" 2>/dev/null || true
    cat "$run_dir/logs/probe-router.log" "$run_dir/logs/probe.log" >&2 2>/dev/null || true
    mas_die "--time-scale auto: the transport probe failed (logs: $run_dir/logs/probe.log, probe-router.log)"
  fi
fi

# -- process supervision (deploy/supervise.sh): every child in its own process group
# (set -m), killed as a group; with setpriv, a child also gets SIGTERM if this script dies
# without cleaning up.  Exits are restarted per policy; events go to events.jsonl.
: >"$run_dir/pids"
: >"$run_dir/events.jsonl"
echo "[]" >"$run_dir/faults.json"
set -m
pdeath=()
if command -v setpriv >/dev/null 2>&1 && setpriv --help 2>&1 | grep -q pdeathsig; then
  pdeath=(setpriv --pdeathsig TERM --)
fi
# shellcheck source=deploy/supervise.sh
. "$here/supervise.sh"

alive() { kill -0 "$1" 2>/dev/null; }

stop_all() { # stop_all SIGNAL TIMEOUT IDX...: signal the groups, wait for them
  local sig="$1" timeout="$2" idx pid n left
  shift 2
  for idx in "$@"; do
    pid="${PIDS[$idx]}"
    NEXT[$idx]=""
    [ -z "${DONE[$idx]}" ] && alive "$pid" && kill "-$sig" -- "-$pid" 2>/dev/null || true
  done
  n=$(awk -v t="$timeout" 'BEGIN { printf "%d", t * 10 }')
  while [ "$n" -gt 0 ]; do
    left=0
    for idx in "$@"; do alive "${PIDS[$idx]}" && left=1; done
    [ "$left" = 0 ] && break
    sleep 0.1
    n=$((n - 1))
  done
}

cleaned=0
cleanup() {
  [ "$cleaned" = 1 ] && return
  cleaned=1
  trap - INT TERM HUP
  local idx rest=() viewer_idx=() router_idx=() all=()
  for idx in "${!PIDS[@]}"; do
    all+=("$idx")
    case "${ROLES[$idx]}" in
      viewer) viewer_idx+=("$idx") ;;
      router) router_idx+=("$idx") ;;
      *) rest+=("$idx") ;;
    esac
  done
  # agents, monitor, netem first; then the sink (it finishes the recording); the router last
  [ ${#rest[@]} -eq 0 ] || stop_all TERM 5 "${rest[@]}"
  [ ${#viewer_idx[@]} -eq 0 ] || stop_all TERM 10 "${viewer_idx[@]}"
  [ ${#router_idx[@]} -eq 0 ] || stop_all TERM 5 "${router_idx[@]}"
  [ ${#all[@]} -eq 0 ] || stop_all KILL 2 "${all[@]}"
  for idx in "${all[@]}"; do
    kill -KILL -- "-${PIDS[$idx]}" 2>/dev/null || true  # stragglers in the group
    wait "${PIDS[$idx]}" 2>/dev/null || true
  done
}
finished=""
on_signal() {
  echo >&2
  if [ -n "$finished" ]; then
    mas_note "stopping the viewer"
    cleanup
    exit "$finished"
  fi
  mas_note "interrupted: stopping every process of the run"
  cleanup
  exit 130
}
trap cleanup EXIT
trap on_signal INT TERM HUP

fail() { # fail MESSAGE: report, show the tail of the relevant log, stop everything
  echo "${0##*/}: $1" >&2
  cleanup
  exit 1
}

# -- start-up: router, sink, then everyone else at a shared epoch
cat >"$run_dir/run.md" <<EOF
# Run $run_id

| | |
|---|---|
| scenario | \`$scen_name\` ($scenario) |
| followers | $follower_ids |
| time scale | $time_scale |
| duration | $duration s (scenario time) |
| router | $connect_ep |
| security | $security_note |
| recording | $run_dir/recording.rrd |
| logs | $run_dir/logs |
EOF

# netem is the run's router when both run here on one host (no namespaces): each delayed
# message crosses two hops instead of four and the router process disappears
# (docs/agentd.md, "Footprint"); netem waits for the epoch in --epoch-file like the others.
netem_router=0
if wants router && wants netem && [ -z "$netns_plan" ] && [ "${MAS_SEPARATE_ROUTER:-0}" != 1 ]; then
  netem_router=1
fi
epoch_file="$run_dir/epoch"
rm -f "$epoch_file"
if [ "$netem_router" = 1 ]; then
  netem_tls=()
  [ "$secure" = 0 ] || netem_tls=(--tls-dir "$tls_dir" --identity router
                                  --access-control "$tls_dir/access_control.json")
  start netem "$bin/netem" run "$scenario" --run-id "$run_id" --listen "$router_ep" \
    --epoch-file "$epoch_file" --time-scale "$time_scale" ${netem_tls[@]+"${netem_tls[@]}"} \
    --rerun-url "$rerun_url" --recording-id "$recording_id" --app-id mas \
    ${rt_args[@]+"${rt_args[@]}"}
  wait_for_line "$run_dir/logs/netem.log" '^netem: router listening' 60 "${PIDS[-1]}" netem \
    || fail "netem (the router) did not start (port $router_port taken?)"
elif wants router; then
  start router "$bin/agentd" router --listen "$router_ep" ${router_tls_args[@]+"${router_tls_args[@]}"}
  wait_for_line "$run_dir/logs/router.log" '^router: .*listening' 20 "${PIDS[-1]}" router \
    || fail "the Zenoh router did not start (port $router_port taken?)"
fi
viewer_start_ns=$(date +%s%N)
if wants viewer; then
  start viewer "$bin/agentd" viewer "$scenario" --mode "$viewer" --recording-id "$recording_id" \
    --save "$run_dir/recording.rrd" --host "$viewer_addr" --grpc-port "$grpc_port" \
    --web-port "$web_port" --run-info "$run_dir/run.md" --duration "$duration"
  wait_for_line "$run_dir/logs/viewer.log" '^viewer: ready' 40 "${PIDS[-1]}" viewer \
    || fail "the Rerun sink did not start"
fi
viewer_start_s=$(awk -v a="$viewer_start_ns" -v b="$(date +%s%N)" 'BEGIN { printf "%.2f", (b - a) / 1e9 }')

now_ns() { date +%s%N; }
ns_after() { echo $(($(now_ns) + $(awk -v d="$1" 'BEGIN { printf "%.0f", d * 1e9 }'))); }
base=(--time-scale "$time_scale" --connect "$connect_ep" ${tls_args[@]+"${tls_args[@]}"})
rerun_args=(--rerun-url "$rerun_url" --recording-id "$recording_id")
mkdir -p "$run_dir/stats" "$run_dir/checkpoints"

start_monitor() { # start_monitor EPOCH-ARGS...
  start monitor "$bin/agentd" monitor "$scenario" --run-id "$run_id" "$@" "${base[@]}" \
    --summary "$run_dir/summary.json" --duration "$duration" "${rerun_args[@]}" \
    --events "$run_dir/events.jsonl" --faults-executed "$run_dir/faults.json"
}
start_agent() { # start_agent I EPOCH-ARGS...
  # No Rerun logging of its own: the monitor logs every agent's series from the
  # telemetry, once (docs/agentd.md, "Footprint").
  local i="$1" gains_arg=()
  shift
  [ "$i" = 0 ] || gains_arg=(--gains "$gains")
  start "agent$i" "$bin/agentd" run "$scenario" --agent "$i" "${gains_arg[@]}" --run-id "$run_id" \
    "$@" "${base[@]}" --duration "$duration" --stats "$run_dir/stats/agent$i.json" \
    --checkpoint-dir "$run_dir/checkpoints" ${rt_args[@]+"${rt_args[@]}"}
}
start_netem() { # start_netem EPOCH_NS
  start netem "$bin/netem" run "$scenario" --run-id "$run_id" --epoch-ns "$1" "${base[@]}" \
    "${rerun_args[@]}" --app-id mas ${rt_args[@]+"${rt_args[@]}"}
}

barrier_roles=()
for r in monitor agent0 $(for i in $follower_ids; do echo "agent$i"; done); do
  wants "$r" && barrier_roles+=("$r")
done
if [ "$start_delay" = auto ] && [ -z "$opt_epoch_ns" ] && [ ${#barrier_roles[@]} -gt 0 ]; then
  # A start barrier: the monitor and the agents start with --epoch-file, get
  # ready (imports, model, Zenoh session, subscriptions) and wait; once all
  # are, netem starts with an epoch a little ahead, and the epoch is written
  # to the file.  Nobody starts late however loaded the host is.
  for r in "${barrier_roles[@]}"; do
    if [ "$r" = monitor ]; then start_monitor --epoch-file "$epoch_file"
    else start_agent "${r#agent}" --epoch-file "$epoch_file"; fi
  done
  for idx in "${!ROLES[@]}"; do
    r="${ROLES[$idx]}"
    case "$r" in monitor | agent*) ;; *) continue ;; esac
    wait_for_line "$run_dir/logs/$r.log" 'ready, waiting for the epoch' 300 "${PIDS[$idx]}" "$r" \
      || fail "$r did not get ready"
  done
  # netem needs about what the sink needed to start; 2 s more for its session
  netem_s=$(awk -v v="$viewer_start_s" 'BEGIN { d = 2 + 1.5 * v; if (d < 3) d = 3; printf "%.1f", d }')
  wants viewer || netem_s=5
  [ "$netem_router" = 0 ] || netem_s=2   # netem is up already
  epoch_ns=$(ns_after "$netem_s")
  if wants netem && [ "$netem_router" = 0 ]; then
    start_netem "$epoch_ns"
    wait_for_line "$run_dir/logs/netem.log" '^netem: scenario' 60 "${PIDS[-1]}" netem \
      || fail "netem did not start"
  fi
  echo "$epoch_ns" >"$epoch_file.tmp" && mv -f "$epoch_file.tmp" "$epoch_file"
  epoch_note="$netem_s s after every process was ready"
else
  if [ "$start_delay" = auto ]; then
    # No barrier (an epoch given, or only netem here): the sink's start-up
    # measures each process's; they start together on $cores cores.
    n_later=0
    for r in netem monitor agent0 $(for i in $follower_ids; do echo "agent$i"; done); do
      wants "$r" && n_later=$((n_later + 1))
    done
    cores=$(getconf _NPROCESSORS_ONLN 2>/dev/null || echo 1)
    wants viewer || viewer_start_s=2
    start_delay=$(awk -v n="$n_later" -v c="$cores" -v v="$viewer_start_s" \
      'BEGIN { d = 4 + 2 * v * n / c; if (d < 6) d = 6; if (d > 120) d = 120; printf "%.1f", d }')
  fi
  epoch_ns="${opt_epoch_ns:-$(ns_after "$start_delay")}"
  epoch_note="in $start_delay s"
  [ -z "$opt_epoch_ns" ] || epoch_note="given"
  if [ "$netem_router" = 1 ]; then
    echo "$epoch_ns" >"$epoch_file.tmp" && mv -f "$epoch_file.tmp" "$epoch_file"
  elif wants netem; then
    start_netem "$epoch_ns"
  fi
  ! wants monitor || start_monitor --epoch-ns "$epoch_ns"
  for i in 0 $follower_ids; do
    ! wants "agent$i" || start_agent "$i" --epoch-ns "$epoch_ns"
  done
fi
[ ${#PIDS[@]} -gt 0 ] || mas_die "--roles: nothing to start"
{
  echo "run_id=$run_id"
  echo "recording_id=$recording_id"
  echo "epoch_ns=$epoch_ns"
  echo "time_scale=$time_scale"
  echo "duration=$duration"
  echo "connect=$connect_ep"
  echo "rerun_url=$rerun_url"
  echo "tls_dir=$tls_dir"
} >"$run_dir/run.env"

wall_s=$(awk -v d="$duration" -v s="$time_scale" 'BEGIN { printf "%.1f", d / s }')
started=""
for idx in "${!ROLES[@]}"; do started+=" ${ROLES[$idx]}"; done
echo "run $run_id: $scen_name, $duration s at time scale $time_scale (~$wall_s s of wall clock)"
echo "  processes     $started"
echo "  run directory  $run_dir"
echo "  logs           $run_dir/logs/<process>.log"
if wants viewer; then
  echo "  recording      $run_dir/recording.rrd   (open later: $bin/rerun $run_dir/recording.rrd)"
  case "$viewer" in
    web) sed -n 's/^viewer: web viewer at /  web viewer     /p' "$run_dir/logs/viewer.log" ;;
    native) if grep -q 'no display' "$run_dir/logs/viewer.log"; then
        echo "  viewer         no display found: recording only"
      else
        echo "  viewer         native Rerun viewer (live)"
      fi ;;
  esac
fi
echo "  live gRPC      $rerun_url   (another viewer: $bin/rerun --connect $rerun_url)"
echo "  Zenoh router   $connect_ep   (keys mas/$run_id/...)"
echo "  security       $security_note"
if [ "$secure" = 1 ]; then
  echo "  change a link  $bin/netem admin --run-id $run_id --connect $connect_ep --tls-dir $tls_dir set_link obs/1/2 '{\"loss\": null}'"
fi
echo "  epoch          $epoch_ns ($epoch_note; the same --run-id and --epoch-ns join this run)"
echo "Ctrl-C stops everything."

# -- supervise: the run is over when the monitor has written its summary (or, on a machine
# without the monitor, when this machine's agents have finished, or at the end of the run).
# A process that exits is restarted per its policy (deploy/supervise.sh); the scenario's
# kill faults are executed on time.
end_ns=$((epoch_ns + $(awk -v d="$duration" -v s="$time_scale" 'BEGIN { printf "%.0f", d / s * 1e9 }')))
deadline_ns=$((end_ns + 60 * 1000000000))
# a router kill's return is when its port accepts again (not in namespaces: no probe there)
if [ -z "$netns_plan" ]; then sv_probe_host="$router_addr" sv_probe_port="$router_port"; fi
sv_kill_faults "$kill_faults"
has_agents=0
for idx in "${!PIDS[@]}"; do [[ "${ROLES[$idx]}" == agent* ]] && has_agents=1; done
finish_ns=""
while :; do
  sv_do_kills
  sv_due_restarts
  for idx in "${!PIDS[@]}"; do
    [ -z "${DONE[$idx]}" ] && [ -z "${NEXT[$idx]}" ] || continue
    pid="${PIDS[$idx]}"
    alive "$pid" && continue
    rc=0
    wait "$pid" || rc=$?
    role="${ROLES[$idx]}"
    if [ "$rc" = 0 ] && [ "$role" = monitor ]; then
      DONE[$idx]="$rc"
      finish_ns=$(now_ns)
      sv_event exit "$role" pid="$pid" how="code 0"
    elif [ "$rc" = 0 ] && [[ "$role" == agent* ]] && [ "$(now_ns)" -ge $((end_ns - 2000000000)) ]; then
      DONE[$idx]="$rc"  # an agent that reached the end of its --duration
      sv_event exit "$role" pid="$pid" how="code 0"
    elif ! sv_exited "$idx" "$rc"; then
      DONE[$idx]="$rc"
      echo "${0##*/}: $SV_REASON; the end of its log ($run_dir/logs/$role.log):" >&2
      tail -n 15 "$run_dir/logs/$role.log" >&2 || true
      fail "stopping the run because $role exited"
    fi
  done
  sv_check_back
  pending=0
  for idx in "${!PIDS[@]}"; do
    [[ "${ROLES[$idx]}" == agent* ]] && [ -z "${DONE[$idx]}" ] && pending=1
  done
  if wants monitor; then
    if [ -n "$finish_ns" ]; then
      [ "$pending" = 1 ] && [ "$(now_ns)" -lt $((finish_ns + 5000000000)) ] || break
    fi
  elif [ "$has_agents" = 1 ]; then
    [ "$pending" = 1 ] || break
  else
    [ "$(now_ns)" -lt $((end_ns + 5000000000)) ] || break
  fi
  [ "$(now_ns)" -lt "$deadline_ns" ] || fail "the run has not finished 60 s after its end"
  # sleep 0.25 s, or less before a kill or a restart is due (deploy/supervise.sh)
  nap=$(sv_nap_ms)
  printf -v nap_s '0.%03d' "$nap"
  sleep "$nap_s"
done
sv_write_faults

if [ -n "$keep_viewer" ] || { wants viewer && [ "$viewer" != none ] && [ -t 0 ]; }; then
  keep_viewer=1
fi
# Everything but the sink and the router stops now.
rest=()
for idx in "${!PIDS[@]}"; do
  case "${ROLES[$idx]}" in viewer | router) ;; *) rest+=("$idx") ;; esac
done
[ ${#rest[@]} -eq 0 ] || stop_all TERM 5 "${rest[@]}"

late=$(grep -h -o '^[a-z]* [0-9]*: started [0-9.]* s (scenario) after the epoch' "$run_dir"/logs/*.log 2>/dev/null || true)
if [ -n "$late" ]; then
  mas_note "some processes started after the epoch (a loaded host; raise --start-delay):"
  echo "$late" | sed 's/^/    /' >&2
fi

status=0
if wants monitor; then
  [ -f "$run_dir/summary.json" ] || fail "the monitor exited without writing $run_dir/summary.json"
  echo
  echo "== live run: monitor summary ($run_dir/summary.json)"
  "$MAS_PY" - "$run_dir/summary.json" <<'EOF'
import json, sys
s = json.load(open(sys.argv[1]))
def f(v):
    return "      n/a" if v is None else f"{v:9.3g}"
agents = sorted(s.get("agents", {}).items(), key=lambda kv: int(kv[0]))
phases = s.get("phases", [])
print("agent  final|y-y0|  final|xi-x0|" + "".join(f"  rms|y-y0|[{a:g},{b:g})" for a, b in phases))
for i, a in agents:
    print(f"{i:>5}  {f(a.get('final_tracking'))}    {f(a.get('final_observer'))}  "
          + "".join(f"  {f(p.get('rms_tracking')):>{len(f'rms|y-y0|[{q[0]:g},{q[1]:g})')}}"
                    for p, q in zip(a.get("phases", []), phases)))
print(f"scenario time covered: {s.get('duration', 0):g} s of {s.get('planned_duration', 0):g} s")
EOF

  if [ "$compare" = 1 ]; then
    echo
    echo "== offline prediction: agentd simulate (same scenario, gains, duration, time scale)"
    sim_args=("$scenario" --gains "$gains" --duration "$duration" --time-scale "$time_scale"
      --out "$run_dir/simulation" --no-plots)
    # faults: the prediction takes the kills as executed (their measured outages)
    ! grep -q index "$run_dir/faults.json" || sim_args+=(--faults-executed "$run_dir/faults.json")
    if "$bin/agentd" simulate "${sim_args[@]}" >"$run_dir/logs/simulate.log" 2>&1; then
      echo "== simulation vs live run: agentd compare"
      "$bin/agentd" compare "$run_dir/simulation/$scen_name.summary.json" "$run_dir/summary.json" \
        | tee "$run_dir/comparison.txt" || status=$?
      "$bin/agentd" compare --json "$run_dir/simulation/$scen_name.summary.json" \
        "$run_dir/summary.json" >"$run_dir/comparison.json" 2>/dev/null || true
      # The verdict: one line, in the summary too; exit 3 when the run does not match.
      verdict_rc=0
      verdict="$("$MAS_PY" "$MAS_ROOT/deploy/verdict.py" "$run_dir/comparison.json" \
        "$run_dir/summary.json" "$tolerance" "$time_scale" "$run_dir/stats" "$scenario")" \
        || verdict_rc=$?
    else
      tail -n 15 "$run_dir/logs/simulate.log" >&2
      mas_note "agentd simulate failed (log: $run_dir/logs/simulate.log)"
      status=1
    fi
  fi
fi

echo
echo "run $run_id finished: $run_dir"
if [ -n "${verdict:-}" ]; then
  echo "$verdict"
  [ "${verdict_rc:-0}" = 0 ] || [ "$status" != 0 ] || status="$verdict_rc"
fi
if [ "$keep_viewer" = 1 ] && wants viewer && [ "$viewer" != none ]; then
  finished="$status"
  echo "The viewer keeps serving the recording; Ctrl-C to stop it."
  for idx in "${!PIDS[@]}"; do
    if [ "${ROLES[$idx]}" = viewer ]; then
      while alive "${PIDS[$idx]}"; do sleep 1; done
    fi
  done
fi
exit "$status"
