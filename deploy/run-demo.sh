#!/usr/bin/env bash
# The main job, set-up included: installs the Debian packages, builds, and
# runs the pipeline on the embedded default sequence (rendered by the
# project's own renderer from a fixed seed), writing the outputs to
# ${TANDEM_DEMO_OUT:-out/demo}: the sequence, the runs, evaluation JSON and
# report.md.
#
# Stages: synthetic rendering -> (A) the main job: tandem_run, the whole
# system in ONE process (client VO + server through an in-process gRPC
# channel) with CVA-MVSNet depth, printing ATE, MVS and ray-cast depth
# accuracy, mesh accuracy/completion and per-stage timings; every keyframe
# window is mapped (--windows all: the client feeds the VO its next frame
# once the server has answered the newest window, so the map does not
# depend on how fast this machine is); (B) the same system as separate
# processes over loopback: tandem_server (CVA-MVSNet depth), tandem_client
# (VO streaming keyframes in real time: the server's latest-wins scheduling
# skips the windows it cannot keep up with) and a late-joining
# tandem_viewer; (C) TSDF fusion of the renderer's depth at the
# ground-truth poses, as the reference map; then evaluation.
#
# Environment: TANDEM_DEMO_FRAMES (default 150: CVA-MVSNet runs on the CPU
# here at 160x128, see configs/server/server.yaml mvs:), TANDEM_DEMO_SEED (1),
# TANDEM_DEMO_PORT (50151), TANDEM_DEMO_MULTI=0 skips part (B).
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
frames=${TANDEM_DEMO_FRAMES:-150}
multi=${TANDEM_DEMO_MULTI:-1}
seed=${TANDEM_DEMO_SEED:-1}
rm -rf "$out"
mkdir -p "$out"
log() { echo; echo "== $*"; }

port=${TANDEM_DEMO_PORT:-50151}
server_pid=
cleanup() { [ -n "$server_pid" ] && kill "$server_pid" 2>/dev/null || true; }
trap cleanup EXIT

log "[1/7] rendering the default sequence ($frames frames, seed $seed)"
"$build/common/render/tandem_render_sequence" --out "$out/sequence" --seed "$seed" --frames "$frames" \
  --config configs/render/default.yaml

log "[2/7] the main job: tandem_run (VO + server in one process, CVA-MVSNet depth)"
"$build/client/apps/tandem_run" --dataset "$out/sequence" --out "$out/run" --quiet \
  --server-config configs/server/server.yaml --windows all 2>&1 | tee "$out/run.log"
cp "$out/run/trajectory.txt" "$out/trajectory.txt"

if [ "$multi" = 1 ]; then
  log "[3/7] separate processes: tandem_server on 127.0.0.1:$port (CVA-MVSNet depth)"
  "$build/server/apps/tandem_server" --listen "127.0.0.1:$port" --store "$out/store" \
    --config configs/server/server.yaml 2> "$out/server.log" &
  server_pid=$!
  sleep 2
  kill -0 "$server_pid" 2>/dev/null || { cat "$out/server.log"; echo "run-demo.sh: the server did not start" >&2; exit 1; }

  log "[4/7] tandem_client: visual odometry on the sequence, streaming keyframes"
  "$build/client/apps/tandem_client" --server "127.0.0.1:$port" --dataset "$out/sequence" --quiet \
    --out "$out/trajectory_multi.txt" --session-file "$out/session.txt" --rates-every 5 2>&1 | tee "$out/client.log"

  log "[5/7] tandem_viewer joins late and fetches the whole mesh"
  session=$(awk '$1 == "session_id" {print $2}' "$out/session.txt")
  viewer_token=$(awk '$1 == "viewer_token" {print $2}' "$out/session.txt")
  "$build/client/apps/tandem_viewer" --server "127.0.0.1:$port" --session "$session" --token "$viewer_token" \
    --out "$out/mesh.ply" --exit-at-blocks 1 --timeout 120 --quiet | tee "$out/viewer.log"
  kill -TERM "$server_pid"; wait "$server_pid" || true; server_pid=
  echo "server stopped (sessions saved under $out/store)"
fi

log "[6/7] reference: fusing the renderer's depth at the ground-truth poses (CPU TSDF)"
"$build/server/tsdf/tandem_fuse" --sequence "$out/sequence" --out "$out/fusion" \
  --config configs/server/tsdf.yaml --raycast-every 10 | tee "$out/fusion.log"

log "[7/7] evaluation (of the one-process run's trajectory and of the reference fusion)"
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
  echo "## Main job: tandem_run (one process, CVA-MVSNet depth)"
  echo
  echo "Client VO and the mapping server in one process through an in-process gRPC channel; the"
  echo "server predicts depth with CVA-MVSNet (committed CPU-trained weights, 160x128 on this CPU),"
  echo "fuses the pixels that earlier predictions confirm (map.consistency_*), ray-casts depth back to"
  echo "the VO and meshes; every keyframe window is mapped (--windows all). Metrics against the"
  echo "renderer's ground truth; VO-scale quantities scaled by the Sim(3) alignment of the trajectory."
  echo '```'; grep -v "^\[vo\]" "$out/run.log"; echo '```'
  if [ "$multi" = 1 ]; then
    echo "## Separate processes over loopback (tandem_server + tandem_client + late tandem_viewer)"
    echo '```'; grep -v "^\[" "$out/client.log" | tail -5; echo '```'
    echo '```'; cat "$out/viewer.log"; echo '```'
  fi
  echo "## Trajectory of the main job (tandem_eval, Sim(3); plot: trajectory.png)"
  echo '```'; cat "$out/trajectory_eval.txt"; echo '```'
  echo "## Reference fusion of the renderer's depth at ground-truth poses"
  echo '```'; cat "$out/fusion.log"; echo '```'
  echo "## Reference mesh vs ground truth"
  echo '```'; cat "$out/mesh_eval.txt"; echo '```'
  echo "## Reference ray-cast depth vs rendered depth"
  echo '```'; cat "$out/depth_eval.txt"; echo '```'
  echo
  echo "Files: run/ (trajectory.txt, mesh.ply, mesh_aligned.ply, run.json, store/), trajectory.png,"
  echo "mesh.ply (served to the late viewer), fusion/mesh.ply, *_eval.json, store/, server.log, client.log"
} > "$out/report.md"
log "done: $out/report.md"
