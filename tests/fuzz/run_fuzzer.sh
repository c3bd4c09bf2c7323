#!/usr/bin/env bash
# Builds the libFuzzer target over the server's message handlers with clang
# (ASan + libFuzzer instrumentation of the server libraries) and runs it.
#
#   tests/fuzz/run_fuzzer.sh [SECONDS] [BUILD_DIR]     # default 300 s, build-fuzz
#
# Needs clang-14 and libclang-rt-14-dev (deploy/install-deps.sh --fuzz).
# New inputs go to BUILD_DIR/fuzz-corpus (the committed seeds are read, never
# written); crashes, leaks and timeouts to BUILD_DIR/fuzz-artifacts. Replay
# one with: BUILD_DIR/tests/fuzz/tandem_message_fuzzer FILE
set -euo pipefail
seconds="${1:-300}"
build="${2:-build-fuzz}"
root="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$root"
if ! command -v clang++-14 > /dev/null; then
  echo "run_fuzzer.sh: clang++-14 is missing (deploy/install-deps.sh --fuzz)" >&2
  exit 1
fi
san="-fsanitize=fuzzer-no-link,address -fno-omit-frame-pointer"
if [ ! -f "$build/CMakeCache.txt" ]; then
  CC=clang-14 CXX=clang++-14 cmake -S . -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DTANDEM_FUZZ=ON \
    -DTANDEM_CUDA=OFF -DTANDEM_BUILD_CLIENT=OFF -DTANDEM_BUILD_BENCHMARKS=OFF -DTANDEM_WERROR=OFF \
    "-DCMAKE_CXX_FLAGS=$san" "-DCMAKE_C_FLAGS=$san"
fi
cmake --build "$build" --target tandem_message_fuzzer -j"$(nproc)"
mkdir -p "$build/fuzz-corpus" "$build/fuzz-artifacts"
# -rss_limit_mb: ASan's shadow memory on top of the server's; -timeout: a
# single input that takes this long is reported (a hang).
"$build/tests/fuzz/tandem_message_fuzzer" -max_total_time="$seconds" -timeout=10 -rss_limit_mb=4096 \
  -max_len=65536 -print_final_stats=1 -artifact_prefix="$build/fuzz-artifacts/" \
  "$build/fuzz-corpus" tests/fuzz/corpus/message
