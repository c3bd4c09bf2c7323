#!/usr/bin/env bash
# Builds the CPU image of deploy/Dockerfile from a clean clone of HEAD (so
# local build-*/ and out/ folders and uncommitted edits stay out of it).
#
#   deploy/build-image.sh [TAG]            # TAG defaults to tandem
#
# With a running Docker daemon it uses `docker build`. Otherwise it uses
# podman and needs no registry: when debian:12 is not in podman's local
# store it is made from deb.debian.org with debootstrap (as root) and
# imported as docker.io/library/debian:12, and the build runs --pull=never.
# On hosts where podman's default OCI runtime or ulimits fail (no
# CAP_SYS_RESOURCE, hybrid cgroups), a probe container picks the flags that
# work (runc, ulimits no higher than the caller's).
#
# Environment: TANDEM_JOBS (compile jobs in the image, default: all cores),
# TANDEM_IMAGE_ENGINE=docker|podman (skip the detection),
# TANDEM_IMAGE_WORKTREE=1 (build from the working tree, .dockerignore applies),
# TANDEM_PODMAN_ARGS (extra arguments for podman build and run).
# Heavy: on a shared machine run it as `nice -n 19 ionice -c3 deploy/build-image.sh`
# with TANDEM_JOBS=2 (podman's build inherits the niceness; dockerd's does not).
set -euo pipefail
cd "$(dirname "$0")/.."
tag=${1:-tandem}
jobs=${TANDEM_JOBS:-}
base=docker.io/library/debian:12

engine=${TANDEM_IMAGE_ENGINE:-}
if [ -z "$engine" ]; then
  if command -v docker >/dev/null && docker info >/dev/null 2>&1; then
    engine=docker
  elif command -v podman >/dev/null; then
    engine=podman
  else
    echo "build-image.sh: neither a Docker daemon nor podman (apt-get install podman)" >&2
    exit 1
  fi
fi

ctx=.
tmp=
cleanup() { [ -n "$tmp" ] && rm -rf "$tmp"; true; }
trap cleanup EXIT
if [ "${TANDEM_IMAGE_WORKTREE:-0}" != 1 ]; then
  tmp=$(mktemp -d)
  git clone -q . "$tmp/src"
  ctx=$tmp/src
  echo "build-image.sh: context: clean clone of $(git rev-parse --short HEAD)"
fi

build_args=(--build-arg "TANDEM_JOBS=$jobs" -f "$ctx/deploy/Dockerfile" -t "$tag" "$ctx")

if [ "$engine" = docker ]; then
  time docker build "${build_args[@]}"
  docker image ls "$tag"
  exit 0
fi

# podman: the base image without a registry.
if ! podman image exists "$base"; then
  if [ "$(id -u)" -ne 0 ] || ! command -v debootstrap >/dev/null; then
    echo "build-image.sh: $base is not in podman's store; as root with debootstrap installed" \
      "(apt-get install debootstrap) this script makes it, or run: podman pull $base" >&2
    exit 1
  fi
  [ -n "$tmp" ] || tmp=$(mktemp -d)
  echo "build-image.sh: making $base with debootstrap (minbase, bookworm)"
  debootstrap --variant=minbase bookworm "$tmp/rootfs" http://deb.debian.org/debian >"$tmp/debootstrap.log" 2>&1 \
    || { tail -20 "$tmp/debootstrap.log"; exit 1; }
  rm -f "$tmp"/rootfs/var/cache/apt/archives/*.deb
  tar -C "$tmp/rootfs" -c . | podman import --change 'CMD ["bash"]' - "$base"
  rm -rf "$tmp/rootfs"
fi

# Flags this host's podman needs: probe a container with the defaults, then
# with ulimits at the caller's hard limits (podman asks for 1048576 open files,
# which fails without CAP_SYS_RESOURCE; it caps its own nproc at 32768), then
# also with runc (crun refuses hybrid cgroup v1+v2 hosts).
read -r -a extra <<<"${TANDEM_PODMAN_ARGS:-}"
nofile=$(ulimit -Hn)
nproc=$(ulimit -Hu)
[ "$nproc" = unlimited ] || [ "$nproc" -gt 32768 ] && nproc=32768
ulimits=(--ulimit "nofile=$nofile:$nofile" --ulimit "nproc=$nproc:$nproc")
chosen=
probe_err=$(mktemp)
for try in "" "ulimits" "ulimits runc"; do
  flags=("${extra[@]}")
  [[ $try == *ulimits* ]] && flags+=("${ulimits[@]}")
  [[ $try == *runc* ]] && flags+=(--runtime runc)
  if podman run --rm --network host "${flags[@]}" "$base" true >/dev/null 2>"$probe_err"; then
    chosen=1
    break
  fi
done
if [ -z "$chosen" ]; then
  echo "build-image.sh: podman cannot start a container here:" >&2
  cat "$probe_err" >&2
  rm -f "$probe_err"
  exit 1
fi
rm -f "$probe_err"
echo "build-image.sh: podman flags: ${flags[*]:-(none)}"
time podman build --pull=never --network host "${flags[@]}" "${build_args[@]}"
podman image ls "$tag"
echo "build-image.sh: run with: podman run --rm --network host ${flags[*]} $tag"
