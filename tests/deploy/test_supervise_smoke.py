"""deploy/supervise.sh on its own: sourced by a small bash driver (as run_cluster.sh
sources it), a child that fails is restarted with doubling back-off until the limit gives
up, and every step is one JSON line in events.jsonl; faults.json is valid JSON.

Checked by breaking the back-off (``delay=$((delay * 2))`` made ``delay * 1``): the
second ``in_ms`` is then 100 (not 150), and the test fails."""

from __future__ import annotations

import json
import subprocess

import pytest

from deploy_testlib import REPO

pytestmark = pytest.mark.multiprocess

DRIVER = r'''
set -euo pipefail
run_dir="$1"
mkdir -p "$run_dir/logs"
: >"$run_dir/pids"; : >"$run_dir/events.jsonl"
time_scale=20 pdeath=() sv_limit=2 sv_backoff_ms=100 sv_backoff_max_ms=150
pol_agents=on-failure pol_netem=on-failure pol_router=on-failure pol_monitor=never
declare -A NS=()
mas_note() { echo "note: $*" >&2; }
set -m
. "$2/deploy/supervise.sh"
epoch_ns=$(( ${EPOCHREALTIME/./} * 1000 ))
start agent1 sh -c 'echo "try"; exit 3'
while :; do
  sv_due_restarts
  pid="${PIDS[0]}"
  if [ -z "${NEXT[0]}" ] && ! kill -0 "$pid" 2>/dev/null; then
    rc=0; wait "$pid" || rc=$?
    sv_exited 0 "$rc" || { echo "gave up: $SV_REASON"; break; }
  fi
  sleep 0.02
done
sv_event note agent1 text='say "hi"'
sv_why 137
sv_write_faults
'''


def test_supervise_restarts_with_back_off_gives_up_and_logs_every_event(tmp_path):
    run_dir = tmp_path / "run"
    r = subprocess.run(["bash", "-c", DRIVER, "driver", str(run_dir), str(REPO)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout.splitlines()
    assert out[0] == ("gave up: agent1 exited with code 3 and its restart policy (on-failure) "
                      "gave up after 2 restarts"), out
    assert out[1] == "signal KILL"
    ev = [json.loads(ln) for ln in (run_dir / "events.jsonl").read_text().splitlines()]
    assert [e["event"] for e in ev] == [
        "start", "exit", "restart-scheduled", "restart", "start", "exit",
        "restart-scheduled", "restart", "start", "exit", "give-up", "note"]
    sched = [e for e in ev if e["event"] == "restart-scheduled"]
    assert [e["in_ms"] for e in sched] == [100, 150]        # doubled, capped at the max
    assert all(e["how"] == "code 3" and e["rc"] == 3 for e in ev if e["event"] == "exit")
    assert all(isinstance(e["t"], float) and e["wall_ns"] > 0 for e in ev)
    assert ev[-1]["text"] == 'say "hi"'                     # quotes escaped: valid JSON
    # the restart came after its back-off
    (e1,), (r1,) = [ev[1:2], [e for e in ev if e["event"] == "restart"][:1]]
    assert r1["wall_ns"] - e1["wall_ns"] >= 100e6
    assert (run_dir / "logs" / "agent1.log").read_text().count("try") == 3
    assert len((run_dir / "pids").read_text().splitlines()) == 3
    assert json.loads((run_dir / "faults.json").read_text()) == []
    assert "restart 1 of 2 in 0.1 s (policy on-failure)" in r.stderr
