#!/usr/bin/env bash
# Install sb3_invariant_mbrl (editable) into ./.venv, or into the active virtualenv if there is one.
#   EXTRAS=tests bash scripts/install.sh     # also the test dependencies
#   LOCKED=1 bash scripts/install.sh         # the exact library set the benchmark tables were made with
#                                            # (requirements/lock.txt, test extras included; CPU torch)
# torch: left alone if already installed. Otherwise TORCH_REQUIREMENT wins if set; on a machine with an
# NVIDIA GPU pip picks torch freely; on one without, we ask for torch==2.13.0, whose CPU build these
# project machines hold locally (elsewhere set TORCH_REQUIREMENT, e.g. to a CPU wheel of your choice).
set -euo pipefail
cd "$(dirname "$0")/.."

if [ -n "${VIRTUAL_ENV:-}" ]; then
  PY=python
else
  [ -x .venv/bin/python ] || python3 -m venv .venv
  PY=.venv/bin/python
fi

if ! "$PY" -c "import torch" >/dev/null 2>&1; then
  if [ -n "${TORCH_REQUIREMENT:-}" ]; then
    torch_req="$TORCH_REQUIREMENT"
  elif command -v nvidia-smi >/dev/null 2>&1; then
    torch_req="torch>=2.3,<3"
  else
    torch_req="torch==2.13.0"
  fi
  echo "installing $torch_req"
  "$PY" -m pip install -q --disable-pip-version-check "$torch_req"
fi

if [ -n "${LOCKED:-}" ]; then
  # every distribution at the version the lock names, then this package on top without resolving again
  "$PY" -m pip install -q --disable-pip-version-check -r requirements/lock.txt
  "$PY" -m pip install -q --disable-pip-version-check --no-deps -e .
else
  "$PY" -m pip install -q --disable-pip-version-check -e ".${EXTRAS:+[$EXTRAS]}"
fi
echo "installed sb3_invariant_mbrl into $("$PY" -c 'import sys; print(sys.prefix)')"
