#!/usr/bin/env bash
# GPU check of the CUDA parts in one command (for a GPU host with CUDA, Eigen,
# yaml-cpp, libpng, GoogleTest and PyTorch's LibTorch, no package access):
# builds the GPU-side targets, runs the CUDA tests (the CUDA TSDF map against
# the CPU one), the CPU TSDF tests and the TSDF benchmark (CPU and CUDA
# maps side by side, with the CPU-vs-CUDA ray-cast cross-check). Logs go to
# OUT_DIR (build.log, tests.log, bench_tsdf.log) and summary.txt.
#
#   deploy/gpu-check.sh OUT_DIR [BENCH_FRAMES]
set -uo pipefail
cd "$(dirname "$0")/.."
out=${1:?usage: gpu-check.sh OUT_DIR [BENCH_FRAMES]}
frames=${2:-60}
mkdir -p "$out"
SECONDS=0
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$out/gpu.txt" 2>&1
cmake -S . -B build-gpu -G Ninja -DCMAKE_BUILD_TYPE=Release -DTANDEM_BUILD_CLIENT=OFF -DTANDEM_BUILD_SERVICE=OFF \
  -DTANDEM_CUDA=ON -DTANDEM_WERROR=OFF -DCMAKE_CUDA_ARCHITECTURES=90 -DCMAKE_DISABLE_FIND_PACKAGE_Torch=TRUE \
  > "$out/build.log" 2>&1
cmake --build build-gpu -j "$(nproc)" --target tandem_tsdf_cuda tsdf_map_cuda_test cuda_utils_test \
  tandem_bench_tsdf tsdf_map_test block_hash_test tsdf_synthetic_test -- -k 0 >> "$out/build.log" 2>&1
echo "build done at ${SECONDS}s (rc=$?)" | tee -a "$out/build.log"
for t in build-gpu/tests/cuda/cuda_utils_test build-gpu/tests/tsdf/tsdf_map_cuda_test build-gpu/tests/tsdf/tsdf_map_test \
         build-gpu/tests/tsdf/block_hash_test build-gpu/tests/tsdf/tsdf_synthetic_test; do
  if [ -x "$t" ]; then
    "$t" >> "$out/tests.log" 2>&1
    echo "$t rc=$?" | tee -a "$out/tests.log"
  else
    echo "$t not built" | tee -a "$out/tests.log"
  fi
done
[ -x build-gpu/server/tsdf/tandem_bench_tsdf ] && \
  build-gpu/server/tsdf/tandem_bench_tsdf --frames "$frames" --no-open3d --threads 16 > "$out/bench_tsdf.log" 2>&1
echo "bench rc=$? at ${SECONDS}s" | tee -a "$out/bench_tsdf.log"
{
  grep -E "rc=|not built" "$out/tests.log"
  grep -E "FAILED|SKIPPED \]" "$out/tests.log" | sort | uniq -c
  sed -n '/^per-frame times/,/^cross-check/p' "$out/bench_tsdf.log"
  grep -E "vs ours-cuda|vs rendered" "$out/bench_tsdf.log"
} > "$out/summary.txt" 2>&1
echo "all done at ${SECONDS}s"
