#!/usr/bin/env bash
# The drift check, for maintainers (CI does not run it): does the project still work
# with the newest releases that pyproject.toml's ranges allow?
#
#   deploy/check_deps.sh                  # newest releases within the ranges
#   deploy/check_deps.sh --ignore-upper   # newest releases, upper bounds dropped: can a
#                                         # bound be raised?
#   deploy/check_deps.sh --keep           # keep the throw-away venv (path printed)
#
# It builds a throw-away venv from the registry (not from the lock), prints every
# package whose newest allowed release differs from deploy/requirements.lock, then runs
# the fast tests (no slow, multi-process, namespace or browser marker) and the viewer and
# blueprint tests in that venv. Exit 0: the project works on the newest set; 1: a test
# failed (the pytest summary names it); 2: the venv could not be built.
# When it passes and packages moved, deploy/lock.sh takes them into the lock.
set -uo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
ignore_upper=0 keep=0
for a in "$@"; do
  case "$a" in
    --ignore-upper) ignore_upper=1 ;;
    --keep) keep=1 ;;
    -h|--help) sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "check_deps.sh: unknown option $a (see --help)" >&2; exit 2 ;;
  esac
done
py="${PYTHON:-python3}"
venv="$(mktemp -d "${TMPDIR:-/tmp}/mas-drift.XXXXXX")"
cleanup() { [ "$keep" = 1 ] && echo "check_deps: venv kept in $venv" || rm -rf "$venv"; }
trap cleanup EXIT
"$py" -m venv "$venv" || exit 2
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
echo
echo "package                  locked        newest allowed"
"$venv/bin/python" - <<'PY'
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
print(f"({moved} moved)" if moved else "(nothing moved: the lock is the newest allowed set)")
PY
echo
echo "check_deps: the fast tests and the viewer/blueprint tests in the new venv"
MAS_VENV="$venv" "$venv/bin/python" -m pytest -q -p no:cacheprovider \
  -m "not slow and not multiprocess and not netns and not browser" tests
fast=$?
MAS_VENV="$venv" "$venv/bin/python" -m pytest -q -p no:cacheprovider tests/deploy/test_sink.py \
  tests/agentd/test_rrlog.py
viewer=$?
echo
if [ "$fast" = 0 ] && [ "$viewer" = 0 ]; then
  echo "check_deps: the project works with the newest allowed releases"
  exit 0
fi
echo "check_deps: the project does NOT work with the newest allowed releases (fast tests exit $fast, viewer tests exit $viewer)"
exit 1
