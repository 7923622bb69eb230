#!/usr/bin/env bash
# Run the whole test suite (unit, multi-process, namespace and browser tests)
# in the project's own virtual environment, creating it when needed.
#   deploy/run_tests.sh [pytest args...]
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
if [ -f deploy/lib.sh ]; then
  # shellcheck source=deploy/lib.sh
  . deploy/lib.sh
  ensure_venv
else
  py="${PYTHON:-python3}"
  [ -x .venv/bin/python ] || "$py" -m venv .venv
  if [ ! -f .venv/.installed ] || [ pyproject.toml -nt .venv/.installed ]; then
    .venv/bin/python -m pip install -q --upgrade pip
    .venv/bin/python -m pip install -q -e ".[test]"
    touch .venv/.installed
  fi
fi
exec .venv/bin/python -m pytest "$@"
