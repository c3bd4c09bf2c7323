#!/usr/bin/env bash
# GPU check of the CUDA parts in one command (for a GPU host with CUDA, Eigen,
# yaml-cpp, libpng, GoogleTest and PyTorch's LibTorch, no package access):
# builds the GPU-side targets, runs the gpu-labelled tests and the TSDF
# benchmark. Logs go to OUT_DIR (build.log, tests.log, bench_tsdf.log).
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
  tandem_bench_tsdf tsdf_map_test -- -k 0 >> "$out/build.log" 2>&1
echo "build done at ${SECONDS}s (rc=$?)" | tee -a "$out/build.log"
for t in build-gpu/tests/cuda/cuda_utils_test build-gpu/tests/tsdf/tsdf_map_cuda_test build-gpu/tests/tsdf/tsdf_map_test; do
  [ -x "$t" ] && "$t" >> "$out/tests.log" 2>&1
  echo "$t rc=$?" | tee -a "$out/tests.log"
done
[ -x build-gpu/server/tsdf/tandem_bench_tsdf ] && \
  build-gpu/server/tsdf/tandem_bench_tsdf --frames "$frames" --no-open3d --threads 16 > "$out/bench_tsdf.log" 2>&1
echo "bench rc=$? at ${SECONDS}s" | tee -a "$out/bench_tsdf.log"
