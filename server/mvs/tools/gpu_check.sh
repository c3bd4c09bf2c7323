#!/usr/bin/env bash
# GPU check of server/mvs in one command (< 9 minutes on an H100): builds
# the mvs targets and tests against PyTorch's LibTorch, runs the mvs tests on
# the GPU, runs tandem_bench_mvs (640x480, 7 views, the authors' CUDA
# TorchScript module timed in the same run), evaluates weights on held-out
# windows next to the authors' module (tandem_mvs_eval, 640x480), then
# (unless skipped) trains on the GPU for the rest of the time budget,
# checkpointing into CHECKPOINT_DIR (the training documented in
# server/mvs/README.md; run the script again with the same folder to
# continue it).
#
#   server/mvs/tools/gpu_check.sh OUT_DIR [CHECKPOINT_DIR] [BUDGET_S]
#
# Environment:
#   TANDEM_MVS_TRAIN=0        skip the training step (the lead trains separately)
#   TANDEM_MVS_WEIGHTS="A B"  weight files to evaluate (default: every
#                             server/mvs/weights/*.safetensors, plus
#                             CHECKPOINT_DIR/weights.safetensors if present)
#   TANDEM_MVS_EVAL_WINDOWS=N held-out windows of the evaluation (default 8)
#
# OUT_DIR gets build.log, run.log (tests, benchmark, evaluation, training in
# that order) and summary.txt (the lines that matter); CHECKPOINT_DIR
# (default OUT_DIR/checkpoints, created only when training) gets
# checkpoint.safetensors and weights.safetensors: five files in all, each
# well under 16 MiB. BUDGET_S (default 540) bounds the whole script: the
# benchmark and the evaluation get time limits, training what they leave,
# less a margin.
#
# The authors' modules live in ../shared/data, which does not travel to the
# GPU host: copy them into the checkout first (ignored by git),
#   mkdir -p .mvs-shared/reference_cva_mvsnet
#   cp ../shared/data/reference_cva_mvsnet/*.pt .mvs-shared/reference_cva_mvsnet/
#   grep -qx /.mvs-shared/ .git/info/exclude || echo /.mvs-shared/ >> .git/info/exclude
# and carry ".mvs-shared"; without them the reference tests skip and the
# benchmark runs without the reference module and with random weights.
set -uo pipefail
cd "$(dirname "$0")/../../.."
out=${1:?usage: gpu_check.sh OUT_DIR [CHECKPOINT_DIR] [BUDGET_S]}
checkpoints=${2:-$out/checkpoints}
budget=${3:-540}
train=${TANDEM_MVS_TRAIN:-1}
mkdir -p "$out"
SECONDS=0
summary="$out/summary.txt"
: > "$summary"
note() { echo "[gpu_check ${SECONDS}s] $*" | tee -a "$summary"; }

if [ -z "${TANDEM_SHARED_DATA:-}" ]; then
  if [ -d .mvs-shared ]; then export TANDEM_SHARED_DATA=$PWD/.mvs-shared
  elif [ -d ../shared/data ]; then export TANDEM_SHARED_DATA=$(cd ../shared/data && pwd)
  fi
fi
reference=${TANDEM_SHARED_DATA:-/nonexistent}/reference_cva_mvsnet/tandem_cva_mvsnet_640x480_7views.pt
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>&1 | tee -a "$summary"

# ---- build -------------------------------------------------------------------
build=build-mvs-gpu
if [ -f .device/env.sh ]; then
  # shellcheck disable=SC1091
  source .device/env.sh
  cmake_args="$TANDEM_DEVICE_CMAKE_ARGS -DTANDEM_TORCH_HAS_CUDA_STREAMS=1 -DTANDEM_TORCH_HAS_MEMORY_STATS=1 -DTANDEM_TORCH_HAS_CUDA_GRAPHS=1"
else
  # PyTorch 2.11's Torch config names protobuf::libprotobuf in its targets,
  # which check_cxx_source_compiles' scratch project cannot import: give the
  # three API checks' answers (streams and statistics checked on an H100 with
  # 2.11; CUDAGraph's capture_begin/capture_end/replay exist since 1.10).
  cmake_args="-DCMAKE_PREFIX_PATH=$(python3 -c 'import torch;print(torch.utils.cmake_prefix_path)') \
    -DTANDEM_TORCH_HAS_CUDA_STREAMS=1 -DTANDEM_TORCH_HAS_MEMORY_STATS=1 -DTANDEM_TORCH_HAS_CUDA_GRAPHS=1"
fi
note "configure + build ($build, $(nproc) jobs)"
# shellcheck disable=SC2086
{ cmake -S . -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=Release -DTANDEM_BUILD_CLIENT=OFF -DTANDEM_BUILD_SERVICE=OFF \
    -DTANDEM_CUDA=OFF -DTANDEM_WERROR=OFF $cmake_args &&
  ninja -C "$build" -j"$(nproc)" tandem_mvs_test tandem_mvs_train tandem_bench_mvs tandem_mvs_eval; } > "$out/build.log" 2>&1
rc=$?
grep -E "server/mvs: LibTorch" "$out/build.log" | tee -a "$summary"
note "build rc=$rc"
if [ $rc -ne 0 ]; then tail -40 "$out/build.log"; exit $rc; fi

# ---- tests ---------------------------------------------------------------------
note "mvs tests"
log="$out/run.log"
echo "==== tests" > "$log"
"$build/tests/mvs/tandem_mvs_test" >> "$log" 2>&1
rc=$?
section() { sed -n "/^==== $1/,/^==== /p" "$log"; }
note "tests rc=$rc: $(section tests | grep -E '^\[  (PASSED|FAILED|SKIPPED) {1,2}\]' | head -3 | tr '\n' ' ')"
section tests | grep -E "FAILED|SKIPPED \] Mvs|fp16|fp32: CUDA graphs|peak|CUDA training|largest stored" | head -24 | tee -a "$summary"

# ---- benchmark -----------------------------------------------------------------
note "benchmark"
bench_args=(--device cuda --width 640 --height 480 --views 7)
[ -f "$reference" ] && bench_args+=(--reference "$reference")
echo "==== benchmark" >> "$log"
# What later steps need: the evaluation ~60 s, training (unless skipped) >= 1 minute.
reserve_bench=$([ "$train" = 0 ] && echo 80 || echo 200)
reserve_eval=$([ "$train" = 0 ] && echo 10 || echo 90)
timeout $((budget - SECONDS - reserve_bench > 60 ? budget - SECONDS - reserve_bench : 60)) \
  "$build/server/mvs/tandem_bench_mvs" "${bench_args[@]}" >> "$log" 2>&1
rc=$?
note "bench rc=$rc"
section benchmark | sed -n '/^tandem_bench_mvs/p;/measured project/p;/^engine/,$p' | grep -v "^==== " | tee -a "$summary"

# ---- held-out accuracy ------------------------------------------------------------
weights=${TANDEM_MVS_WEIGHTS:-$(ls server/mvs/weights/*.safetensors 2>/dev/null | tr '\n' ' ')}
[ -z "${TANDEM_MVS_WEIGHTS:-}" ] && [ -f "$checkpoints/weights.safetensors" ] && weights="$weights $checkpoints/weights.safetensors"
eval_args=(--device cuda --width 640 --height 480 --views 7 --validation-seed 1000001
           --windows "${TANDEM_MVS_EVAL_WINDOWS:-8}" --fp16)
for w in $weights; do eval_args+=(--weights "$w"); done
[ -f "$reference" ] && eval_args+=(--reference "$reference")
note "held-out accuracy: ${eval_args[*]}"
echo "==== eval" >> "$log"
timeout $((budget - SECONDS - reserve_eval > 60 ? budget - SECONDS - reserve_eval : 60)) \
  "$build/server/mvs/tandem_mvs_eval" "${eval_args[@]}" >> "$log" 2>&1
rc=$?
note "eval rc=$rc"
section eval | sed -n '/^tandem_mvs_eval/p;/^engine/,$p' | grep -v "^==== " | tee -a "$summary"

# ---- training ------------------------------------------------------------------
if [ "$train" = 0 ]; then
  note "training skipped (TANDEM_MVS_TRAIN=0)"
  note "done"
  exit 0
fi
mkdir -p "$checkpoints"
minutes=$(python3 -c "print(max(0.5, ($budget - $SECONDS - 75) / 60.0))")
note "training for ${minutes} min into $checkpoints"
echo "==== training" >> "$log"
"$build/server/mvs/tandem_mvs_train" --checkpoint-dir "$checkpoints" --device cuda \
  --width 640 --height 480 --views 7 --steps 60000 --data-seed 1 --validation-seed 1000001 \
  --validation-windows 4 --log-every 20 --validate-every 500 --checkpoint-every 250 \
  --max-minutes "$minutes" >> "$log" 2>&1
rc=$?
note "train rc=$rc"
section training | grep -E "^tandem_mvs_train|^validation|complete|reached|rror" | tee -a "$summary"
section training | grep -E "^step" | sed -n '1p;$p' | tee -a "$summary"
ls -la "$checkpoints" | tee -a "$summary"
note "done"
