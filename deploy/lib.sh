# shellcheck shell=bash
# Shared by deploy/run_cluster.sh, deploy/run_tests.sh, deploy/stress_netem.sh and
# deploy/netns/*.sh: the project's virtual environment and a few helpers.
#
#   . deploy/lib.sh
#   ensure_venv          # .venv created with python3 -m venv when missing; the package
#                        # installed editable (with the test extra) when pyproject.toml is
#                        # newer than the stamp .venv/.installed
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

_mas_install() {
  # Offline-friendly first: with setuptools >= 70.1 (or an older one and wheel)
  # already in the venv, no build environment has to be downloaded; otherwise
  # pip's isolated build.
  local log="$MAS_VENV/.install.log"
  if "$MAS_PY" -c '
import sys, setuptools
v = tuple(int(x) for x in setuptools.__version__.split(".")[:2])
try:
    import wheel
    w = True
except ImportError:
    w = False
sys.exit(0 if v >= (70, 1) or (v >= (64, 0) and w) else 1)' 2>/dev/null \
    && "$MAS_PY" -m pip install -q --no-build-isolation -e "$MAS_ROOT[test]" >"$log" 2>&1; then
    return 0
  fi
  "$MAS_PY" -m pip install -q -e "$MAS_ROOT[test]"
}

ensure_venv() {
  local py="${PYTHON:-python3}" stamp="$MAS_VENV/.installed"
  if [ ! -x "$MAS_PY" ]; then
    command -v "$py" >/dev/null 2>&1 || mas_die "no $py on PATH (Python >= 3.11 is needed; set PYTHON=...)"
    "$py" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
      || mas_die "$py is $("$py" -V 2>&1); Python >= 3.11 is needed (set PYTHON=...)"
    mas_note "creating $MAS_VENV"
    "$py" -m venv "$MAS_VENV" || mas_die "python3 -m venv failed (Debian: apt-get install python3-venv)"
  fi
  if [ -f "$stamp" ] && [ ! "$MAS_ROOT/pyproject.toml" -nt "$stamp" ]; then
    return 0
  fi
  (
    # One installer at a time (tests and scripts may start together).
    if command -v flock >/dev/null 2>&1; then
      exec 9>"$MAS_VENV/.install.lock"
      flock 9
    fi
    if [ -f "$stamp" ] && [ ! "$MAS_ROOT/pyproject.toml" -nt "$stamp" ]; then
      exit 0
    fi
    mas_note "installing the package into $MAS_VENV (first use or pyproject.toml changed)"
    if _mas_install; then
      touch "$stamp"
    elif "$MAS_PY" -c 'import design, netem, agentd, zenoh, rerun' 2>/dev/null; then
      mas_note "pip install failed; the installed package is used as it is"
    else
      mas_die "pip install -e .[test] failed (see above)"
    fi
  ) || exit $?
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
