#!/usr/bin/env bash
# Set up, then run the whole test suite (exits non-zero on any failure, and when no test runs), in parallel
# on every core (pytest-xdist; tests sharing a module fixture stay in one worker: tests/conftest.py).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
exec .venv/bin/python -m pytest -q -n auto --dist loadgroup "$@"
