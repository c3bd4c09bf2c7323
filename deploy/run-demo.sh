#!/usr/bin/env bash
# The main job, set-up included: installs the Debian packages, builds, and
# runs the pipeline on the embedded default sequence (rendered by the
# project's own renderer from a fixed seed), writing the outputs to
# ${TANDEM_DEMO_OUT:-out/demo}: the sequence, the trajectory, the fused mesh,
# evaluation JSON and report.md.
#
# Stages: synthetic rendering -> (A) the whole system over loopback:
# tandem_server, tandem_client (visual odometry streaming keyframes) and a
# late-joining tandem_viewer; (B) TSDF fusion of the renderer's depth at the
# ground-truth poses, as the reference map; then evaluation. Not yet wired:
# CVA-MVSNet in the server, so the client sends the renderer's depth with
# each keyframe (--send-depth) and the server fuses that. The report says so.
#
# Environment: TANDEM_DEMO_FRAMES (default 300), TANDEM_DEMO_SEED (1),
# TANDEM_DEMO_PORT (50151).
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

port=${TANDEM_DEMO_PORT:-50151}
server_pid=
cleanup() { [ -n "$server_pid" ] && kill "$server_pid" 2>/dev/null || true; }
trap cleanup EXIT

log "[1/6] rendering the default sequence ($frames frames, seed $seed)"
"$build/common/render/tandem_render_sequence" --out "$out/sequence" --seed "$seed" --frames "$frames" \
  --config configs/render/default.yaml

log "[2/6] starting tandem_server on 127.0.0.1:$port"
"$build/server/apps/tandem_server" --listen "127.0.0.1:$port" --store "$out/store" \
  --config configs/server/server.yaml 2> "$out/server.log" &
server_pid=$!
sleep 1
kill -0 "$server_pid" 2>/dev/null || { cat "$out/server.log"; echo "run-demo.sh: the server did not start" >&2; exit 1; }

log "[3/6] tandem_client: visual odometry on the sequence, streaming keyframes (+ the renderer's depth)"
"$build/client/apps/tandem_client" --server "127.0.0.1:$port" --dataset "$out/sequence" --send-depth \
  --out "$out/trajectory.txt" --session-file "$out/session.txt" --rates-every 5 2>&1 | tee "$out/client.log"

log "[4/6] tandem_viewer joins late and fetches the whole mesh"
session=$(awk '$1 == "session_id" {print $2}' "$out/session.txt")
viewer_token=$(awk '$1 == "viewer_token" {print $2}' "$out/session.txt")
"$build/client/apps/tandem_viewer" --server "127.0.0.1:$port" --session "$session" --token "$viewer_token" \
  --out "$out/mesh.ply" --exit-at-blocks 1 --timeout 120 --quiet | tee "$out/viewer.log"
kill -TERM "$server_pid"; wait "$server_pid" || true; server_pid=
echo "server stopped (sessions saved under $out/store)"

log "[5/6] reference: fusing the renderer's depth at the ground-truth poses (CPU TSDF)"
"$build/server/tsdf/tandem_fuse" --sequence "$out/sequence" --out "$out/fusion" \
  --config configs/server/tsdf.yaml --raycast-every 10 | tee "$out/fusion.log"

log "[6/6] evaluation"
"$build/common/eval/tandem_eval" traj --ref "$out/sequence/groundtruth.txt" --est "$out/trajectory.txt" \
  --align sim3 --plot "$out/trajectory.png" --json "$out/trajectory_eval.json" | tee "$out/trajectory_eval.txt"
"$build/common/eval/tandem_eval" mesh --gt "$out/sequence/mesh.ply" --pred "$out/fusion/mesh.ply" \
  --sequence "$out/sequence" --json "$out/mesh_eval.json" | tee "$out/mesh_eval.txt"
"$build/common/eval/tandem_eval" depth --gt-dir "$out/sequence/depth" --pred-dir "$out/fusion/raycast" \
  --scale 5000 --json "$out/depth_eval.json" | tee "$out/depth_eval.txt"

{
  echo "# TANDEM demo report"
  echo
  echo "Sequence: synthetic, seed $seed, $frames frames (\`$out/sequence\`)."
  echo
  echo "Run: tandem_server + tandem_client (VO) + a late tandem_viewer over loopback gRPC; a"
  echo "reference TSDF fused from the renderer's depth at ground-truth poses. Not yet wired:"
  echo "CVA-MVSNet in the server; the client sends the renderer's depth with each keyframe"
  echo "and the server fuses it. The served mesh (mesh.ply) is in the VO's frame and scale;"
  echo "the mesh metrics below are of the reference fusion."
  echo
  echo "## Trajectory (VO vs ground truth, Sim(3)-aligned; plot: trajectory.png)"
  echo '```'; cat "$out/trajectory_eval.txt"; echo '```'
  echo "## Client"
  echo '```'; grep -v "^\[" "$out/client.log" | tail -15; echo '```'
  echo "## Viewer (late join)"
  echo '```'; cat "$out/viewer.log"; echo '```'
  echo "## Reference fusion at ground-truth poses"
  echo '```'; cat "$out/fusion.log"; echo '```'
  echo "## Reference mesh vs ground truth"
  echo '```'; cat "$out/mesh_eval.txt"; echo '```'
  echo "## Ray-cast depth vs rendered depth"
  echo '```'; cat "$out/depth_eval.txt"; echo '```'
  echo
  echo "Files: trajectory.txt (TUM, VO frame), trajectory.png, mesh.ply (served), fusion/mesh.ply,"
  echo "*_eval.json, store/ (the saved session), server.log, client.log"
} > "$out/report.md"
log "done: $out/report.md"
