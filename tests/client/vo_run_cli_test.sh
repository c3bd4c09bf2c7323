#!/usr/bin/env bash
# tandem_vo_run as a user runs it: a rendered sequence in, the frame and
# keyframe trajectories out as TUM files, read back by tandem_eval (whose
# numbers match evo, tests/eval). Measured on seed 1, 90 frames: 90 frame
# poses, 10 keyframes, ATE (Sim(3)) 1.87 mm; the bound is 5 mm.
#   vo_run_cli_test.sh RENDER_EXE VO_RUN_EXE EVAL_EXE
set -euo pipefail
render=$1 vo=$2 eval=$3
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
"$render" --out "$dir/seq" --seed 1 --frames 90 --preset clean > /dev/null
"$vo" --dataset "$dir/seq" --out "$dir/traj.txt" --keyframes-out "$dir/kf.txt" > "$dir/vo.log" 2>&1 ||
  { cat "$dir/vo.log"; exit 1; }
# TUM: "timestamp tx ty tz qx qy qz qw" per line, comments start with #.
for f in traj.txt kf.txt; do
  awk '!/^#/ && NF != 8 { print FILENAME ":" FNR ": expected 8 columns, got " NF; bad = 1 } END { exit bad }' "$dir/$f"
done
frames=$(grep -vc '^#' "$dir/traj.txt")
keyframes=$(grep -vc '^#' "$dir/kf.txt")
echo "frame poses $frames, keyframe poses $keyframes"
[ "$frames" -ge 85 ] || { echo "too few frame poses: $frames of 90"; exit 1; }
[ "$keyframes" -ge 4 ] && [ "$keyframes" -lt "$frames" ] || { echo "implausible keyframe count $keyframes"; exit 1; }
"$eval" traj --ref "$dir/seq/groundtruth.txt" --est "$dir/traj.txt" > "$dir/ate.txt"
ate=$(awk '$1 == "ATE" && $2 == "rmse" { print $3 }' "$dir/ate.txt")
echo "ATE (Sim(3)) ${ate:-missing} m"
awk -v a="${ate:-1e9}" 'BEGIN { exit !(a + 0 < 0.005) }' || { cat "$dir/ate.txt"; echo "ATE over the 5 mm bound"; exit 1; }
"$eval" traj --ref "$dir/seq/groundtruth.txt" --est "$dir/kf.txt" > /dev/null
