#!/usr/bin/env bash
# GPU check of the mapping service in one command (< 9 minutes on a 16-core
# H100 host with CUDA, LibTorch, Eigen, yaml-cpp, libpng, libjpeg and
# GoogleTest but no OpenCV or Ceres): builds the server, the service tests and
# tandem_bench_server with TANDEM_BUILD_CLIENT=OFF and CUDA, runs the service
# tests (mvs_session_test asked for CUDA MVS and the CUDA map), then the
# server benchmark: 1, 2, 4 and 8 sessions at once against one server with
# the TSDF and CVA-MVSNet on CUDA, ground-truth poses, a 120-frame seed-1
# sequence rendered in process.
#
#   deploy/gpu-service-check.sh OUT_DIR
#
# On the GPU host the gRPC / Draco / DDS packages come from the bundle that
# ../shared/device/prepare-carry.sh writes to .device/ (carry ".device");
# without it the system's packages are used (as on a development machine).
#
# Environment: TANDEM_GPU_SERVICE_BUILD (build folder, default build-gpusvc),
# TANDEM_GPU_SERVICE_BUDGET_S (whole script, default 530), TANDEM_GPU_SERVICE_JOBS
# (build jobs, default nproc), TANDEM_GPU_SERVICE_SESSIONS (default 1,2,4,8),
# TANDEM_GPU_SERVICE_DEVICE (bench map and MVS device, default cuda),
# TANDEM_GPU_SERVICE_WORKERS (the bench's --workers: scheduler threads; default: the server's),
# TANDEM_GPU_SERVICE_BUILD_ONLY=1 (configure and build, then stop),
# TANDEM_GPU_SERVICE_DEVICE_ENV (default deploy/device-env.sh, which sources .device/env.sh
# and mends two paths of the bundle; without .device the step is skipped).
#
# OUT_DIR gets summary.txt (under a page), build.log, tests.log, bench.log
# (the benchmark's tables, stdout), bench_progress.log (its stderr) and, when
# every count kept real time and time is left, bench_more.log (twice the
# largest count): at most six files.
set -uo pipefail
cd "$(dirname "$0")/.."
out=${1:?usage: deploy/gpu-service-check.sh OUT_DIR}
mkdir -p "$out" && out=$(cd "$out" && pwd)
build=${TANDEM_GPU_SERVICE_BUILD:-build-gpusvc}
budget=${TANDEM_GPU_SERVICE_BUDGET_S:-530}
jobs=${TANDEM_GPU_SERVICE_JOBS:-$(nproc)}
sessions=${TANDEM_GPU_SERVICE_SESSIONS:-1,2,4,8}
device=${TANDEM_GPU_SERVICE_DEVICE:-cuda}
workers_arg=()
[ -n "${TANDEM_GPU_SERVICE_WORKERS:-}" ] && workers_arg=(--workers "$TANDEM_GPU_SERVICE_WORKERS")
SECONDS=0
summary="$out/summary.txt"
: > "$summary"
note() { echo "[gpu-service-check ${SECONDS}s] $*" | tee -a "$summary"; }

if command -v nvidia-smi > /dev/null; then
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>&1 | head -2 | tee -a "$summary"
else
  note "no nvidia-smi on this machine"
fi

# ---- configure + build ---------------------------------------------------------
TANDEM_DEVICE_CMAKE_ARGS=${TANDEM_DEVICE_CMAKE_ARGS:-}
device_env=${TANDEM_GPU_SERVICE_DEVICE_ENV:-deploy/device-env.sh}
[ -f .device/env.sh ] || [ -n "${TANDEM_GPU_SERVICE_DEVICE_ENV:-}" ] || device_env=.device/env.sh
if [ -f "$device_env" ]; then
  # shellcheck disable=SC1090
  source "$device_env"
  note "packages from $(dirname "$device_env")/ (TANDEM_DEPS=$TANDEM_DEPS)"
else
  note "$device_env absent: using this machine's packages (on a GPU host without them: run" \
       "../shared/device/prepare-carry.sh here first and carry .device)"
  torch_prefix=$(python3 -c 'import torch;print(torch.utils.cmake_prefix_path)' 2>/dev/null || true)
  [ -n "$torch_prefix" ] && TANDEM_DEVICE_CMAKE_ARGS="-DCMAKE_PREFIX_PATH=$torch_prefix"
fi
# PyTorch's Torch config names protobuf::libprotobuf, which the scratch
# projects of server/mvs's three API checks cannot import: give their answers
# (as server/mvs/tools/gpu_check.sh does; they only matter for a CUDA LibTorch).
torch_checks="-DTANDEM_TORCH_HAS_CUDA_STREAMS=1 -DTANDEM_TORCH_HAS_MEMORY_STATS=1 -DTANDEM_TORCH_HAS_CUDA_GRAPHS=1"
targets=(tandem_server_cli tandem_bench_server mapping_server_test server_process_test server_security_test
         mvs_session_test scheduler_test mesh_codec_test placement_test server_placement_test)
note "configure + build $build (-j $jobs): ${targets[*]}"
# shellcheck disable=SC2086
{ cmake -S . -B "$build" -G Ninja $TANDEM_DEVICE_CMAKE_ARGS -DTANDEM_BUILD_CLIENT=OFF -DTANDEM_CUDA=ON \
    -DCMAKE_BUILD_TYPE=Release -DTANDEM_WERROR=OFF $torch_checks &&
  cmake --build "$build" -j "$jobs" --target "${targets[@]}" -- -k 0; } > "$out/build.log" 2>&1
rc=$?
grep -E "^-- (TANDEM: CUDA|server/mvs: LibTorch|TANDEM: client)" "$out/build.log" | tee -a "$summary"
note "build rc=$rc"
if [ $rc -ne 0 ]; then
  grep -E "error|FAILED" "$out/build.log" | head -20 | tee -a "$summary"
fi
if [ "${TANDEM_GPU_SERVICE_BUILD_ONLY:-0}" = 1 ]; then note "done (build only)"; exit $rc; fi

# ---- service tests ---------------------------------------------------------------
# mvs_session_test reads TANDEM_TEST_MVS_DEVICE (CUDA MVS + CUDA map with the
# default GPU weights, server/mvs/weights/cva_mvsnet_gpu640x480_seed1_step3000.safetensors).
log="$out/tests.log"
: > "$log"
for t in scheduler_test mesh_codec_test placement_test mapping_server_test server_security_test server_process_test \
         server_placement_test mvs_session_test; do
  exe=$(find "$build/tests" -name "$t" -type f -perm -u+x 2>/dev/null | head -1)
  if [ -z "$exe" ]; then
    note "$t: not built"
    continue
  fi
  # Each test gets what is left after the benchmark's reserve (180 s), at most 150 s.
  limit=$((budget - SECONDS - 180))
  [ $limit -gt 150 ] && limit=150
  if [ $limit -lt 20 ]; then
    note "$t: skipped, the benchmark's time is reached"
    continue
  fi
  echo "==== $t" >> "$log"
  TANDEM_TEST_MVS_DEVICE=$device timeout "$limit" "$exe" >> "$log" 2>&1
  rc=$?
  [ $rc = 124 ] && echo "$t: timed out after ${limit}s" >> "$log"
  counts=$(sed -n "/^==== $t\$/,\$p" "$log" | grep -E '^\[  (PASSED|FAILED|SKIPPED) {1,2}\] [0-9]+ tests?' |
           sed 's/, listed below://' | tr '\n' ' ')
  note "$t rc=$rc $counts"
done
grep -E "^\[  (FAILED|SKIPPED) {1,2}\] [A-Za-z_0-9]+\.[A-Za-z_0-9]+\$" "$log" | sort -u | head -12 | tee -a "$summary"
grep -E "ray-cast depth: .* pixels|mvs_session_test: MVS device" "$log" | head -3 | tee -a "$summary"
grep -q "mvs_session_test: MVS device" "$log" ||
  note "mvs_session_test did not say its device: a version without TANDEM_TEST_MVS_DEVICE runs on the CPU"

# ---- the server benchmark ----------------------------------------------------------
bench=$build/client/apps/tandem_bench_server
left=$((budget - SECONDS - 20))
if [ ! -x "$bench" ]; then
  note "tandem_bench_server not built"
elif [ $left -lt 60 ]; then
  note "no time left for the benchmark (${left}s)"
else
  note "bench: --sessions $sessions on $device ${workers_arg[*]} (timeout ${left}s)"
  timeout "$left" "$bench" --seed 1 --frames 120 --fps 10 --keyframe-every 4 --sessions "$sessions" \
    --map-device "$device" --mvs-device "$device" "${workers_arg[@]}" > "$out/bench.log" 2> "$out/bench_progress.log"
  rc=$?
  note "bench rc=$rc$([ $rc = 124 ] && echo ' (timed out: the tables of the counts that finished are in bench.log)')"
  {
    sed -n '1,2p' "$out/bench.log"
    # The per-stage table of one session and of the most sessions that finished.
    awk '/^-- [0-9]+ session/{n++} n==1' "$out/bench.log" | sed -n '/^-- /,/  latency p50/p'
    last=$(grep -c "^-- [0-9]* session" "$out/bench.log")
    [ "$last" -gt 1 ] && awk -v k="$last" '/^-- [0-9]+ session/{n++} n==k' "$out/bench.log" | sed -n '/^-- /,/  latency p50/p'
    sed -n '/^ *sessions  *fed fps/,$p' "$out/bench.log"
    grep -iE "error|fail" "$out/bench_progress.log" | head -5
  } | tee -a "$summary"
  # All counts kept real time: try twice the largest while time is left.
  largest=${sessions##*,}
  kept=$(sed -n 's/^sessions kept in real time: \([0-9]*\)$/\1/p' "$out/bench.log")
  left=$((budget - SECONDS - 20))
  if [ "${kept:-0}" = "$largest" ] && [ $left -ge 150 ]; then
    note "bench: all kept real time; --sessions $((2 * largest)) (timeout ${left}s)"
    timeout "$left" "$bench" --seed 1 --frames 120 --fps 10 --keyframe-every 4 --sessions $((2 * largest)) \
      --map-device "$device" --mvs-device "$device" "${workers_arg[@]}" > "$out/bench_more.log" 2>> "$out/bench_progress.log"
    note "bench rc=$?"
    sed -n '/^-- /,/  latency p50/p;/^ *sessions  *fused/,+1p' "$out/bench_more.log" | tee -a "$summary"
  fi
fi
note "done"
