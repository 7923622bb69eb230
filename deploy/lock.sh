#!/usr/bin/env bash
# Regenerate deploy/requirements.lock: every dependency of pyproject.toml (with the
# test extra) and the build backend (deploy/lock.in), transitive ones included,
# pinned with the sha256 of every file PyPI serves for that version.
#   deploy/lock.sh                 # re-resolve: newest releases within the ranges
#   deploy/lock.sh --upgrade-package rerun-sdk   # uv's options pass through
# Maintainers only: it needs uv, which it installs (pinned) into .venv-tools.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
UV_VERSION=0.13.15
tools="$here/.venv-tools"
if [ ! -x "$tools/bin/uv" ] || [ "$("$tools/bin/uv" --version | awk '{print $2}')" != "$UV_VERSION" ]; then
  python3 -m venv "$tools"
  "$tools/bin/python" -m pip install -q "uv==$UV_VERSION"
fi
args=(--upgrade)
for a in "$@"; do case "$a" in --upgrade-package|--upgrade-package=*) args=();; esac; done
exec "$tools/bin/uv" pip compile pyproject.toml deploy/lock.in --extra test \
  --universal --fork-strategy fewest --python-version 3.11 --generate-hashes --no-header --quiet \
  --custom-compile-command deploy/lock.sh "${args[@]}" "$@" -o deploy/requirements.lock
