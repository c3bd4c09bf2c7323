#!/usr/bin/env bash
# Configures and builds the project into ${TANDEM_BUILD_DIR:-build}.
# Extra arguments go to cmake's configure step (e.g. -DTANDEM_CUDA=OFF).
set -euo pipefail
cd "$(dirname "$0")/.."
build=${TANDEM_BUILD_DIR:-build}
jobs=${TANDEM_JOBS:-$(nproc)}
gen=()
command -v ninja >/dev/null && gen=(-G Ninja)
if [ ! -f "$build/CMakeCache.txt" ]; then
  cmake -S . -B "$build" "${gen[@]}" -DCMAKE_BUILD_TYPE=Release "$@"
else
  # Re-running configure is cheap and repairs a build tree whose last
  # configure failed.
  cmake -S . -B "$build" "$@"
fi
cmake --build "$build" -j "$jobs"
