#!/usr/bin/env bash
# Configures and builds perron (Release) in ./build.
set -euo pipefail
cd "$(dirname "$0")/.."
# ccache, when the machine has it, makes a rebuild from a fresh clone cheap; the base directory
# is this checkout, so that clones in different places share the cache.
launcher=()
if command -v ccache >/dev/null; then
  export CCACHE_BASEDIR="$PWD" CCACHE_NOHASHDIR=1
  launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
fi
cmake -S . -B build -DCMAKE_BUILD_TYPE=Release -DPYTHON_EXECUTABLE=/usr/bin/python3 "${launcher[@]}"
cmake --build build -j"$(nproc)"
