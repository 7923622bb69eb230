# shellcheck shell=bash
# Shared by deploy/run_cluster.sh, deploy/run_tests.sh, deploy/stress_netem.sh and
# deploy/netns/*.sh: the project's virtual environment and a few helpers.
#
#   . deploy/lib.sh
#   ensure_venv          # .venv created with python3 -m venv when missing; the locked
#                        # set (deploy/requirements.lock) and the package (editable)
#                        # installed when the lock or pyproject.toml is newer than the
#                        # stamp .venv/.installed; then a one-line warning per package
#                        # whose installed version differs from the lock
#   "$MAS_PY" -m ...     # the venv's python
#
# PYTHON selects the interpreter that creates the venv (default python3, >= 3.11).

MAS_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
MAS_VENV="${MAS_VENV:-$MAS_ROOT/.venv}"
MAS_PY="$MAS_VENV/bin/python"

mas_die() {
  echo "${0##*/}: $*" >&2
  exit 2
}

mas_note() {
  echo "${0##*/}: $*" >&2
}

MAS_LOCK="$MAS_ROOT/deploy/requirements.lock"

_mas_install() {
  # Exactly the tested set: every pinned file's sha256 checked (deploy/requirements.lock,
  # made by deploy/lock.sh), then the project itself, editable, with no dependency
  # resolution and the build backend the lock just installed.
  "$MAS_PY" -m pip install -q --require-hashes --no-deps -r "$MAS_LOCK" \
    && "$MAS_PY" -m pip install -q --no-deps --no-build-isolation -e "$MAS_ROOT"
}

_mas_stale() {
  # The installed set is older than the lock or than pyproject.toml.
  local stamp="$1"
  [ ! -f "$stamp" ] || [ "$MAS_LOCK" -nt "$stamp" ] || [ "$MAS_ROOT/pyproject.toml" -nt "$stamp" ]
}

ensure_venv() {
  local py="${PYTHON:-python3}" stamp="$MAS_VENV/.installed"
  [ -f "$MAS_LOCK" ] || mas_die "$MAS_LOCK is missing (deploy/lock.sh makes it)"
  if [ ! -x "$MAS_PY" ]; then
    command -v "$py" >/dev/null 2>&1 || mas_die "no $py on PATH (Python >= 3.11 is needed; set PYTHON=...)"
    "$py" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
      || mas_die "$py is $("$py" -V 2>&1); Python >= 3.11 is needed (set PYTHON=...)"
    mas_note "creating $MAS_VENV"
    "$py" -m venv "$MAS_VENV" || mas_die "python3 -m venv failed (Debian: apt-get install python3-venv)"
  fi
  if _mas_stale "$stamp"; then
    (
      # One installer at a time (tests and scripts may start together).
      if command -v flock >/dev/null 2>&1; then
        exec 9>"$MAS_VENV/.install.lock"
        flock 9
      fi
      _mas_stale "$stamp" || exit 0
      mas_note "installing the locked dependencies and the package into $MAS_VENV"
      _mas_install || mas_die "installing from deploy/requirements.lock failed (see above)"
      touch "$stamp"
    ) || exit $?
  fi
  # A venv changed by hand (pip install -U ...) is named, one line per package.
  "$MAS_PY" -m mascore.envcheck "$MAS_LOCK" || true
}

# wait_for_line FILE REGEX TIMEOUT_S PID WHAT: wait until FILE has a line matching
# REGEX; fail when PID exits first or after TIMEOUT_S seconds.
wait_for_line() {
  local file="$1" re="$2" timeout="$3" pid="$4" what="$5" i=0 n
  n=$(awk -v t="$timeout" 'BEGIN { printf "%d", t * 10 }')
  while [ "$i" -lt "$n" ]; do
    if [ -f "$file" ] && grep -Eq -- "$re" "$file"; then
      return 0
    fi
    if ! kill -0 "$pid" 2>/dev/null; then
      echo "${0##*/}: $what exited before it was ready; its log ($file):" >&2
      tail -n 20 "$file" >&2 || true
      return 1
    fi
    sleep 0.1
    i=$((i + 1))
  done
  echo "${0##*/}: $what not ready after ${timeout} s; its log ($file):" >&2
  tail -n 20 "$file" >&2 || true
  return 1
}

# port_in_use HOST PORT: true when something accepts TCP connections there.
port_in_use() {
  (exec 3<>"/dev/tcp/$1/$2") 2>/dev/null
}
