#!/usr/bin/env bash
# Create .venv and install cabletrack into it (editable), with the test tools for "test".
# Installs only when pyproject.toml changed since this venv's last install of the same kind.
# Usage: scripts/setup.sh [test]
set -euo pipefail
cd "$(dirname "$0")/.."
kind=$([ "${1:-}" = "test" ] && echo test || echo run)
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
installed() { [ -f ".venv/.installed-$1" ] && [ "$(cat ".venv/.installed-$1")" = "$want" ]; }
# A test install holds everything a run install does.
if installed "$kind" || { [ "$kind" = run ] && installed test; }; then
    exit 0
fi
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/python -m pip install --quiet --upgrade pip
if [ "$kind" = test ]; then
    .venv/bin/python -m pip install --quiet -e ".[test,vehicle,cluster]"
else
    .venv/bin/python -m pip install --quiet -e .
fi
# Compile the detector's kernels into numba's disk cache now (about 20 s, once), rather than
# in the first server or test that runs them. The old cache goes first: numba checks a cached
# kernel against its source file only, so entries made under another package layout (the
# kernels were once the top-level 'detector') would load and fail to import.
find detector -name '*.nb[ci]' -delete
.venv/bin/python -c "from cabletrack import Detector; Detector().warmup()"
echo "$want" > ".venv/.installed-$kind"
