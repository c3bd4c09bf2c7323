#!/usr/bin/env bash
# The VO accuracy table of issue #5: ATE (Sim(3)) over N runs per sequence
# (mean, spread, failures counted as failures) on rendered sequences (seeds
# 1-5, clean and photometric presets, plus a low-texture room: no objects)
# and the tracker-only motion on the static EuRoC frames.
#
#   client/apps/vo_accuracy_table.sh [BUILD_DIR] [WORK_DIR]
#
# Env: RUNS (default 5), FRAMES (300), RUN_MODE (threaded | real-time |
# offline; default threaded: tracker and BA on their own threads, the tracker
# never waits for the BA, no frame dropped, so runs differ through thread
# timing; real-time adds 30 Hz input with frame drops, which on a machine
# busy with other work measures the machine; offline runs are repeatable and
# their runs identical), SEEDS ("1 2 3 4 5"), LOWTEX_SEEDS ("1").
# Sequences are rendered into WORK_DIR (default /tmp/tandem_vo_accuracy) once.
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
build="${1:-$root/build}"
work="${2:-/tmp/tandem_vo_accuracy}"
runs="${RUNS:-5}"
frames="${FRAMES:-300}"
run_mode="${RUN_MODE:-threaded}"
seeds="${SEEDS:-1 2 3 4 5}"
lowtex_seeds="${LOWTEX_SEEDS:-1}"
render="$build/common/render/tandem_render_sequence"
bench="$build/client/apps/tandem_bench_vo"
for exe in "$render" "$bench"; do
  [[ -x "$exe" ]] || { echo "error: $exe not built (cmake --build $build --target $(basename "$exe"))" >&2; exit 1; }
done
mkdir -p "$work"
sed -e 's/^  min_objects: .*/  min_objects: 0/' -e 's/^  max_objects: .*/  max_objects: 0/' \
  "$root/configs/render/default.yaml" > "$work/lowtex.yaml"

render_once() {  # dir seed preset [config]
  [[ -f "$1/groundtruth.txt" ]] && return 0
  "$render" --out "$1" --seed "$2" --frames "$frames" --preset "$3" ${4:+--config "$4"} > "$1.render.log" 2>&1 ||
    { echo "error: rendering $1 failed (see $1.render.log)" >&2; exit 1; }
}

clean=() photometric=() lowtex=()
for s in $seeds; do
  render_once "$work/clean_$s" "$s" clean; clean+=(--dataset "$work/clean_$s")
  render_once "$work/photometric_$s" "$s" photometric; photometric+=(--dataset "$work/photometric_$s")
done
for s in $lowtex_seeds; do
  render_once "$work/lowtex_$s" "$s" clean "$work/lowtex.yaml"; lowtex+=(--dataset "$work/lowtex_$s")
done

echo "# VO accuracy: $runs runs per sequence, $frames frames, run mode $run_mode ($(nproc) cores, load $(cut -d' ' -f1-3 /proc/loadavg))"
common=(--mode accuracy --runs "$runs" --frames "$frames" --run-mode "$run_mode")
"$bench" "${clean[@]}" "${lowtex[@]}" "${common[@]}" --config "$root/configs/client/vo.yaml"
"$bench" "${photometric[@]}" "${common[@]}" --config "$root/configs/client/vo_synthetic_photometric.yaml" | tail -n +3
euroc="${TANDEM_SHARED_DATA:-$root/../shared/data}/euroc_v101_static30"
if [[ -d "$euroc" ]]; then
  "$bench" --dataset "$euroc" "${common[@]}" | tail -n +3
else
  echo "(static EuRoC frames not found at $euroc: skipped)"
fi
