#!/usr/bin/env bash
# Install what the tests need, then run the whole test suite (a few minutes on 2 CPU cores).
set -euo pipefail
cd "$(dirname "$0")/.."
EXTRAS=tests bash scripts/install.sh
PY=python
[ -n "${VIRTUAL_ENV:-}" ] || PY=.venv/bin/python
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
# lint and format first (pyproject.toml), so that CI fails on a lint error before the tests run
"$PY" -m ruff check .
"$PY" -m ruff format --check .
exec "$PY" -m pytest -x -q tests "$@"
