#!/usr/bin/env bash
# The project's lock, made from pyproject.toml by uv (the version pinned in [tool.uv]):
#   uv.lock                    every runtime and development dependency: exact versions, hashes
#   deploy/requirements.txt    its runtime part, for the Docker image (uv export)
#
#   scripts/lock.sh             after a change to pyproject.toml: resolve what changed, keep the rest
#   scripts/lock.sh --upgrade   every package to its newest release that pyproject.toml allows
#   scripts/lock.sh --check     exit 1, with one line naming the fix, if either file does not
#                               match pyproject.toml (CI runs this)
#
# An upgrade is a commit like any other: run it, then the tests, then commit both files.
# Environment: UV (default .venv/bin/uv, then uv on PATH).
set -euo pipefail
cd "$(dirname "$0")/.."

UV="${UV:-}"
if [ -z "$UV" ]; then
  if [ -x .venv/bin/uv ]; then UV=.venv/bin/uv; else UV=uv; fi
fi
export_runtime() {
  "$UV" export --quiet --frozen --no-dev --no-emit-project --format requirements.txt "$@"
}

case "${1:-}" in
  --check)
    if ! "$UV" lock --check --quiet 2>/dev/null; then
      echo "uv.lock does not match pyproject.toml: run scripts/lock.sh and commit uv.lock" >&2
      exit 1
    fi
    exported="$(mktemp)"
    trap 'rm -f "$exported"' EXIT
    export_runtime --output-file "$exported" >/dev/null
    # from line 3 on: the first two are uv's header, which names the output file
    if ! cmp -s <(tail -n +3 "$exported") <(tail -n +3 deploy/requirements.txt); then
      echo "deploy/requirements.txt does not match uv.lock: run scripts/lock.sh and commit it" >&2
      exit 1
    fi
    echo "lock: uv.lock and deploy/requirements.txt match pyproject.toml"
    ;;
  --upgrade | "")
    "$UV" lock ${1:+--upgrade}
    export_runtime --output-file deploy/requirements.txt
    echo "lock: wrote uv.lock and deploy/requirements.txt; run the tests, then commit both"
    ;;
  *)
    echo "usage: scripts/lock.sh [--upgrade | --check]" >&2
    exit 2
    ;;
esac
