#!/usr/bin/env bash
# The drift check, for maintainers (CI does not run it): does the project still work
# with the newest releases that pyproject.toml's ranges allow?
#
#   deploy/check_deps.sh                  # newest releases within the ranges
#   deploy/check_deps.sh --ignore-upper   # newest releases, upper bounds dropped: can a
#                                         # bound be raised?
#   deploy/check_deps.sh --keep           # keep the throw-away venv (path printed)
#   deploy/check_deps.sh --venv DIR       # check a venv already built (one that --keep
#                                         # left, or .venv): nothing resolved or installed,
#                                         # no registry needed; DIR is left as it is
#   deploy/check_deps.sh ... -- PYTEST_ARGS   # run these tests instead of the fast and
#                                         # viewer sets (e.g. one failing test again)
#
# It builds a throw-away venv from the registry (not from the lock), prints every
# package whose newest allowed release differs from deploy/requirements.lock, then runs
# the fast tests (no slow, multi-process, namespace or browser marker) and the viewer and
# blueprint tests in that venv (with --venv: compares and tests that venv instead, so the
# check itself runs offline in seconds, e.g. --venv .venv -- tests/mascore/test_lock.py).
# Exit 0: the project works on the newest set; 1: a test failed (the pytest summary
# names it); 2: the venv could not be built (or --venv names none).
# When it passes and packages moved, deploy/lock.sh takes them into the lock.
set -uo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
ignore_upper=0 keep=0 given="" tests=()
while [ $# -gt 0 ]; do
  case "$1" in
    --ignore-upper) ignore_upper=1 ;;
    --keep) keep=1 ;;
    --venv)
      [ $# -ge 2 ] || { echo "check_deps.sh: --venv needs a directory" >&2; exit 2; }
      given="$2"; shift ;;
    --) shift; tests=("$@"); break ;;
    -h|--help) sed -n '2,22p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "check_deps.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
  shift
done
py="${PYTHON:-python3}"
set_name="the newest allowed releases"
[ -n "$given" ] && set_name="the releases installed in --venv"
if [ -n "$given" ]; then
  venv="$(cd "$given" 2>/dev/null && pwd)" && [ -x "$venv/bin/python" ] \
    || { echo "check_deps.sh: --venv $given: no venv there (no bin/python)" >&2; exit 2; }
  echo "check_deps: checking the venv $venv as it is (nothing resolved or installed)"
else
  venv="$(mktemp -d "${TMPDIR:-/tmp}/mas-drift.XXXXXX")"
  cleanup() { [ "$keep" = 1 ] && echo "check_deps: venv kept in $venv" || rm -rf "$venv"; }
  trap cleanup EXIT
  "$py" -m venv "$venv" || exit 2
fi
if [ -z "$given" ]; then
# The ranges as pyproject.toml states them (project dependencies, test extra, build
# backend), upper bounds dropped on request.
"$venv/bin/python" - "$ignore_upper" >"$venv/wanted.txt" <<'PY' || exit 2
import re, sys, tomllib
p = tomllib.load(open("pyproject.toml", "rb"))
reqs = p["project"]["dependencies"] + p["project"]["optional-dependencies"]["test"] + p["build-system"]["requires"]
for r in reqs:
    if sys.argv[1] == "1":
        name = re.match(r"[A-Za-z0-9._-]+", r).group(0)
        spec = ",".join(s for s in r[len(name):].split(",") if s.strip() and not s.strip().startswith("<"))
        r = name + spec
    print(r)
PY
echo "check_deps: resolving the newest releases of:" $(tr '\n' ' ' <"$venv/wanted.txt")
"$venv/bin/python" -m pip install -q --upgrade -r "$venv/wanted.txt" >"$venv/pip.log" 2>&1 \
  && "$venv/bin/python" -m pip install -q --no-deps --no-build-isolation -e . >>"$venv/pip.log" 2>&1 \
  || { grep -v '^WARNING: Location' "$venv/pip.log" | tail -20 >&2; echo "check_deps: could not build the venv" >&2; exit 2; }
touch "$venv/.installed"   # deploy/lib.sh's ensure_venv leaves this venv as it is
fi
echo
echo "package                  locked        $([ -n "$given" ] && echo installed || echo newest allowed)"
"$venv/bin/python" - "$given" <<'PY'
import sys
from mascore.envcheck import DEFAULT_LOCK, installed, read_lock
have, lock = installed(), read_lock(DEFAULT_LOCK)
moved = 0
for name in sorted(set(lock) | set(have)):
    if name in ("pip", "mas-delay"):
        continue
    pin = lock.get(name)
    if pin is not None and not pin.applies():
        continue
    a, b = (pin.version if pin else "-"), have.get(name, "-")
    if a != b:
        moved += 1
        print(f"{name:24} {a:13} {b}")
print(f"({moved} moved)" if moved else "(nothing moved: the lock is the "
      + ("installed" if sys.argv[1] else "newest allowed") + " set)")
PY
echo
if [ ${#tests[@]} -gt 0 ]; then
  echo "check_deps: the tests given (${tests[*]}) in the venv"
  MAS_VENV="$venv" "$venv/bin/python" -m pytest -q -p no:cacheprovider "${tests[@]}"
  fast=$? viewer=0
else
  echo "check_deps: the fast tests and the viewer/blueprint tests in the venv"
  MAS_VENV="$venv" "$venv/bin/python" -m pytest -q -p no:cacheprovider \
    -m "not slow and not multiprocess and not netns and not browser" tests
  fast=$?
  MAS_VENV="$venv" "$venv/bin/python" -m pytest -q -p no:cacheprovider tests/deploy/test_sink.py \
    tests/agentd/test_rrlog.py
  viewer=$?
fi
echo
if [ "$fast" = 0 ] && [ "$viewer" = 0 ]; then
  echo "check_deps: the project works with $set_name"
  exit 0
fi
echo "check_deps: the project does NOT work with $set_name (fast tests exit $fast, viewer tests exit $viewer)"
exit 1
