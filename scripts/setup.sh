#!/usr/bin/env bash
# Create .venv and install cabletrack into it. Usage: scripts/setup.sh [test]
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/python -m pip install --quiet --upgrade pip
if [ "${1:-}" = "test" ]; then
    .venv/bin/python -m pip install --quiet -e ".[test]"
else
    .venv/bin/python -m pip install --quiet -e .
fi
# Compile the detector's kernels into numba's disk cache now (about 20 s, once), rather than
# in the first server or test that runs them.
.venv/bin/python -c "from detector import Detector; Detector().warmup()"
