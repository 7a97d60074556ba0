#!/usr/bin/env bash
# Installs, builds and runs the paper's case study: writes perron-out/ (CSV, JSON, figures).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh
bash scripts/build.sh
./build/perron simulate "$@"
