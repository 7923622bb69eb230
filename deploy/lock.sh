#!/usr/bin/env bash
# Regenerate deploy/requirements.lock: every dependency of pyproject.toml (with the
# test extra) and the build backend (deploy/lock.in), transitive ones included,
# pinned with the sha256 of every file PyPI serves for that version.
#   deploy/lock.sh                 # re-resolve: newest releases within the ranges
#   deploy/lock.sh --upgrade-package rerun-sdk   # uv's options pass through
#   deploy/lock.sh -o FILE ...     # write the result to FILE instead of the lock (to
#                                  # compare a re-resolution with it)
#   deploy/lock.sh -o FILE --offline --no-index --find-links DIR
#                                  # resolve offline from the distributions in DIR (how
#                                  # tests/deploy/test_tools_smoke.py runs it in seconds)
# Maintainers only: it needs uv, which it installs (pinned) into .venv-tools.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
caller="$PWD"
cd "$here"
out=deploy/requirements.lock
args=(--upgrade) pass=()
while [ $# -gt 0 ]; do
  case "$1" in
    -o|--output-file)
      [ $# -ge 2 ] || { echo "lock.sh: $1 needs a file" >&2; exit 2; }
      out="$2"; shift 2; continue ;;
    -o=*|--output-file=*) out="${1#*=}"; shift; continue ;;
    --upgrade-package|--upgrade-package=*) args=() ;;
  esac
  pass+=("$1")
  shift
done
[ "$out" = deploy/requirements.lock ] || case "$out" in /*) ;; *) out="$caller/$out" ;; esac
# the options are read first: a bad one is refused before anything is installed
UV_VERSION=0.13.15
tools="$here/.venv-tools"
if [ ! -x "$tools/bin/uv" ] || [ "$("$tools/bin/uv" --version | awk '{print $2}')" != "$UV_VERSION" ]; then
  python3 -m venv "$tools"
  "$tools/bin/python" -m pip install -q "uv==$UV_VERSION"
fi
exec "$tools/bin/uv" pip compile pyproject.toml deploy/lock.in --extra test \
  --universal --fork-strategy fewest --python-version 3.11 --generate-hashes --no-header --quiet \
  --custom-compile-command deploy/lock.sh "${args[@]}" "${pass[@]}" -o "$out"
