#!/usr/bin/env bash
# Install, then train SACSVG on Pendulum-v1 for a few minutes: prints the return before and after,
# writes TensorBoard logs and the saved model under runs/. Extra arguments go to the demo (see --help).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
PY=python
[ -n "${VIRTUAL_ENV:-}" ] || PY=.venv/bin/python
exec "$PY" -m sb3_invariant_mbrl.demo "$@"
