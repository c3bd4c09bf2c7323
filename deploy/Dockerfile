# CPU image of the project: build with
#   docker build -f deploy/Dockerfile -t tandem .
# (or deploy/build-image.sh, which also works with podman and no registry) and
# run the main job with `docker run --rm -v $PWD/out:/opt/tandem/out tandem`.
# The mapping server (sessions saved to the /var/lib/tandem/store volume on
# `docker stop`, i.e. SIGTERM; the server first finishes its queued map work,
# which on the CPU can take longer than docker's 10 s: use `docker stop -t 60`):
#   docker run -d --name tandem-server -p 50051:50051 -v tandem-store:/var/lib/tandem/store \
#     tandem tandem_server --listen 0.0.0.0:50051 --store /var/lib/tandem/store \
#     --config configs/server/server.yaml
# and a client from a second container (--network host, or a shared network), e.g. on a
# rendered sequence (mkdir -p data first: podman does not create bind-mount folders):
#   docker run --rm -v $PWD/data:/data tandem tandem_render_sequence --out /data/seq --frames 90 \
#     --config configs/render/default.yaml
#   docker run --rm --network host -v $PWD/data:/data tandem tandem_client --server 127.0.0.1:50051 \
#     --dataset /data/seq --session-file /data/session.txt --out /data/traj.txt
# tandem_server, tandem_client, tandem_viewer, tandem_run, tandem_render_sequence,
# tandem_fuse and tandem_eval are on PATH. The GPU server image (CUDA from the
# host's toolkit) comes with the service.
FROM debian:12
WORKDIR /opt/tandem
# Packages first, in their own layer, so a source change does not reinstall them.
COPY deploy/install-deps.sh deploy/install-deps.sh
# tini (image only, not a build dependency) is PID 1: it forwards docker stop's SIGTERM to the
# command. A process that is PID 1 itself drops a SIGTERM that arrives before it installs its
# handling (tandem_server's first second), and docker stop then ends in SIGKILL.
RUN bash deploy/install-deps.sh \
 && apt-get update -qq && apt-get install -y -qq --no-install-recommends tini >/dev/null \
 && rm -rf /var/lib/apt/lists/*
COPY . .
# Compile jobs (default: all cores; --build-arg TANDEM_JOBS=2 on a shared machine).
ARG TANDEM_JOBS=
# ccache would only grow the image; the build dir stays so run-demo.sh's build step is a no-op.
ENV TANDEM_BUILD_DIR=/opt/tandem/build CCACHE_DISABLE=1
RUN TANDEM_JOBS=${TANDEM_JOBS:-$(nproc)} bash deploy/build.sh -DTANDEM_CUDA=OFF -DTANDEM_BUILD_TESTS=OFF \
 && for exe in server/apps/tandem_server client/apps/tandem_client client/apps/tandem_viewer \
      client/apps/tandem_run common/render/tandem_render_sequence server/tsdf/tandem_fuse \
      common/eval/tandem_eval; do test -x "$TANDEM_BUILD_DIR/$exe" && ln -s "$TANDEM_BUILD_DIR/$exe" /usr/local/bin/ \
      || { echo "not built: $exe" >&2; exit 1; }; done \
 && mkdir -p /var/lib/tandem/store
EXPOSE 50051
VOLUME ["/var/lib/tandem/store"]
ENTRYPOINT ["/usr/bin/tini", "--"]
CMD ["bash", "deploy/run-demo.sh"]
