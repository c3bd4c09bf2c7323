#!/usr/bin/env bash
# The main job, set-up included: installs the Debian packages, builds, and
# runs the pipeline on the embedded default sequence (rendered by the
# project's own renderer from a fixed seed), writing the outputs to
# ${TANDEM_DEMO_OUT:-out/demo}: the sequence, the trajectory, the fused mesh,
# evaluation JSON and report.md.
#
# Stages that exist today: synthetic rendering -> TSDF fusion of the
# sequence's depth at its poses (CPU) -> ray-cast -> mesh and depth
# evaluation. Not yet: the client's visual odometry (so the poses are the
# ground truth), CVA-MVSNet depth (so the fused depth is the rendered one),
# and the client/server split. The report says so too.
#
# Environment: TANDEM_DEMO_FRAMES (default 300), TANDEM_DEMO_SEED (1).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "$(id -u)" -eq 0 ]; then
  deploy/install-deps.sh
else
  echo "run-demo.sh: not root, assuming the packages of deploy/install-deps.sh are installed"
fi
deploy/build.sh
build=${TANDEM_BUILD_DIR:-build}
out=${TANDEM_DEMO_OUT:-out/demo}
frames=${TANDEM_DEMO_FRAMES:-300}
seed=${TANDEM_DEMO_SEED:-1}
rm -rf "$out"
mkdir -p "$out"
log() { echo; echo "== $*"; }

log "[1/4] rendering the default sequence ($frames frames, seed $seed)"
"$build/common/render/tandem_render_sequence" --out "$out/sequence" --seed "$seed" --frames "$frames" \
  --config configs/render/default.yaml
cp "$out/sequence/groundtruth.txt" "$out/trajectory.txt"

log "[2/4] fusing depth into the TSDF (CPU) and ray-casting it back"
"$build/server/tsdf/tandem_fuse" --sequence "$out/sequence" --out "$out/fusion" \
  --config configs/server/tsdf.yaml --raycast-every 10 | tee "$out/fusion.log"
cp "$out/fusion/mesh.ply" "$out/mesh.ply"

log "[3/4] mesh accuracy and completion against the ground-truth mesh"
"$build/common/eval/tandem_eval" mesh --gt "$out/sequence/mesh.ply" --pred "$out/mesh.ply" \
  --sequence "$out/sequence" --json "$out/mesh_eval.json" | tee "$out/mesh_eval.txt"

log "[4/4] ray-cast depth against the rendered depth"
"$build/common/eval/tandem_eval" depth --gt-dir "$out/sequence/depth" --pred-dir "$out/fusion/raycast" \
  --scale 5000 --json "$out/depth_eval.json" | tee "$out/depth_eval.txt"

{
  echo "# TANDEM demo report"
  echo
  echo "Sequence: synthetic, seed $seed, $frames frames (\`$out/sequence\`)."
  echo
  echo "Pipeline stages run: rendering, TSDF fusion (CPU), ray-casting, meshing, evaluation."
  echo "Not yet part of the pipeline: visual odometry (the trajectory below is the ground truth),"
  echo "CVA-MVSNet (the fused depth is the renderer's), the gRPC client/server split."
  echo
  echo "## Fusion"
  echo '```'; cat "$out/fusion.log"; echo '```'
  echo "## Mesh vs ground truth"
  echo '```'; cat "$out/mesh_eval.txt"; echo '```'
  echo "## Ray-cast depth vs rendered depth"
  echo '```'; cat "$out/depth_eval.txt"; echo '```'
  echo
  echo "Files: trajectory.txt (TUM, T_world_cam), mesh.ply, mesh_eval.json, depth_eval.json, fusion/map.tsdf"
} > "$out/report.md"
log "done: $out/report.md"
