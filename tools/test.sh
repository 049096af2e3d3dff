#!/usr/bin/env bash
# Run radiomap's test suite (installs first if needed; see tools/setup.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup.sh
export MPLBACKEND=Agg
exec .venv/bin/python -m pytest -p no:cacheprovider "$@"
