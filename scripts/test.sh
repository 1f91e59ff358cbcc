#!/usr/bin/env bash
# Runs the test suite (CPU only). Usage: scripts/test.sh [pytest args]
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then bash scripts/setup.sh; fi
exec .venv/bin/python -m pytest -q "$@"
