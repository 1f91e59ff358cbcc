#!/usr/bin/env bash
# Runs the test suite (CPU only). Usage: scripts/test.sh [pytest args]
# One worker process per CPU core (pytest-xdist), each test file on one worker (its module fixtures
# are built once); every test uses one torch thread (tests/conftest.py). `-n 0` runs in this process.
# The 25 slowest tests are listed at the end (where the suite's time goes).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then bash scripts/setup.sh; fi
exec .venv/bin/python -m pytest -q -n auto --dist loadfile --durations=25 "$@"
