#!/usr/bin/env bash
# Install the project into ./.venv and run the test suite (what CI runs).
source "$(dirname "$0")/_python.sh"
.venv/bin/ruff check lerobot_vital lerobot_policy_vital tests benchmarks examples
set +e
.venv/bin/python -m pytest -q "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
  echo "error: pytest collected no tests" >&2
  exit 1
fi
exit "$rc"
