# Process supervision for run_cluster.sh (sourced): start, restart per policy with
# exponential back-off, the scenario's scheduled kills, and the run's event log.
#
# Every child runs in its own process group (the caller sets -m) and is signalled as a
# group.  RUN_DIR/events.jsonl gets one JSON object per line for every start, exit
# (code or signal), scheduled restart, restart, give-up and fault, with the scenario
# time "t" (null before the epoch is fixed); the monitor logs them to Rerun on the
# scenario timeline and puts them in the summary.  RUN_DIR/faults.json lists the kill
# faults as executed ({"index", "kind", "target", "at", "back"}, scenario seconds),
# which the monitor's summary and the offline prediction use (docs/faults.md).
#
# The caller provides: run_dir, time_scale, pdeath (array), NS (assoc), epoch_ns once
# known, end_ns, the policies pol_agents/pol_netem/pol_router/pol_monitor,
# sv_limit, sv_backoff_ms, sv_backoff_max_ms, and mas_note.

PIDS=()
ROLES=()
DONE=()
RESTARTS=()
NEXT=()
LOGOFF=()
SV_NOW=0

sv_now() { SV_NOW=$(( ${EPOCHREALTIME/./} * 1000 )); }

sv_t() { # sv_t NS: scenario seconds at wall NS (3 decimals), "null" before the epoch
  if [ -z "${epoch_ns:-}" ]; then echo null; return; fi
  local d=$(( ($1 - epoch_ns) ))
  awk -v d="$d" -v s="$time_scale" 'BEGIN { printf "%.3f", d / 1e9 * s }'
}

sv_event() { # sv_event EVENT ROLE [KEY=VALUE...]: append one line to events.jsonl
  local ev="$1" role="$2" extra="" kv k v t
  shift 2
  sv_now
  t=$(sv_t "$SV_NOW")
  for kv in "$@"; do
    k="${kv%%=*}"
    v="${kv#*=}"
    if [[ "$v" =~ ^-?[0-9]+(\.[0-9]+)?$ ]]; then extra+=", \"$k\": $v"
    else extra+=", \"$k\": \"${v//\"/\\\"}\""; fi
  done
  printf '{"t": %s, "wall_ns": %s, "event": "%s", "role": "%s"%s}\n' \
    "$t" "$SV_NOW" "$ev" "$role" "$extra" >>"$run_dir/events.jsonl"
}

start() { # start ROLE CMD...: CMD in the background (its own group), log in logs/ROLE.log
  local role="$1" idx=${#ROLES[@]} prefix=()
  shift
  if [ -n "${NS[$role]:-}" ]; then prefix=(ip netns exec "${NS[$role]}"); fi
  declare -g -a "SV_CMD_$idx"
  local -n ref="SV_CMD_$idx"
  ref=(${prefix[@]+"${prefix[@]}"} ${pdeath[@]+"${pdeath[@]}"} "$@")
  ROLES+=("$role")
  DONE+=("")
  RESTARTS+=(0)
  NEXT+=("")
  PIDS+=("")
  LOGOFF+=(0)
  : >"$run_dir/logs/$role.log"
  sv_launch "$idx"
}

sv_launch() { # sv_launch IDX: (re)start process IDX with its command, log appended
  local idx="$1" role="${ROLES[$1]}"
  local -n cmd="SV_CMD_$idx"
  LOGOFF[$idx]=$(stat -c %s "$run_dir/logs/$role.log" 2>/dev/null || echo 0)
  "${cmd[@]}" >>"$run_dir/logs/$role.log" 2>&1 </dev/null &
  PIDS[$idx]=$!
  echo "$role $! ${cmd[*]}" >>"$run_dir/pids"
  sv_event start "$role" pid="$!" restarts="${RESTARTS[$idx]}"
}

sv_policy() { # sv_policy ROLE: its restart policy
  case "$1" in
    agent*) echo "$pol_agents" ;;
    netem) echo "$pol_netem" ;;
    router) echo "$pol_router" ;;
    monitor) echo "$pol_monitor" ;;
    *) echo never ;;
  esac
}

sv_why() { # sv_why RC: "code N" or "signal NAME"
  if [ "$1" -gt 128 ]; then
    echo "signal $(kill -l $(($1 - 128)) 2>/dev/null || echo $(($1 - 128)))"
  else
    echo "code $1"
  fi
}

sv_exited() { # sv_exited IDX RC: restart per policy (0), or give up (1: the caller stops the run)
  local idx="$1" rc="$2" role="${ROLES[$1]}" pol n delay why
  pol=$(sv_policy "$role")
  why=$(sv_why "$rc")
  sv_event exit "$role" pid="${PIDS[$idx]}" how="$why" rc="$rc"
  local again=0
  case "$pol" in
    always) again=1 ;;
    on-failure) [ "$rc" = 0 ] || again=1 ;;
  esac
  sv_now
  # a process that dies in the run's last second is not brought back
  if [ -n "${end_ns:-}" ] && [ "$SV_NOW" -ge $((end_ns - 1000000000)) ]; then again=0; fi
  if [ "$again" = 0 ]; then
    SV_REASON="$role (pid ${PIDS[$idx]}) exited with $why (restart policy $pol)"
    return 1
  fi
  n=$((RESTARTS[idx] + 1))
  if [ "$n" -gt "$sv_limit" ]; then
    sv_event give-up "$role" restarts="$((n - 1))" how="$why"
    SV_REASON="$role exited with $why and its restart policy ($pol) gave up after $((n - 1)) restarts"
    return 1
  fi
  delay=$sv_backoff_ms
  local k
  for ((k = 1; k < n; k++)); do delay=$((delay * 2)); done
  [ "$delay" -le "$sv_backoff_max_ms" ] || delay=$sv_backoff_max_ms
  RESTARTS[$idx]=$n
  NEXT[$idx]=$((SV_NOW + delay * 1000000))
  sv_event restart-scheduled "$role" in_ms="$delay" restart="$n" limit="$sv_limit"
  mas_note "$role exited with $why; restart $n of $sv_limit in $(awk -v d="$delay" 'BEGIN { printf "%.1f", d / 1000 }') s (policy $pol)"
  return 0
}

sv_due_restarts() { # start the processes whose back-off has elapsed
  local idx
  sv_now
  for idx in "${!ROLES[@]}"; do
    [ -n "${NEXT[$idx]}" ] || continue
    [ "$SV_NOW" -ge "${NEXT[$idx]}" ] || continue
    NEXT[$idx]=""
    sv_event restart "${ROLES[$idx]}" restart="${RESTARTS[$idx]}"
    sv_launch "$idx"
  done
}

# -- the scenario's kill faults: KF_* arrays, filled by sv_kill_faults from lines
# "INDEX TARGET AT DOWN" once the epoch is known
KF_INDEX=()
KF_TARGET=()
KF_AT=()
KF_NS=()
KF_STATE=()   # pending | skipped | done | back
KF_T=()
KF_BACK=()
KF_ROLE=()
KF_HOSTS=()   # the roles the killed process carries (netem is the router on one host)
KF_RBACK=()   # a kill that takes the router down: when its port accepts connections again

sv_kill_faults() { # sv_kill_faults LINES: schedule the kills (needs epoch_ns)
  local index target at down role ns hosts
  while read -r index target at down; do
    [ -n "$index" ] || continue
    role="$target"
    hosts=""
    if [ "${netem_router:-0}" = 1 ] && { [ "$target" = router ] || [ "$target" = netem ]; }; then
      role=netem   # netem is the run's router here: killing either kills both
      hosts='["netem", "router"]'
    fi
    ns=$(awk -v e="$epoch_ns" -v a="$at" -v s="$time_scale" 'BEGIN { printf "%.0f", e + a / s * 1e9 }')
    KF_INDEX+=("$index")
    KF_TARGET+=("$target")
    KF_AT+=("$at")
    KF_NS+=("$ns")
    KF_T+=("")
    KF_BACK+=("")
    KF_ROLE+=("$role")
    KF_HOSTS+=("$hosts")
    KF_RBACK+=("")
    if sv_has_role "$role"; then KF_STATE+=(pending)
    else
      KF_STATE+=(skipped)
      mas_note "fault $index (kill $target at t=$at): $role is not started here; skipped"
    fi
  done <<<"$1"
  sv_write_faults
}

sv_has_role() { local r; for r in "${ROLES[@]}"; do [ "$r" = "$1" ] && return 0; done; return 1; }

sv_idx_of() { local i; for i in "${!ROLES[@]}"; do [ "${ROLES[$i]}" = "$1" ] && { echo "$i"; return 0; }; done; return 1; }

sv_nap_ms() { # how long the loop may sleep: 250 ms, less before a kill or a restart is
  # due, 20 ms while a killed process is awaited back (its return time is measured)
  local k idx nap=250 d
  sv_now
  for k in "${!KF_INDEX[@]}"; do
    case "${KF_STATE[$k]}" in
      done) nap=20 ;;
      pending)
        d=$(( (KF_NS[k] - SV_NOW) / 1000000 ))
        [ "$d" -ge "$nap" ] || nap=$d ;;
    esac
  done
  for idx in "${!NEXT[@]}"; do
    [ -n "${NEXT[$idx]}" ] || continue
    d=$(( (NEXT[idx] - SV_NOW) / 1000000 ))
    [ "$d" -ge "$nap" ] || nap=$d
  done
  [ "$nap" -ge 1 ] || nap=1
  echo "$nap"
}

sv_do_kills() { # SIGKILL the targets whose time has come
  local k idx pid
  sv_now
  for k in "${!KF_INDEX[@]}"; do
    [ "${KF_STATE[$k]}" = pending ] && [ "$SV_NOW" -ge "${KF_NS[$k]}" ] || continue
    idx=$(sv_idx_of "${KF_ROLE[$k]}")
    pid="${PIDS[$idx]}"
    kill -KILL -- "-$pid" 2>/dev/null || kill -KILL "$pid" 2>/dev/null || true
    KF_T[$k]=$(sv_t "$SV_NOW")
    local n=0   # it dies within milliseconds: notice it now, not a loop later
    while kill -0 "$pid" 2>/dev/null && [ "$n" -lt 50 ]; do sleep 0.002; n=$((n + 1)); done
    KF_STATE[$k]=done
    sv_event fault "${KF_ROLE[$k]}" kind=kill index="${KF_INDEX[$k]}" target="${KF_TARGET[$k]}" pid="$pid"
    mas_note "fault ${KF_INDEX[$k]}: kill -9 ${KF_TARGET[$k]} (pid $pid) at t=${KF_T[$k]}"
  done
}

sv_router_up() { # does the router's port accept connections (sv_probe_host:sv_probe_port)?
  [ -n "${sv_probe_port:-}" ] && ( exec 3<>"/dev/tcp/$sv_probe_host/$sv_probe_port" ) 2>/dev/null
}

sv_check_back() { # note when a killed process is back (its rejoin line in the new log)
  local k idx role log line changed=0
  for k in "${!KF_INDEX[@]}"; do
    [ "${KF_STATE[$k]}" = done ] || continue
    role="${KF_ROLE[$k]}"
    idx=$(sv_idx_of "$role")
    [ "${RESTARTS[$idx]}" -gt 0 ] && [ -z "${NEXT[$idx]}" ] || continue
    # the router's part: its port accepts again (sessions reconnect within 0.1 s)
    if [ -z "${KF_RBACK[$k]}" ] && { [ "$role" = router ] || [ -n "${KF_HOSTS[$k]}" ]; } \
       && sv_router_up; then
      sv_now
      KF_RBACK[$k]=$(sv_t "$SV_NOW")
    fi
    log="$run_dir/logs/$role.log"
    case "$role" in
      agent*)
        line=$(tail -c +$((LOGOFF[idx] + 1)) "$log" | grep -m1 -o 'rejoined at t=[0-9.]*' || true)
        [ -n "$line" ] || continue
        KF_BACK[$k]="${line#rejoined at t=}" ;;
      netem)   # serving: its session, subscriptions and release thread are up
        line=$(tail -c +$((LOGOFF[idx] + 1)) "$log" | grep -m1 -o '^netem: serving at t=[0-9.]*' || true)
        [ -n "$line" ] || continue
        KF_BACK[$k]="${line#netem: serving at t=}" ;;
      *)       # the router: its port accepts (the loop polls every 20 ms while it waits)
        if [ -n "${KF_RBACK[$k]}" ]; then
          KF_BACK[$k]="${KF_RBACK[$k]}"
        else
          tail -c +$((LOGOFF[idx] + 1)) "$log" | grep -q -m1 -E '^router: .*listening' || continue
          sv_now
          KF_BACK[$k]=$(sv_t "$SV_NOW")
          KF_RBACK[$k]="${KF_BACK[$k]}"
        fi ;;
    esac
    KF_STATE[$k]=back
    sv_event back "$role" index="${KF_INDEX[$k]}" back="${KF_BACK[$k]}"
    changed=1
  done
  [ "$changed" = 0 ] || sv_write_faults
}

sv_write_faults() { # RUN_DIR/faults.json: the kill faults as executed (atomic rename)
  local k sep="" out="["
  for k in "${!KF_INDEX[@]}"; do
    case "${KF_STATE[$k]}" in done | back) ;; *) continue ;; esac
    out+="$sep{\"index\": ${KF_INDEX[$k]}, \"kind\": \"kill\", \"target\": \"${KF_TARGET[$k]}\", \"at\": ${KF_T[$k]}, \"back\": ${KF_BACK[$k]:-null}"
    [ -z "${KF_HOSTS[$k]}" ] || out+=", \"hosts\": ${KF_HOSTS[$k]}"
    [ -z "${KF_RBACK[$k]}" ] || [ -z "${KF_BACK[$k]}" ] || out+=", \"router_back\": ${KF_RBACK[$k]}"
    out+="}"
    sep=", "
  done
  printf '%s]\n' "$out" >"$run_dir/faults.json.tmp" && mv -f "$run_dir/faults.json.tmp" "$run_dir/faults.json"
}
