#!/usr/bin/env bash
# Set up from scratch and run the live app on a bundled sample clip. Extra arguments go to `cabletrack serve`.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
exec .venv/bin/cabletrack serve "$@"
