#!/usr/bin/env bash
# Run the whole test suite (unit, multi-process, namespace and browser tests)
# in the project's own virtual environment, created from deploy/requirements.lock
# when needed.
#   deploy/run_tests.sh [pytest args...]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
# shellcheck source=deploy/lib.sh
. deploy/lib.sh
ensure_venv
exec "$MAS_PY" -m pytest "$@"
