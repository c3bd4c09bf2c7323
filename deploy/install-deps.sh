#!/usr/bin/env bash
# Installs every build and test dependency of TANDEM-as-a-service from Debian 12
# packages. Idempotent: packages already present are skipped by apt.
# Used by README.md, .ci/run and the Dockerfiles; keep this the only list.
#
#   deploy/install-deps.sh            # everything needed to build and test
#   deploy/install-deps.sh --bench    # also Open3D (only the TSDF benchmark uses it)
#   deploy/install-deps.sh --fuzz     # also clang-14 + libFuzzer (only tests/fuzz/run_fuzzer.sh uses them)
set -euo pipefail

want_bench=0
want_fuzz=0
for arg in "$@"; do
  case "$arg" in
    --bench) want_bench=1 ;;
    --fuzz) want_fuzz=1 ;;
    -h|--help) sed -n 2,9p "$0"; exit 0 ;;
    *) echo "install-deps.sh: unknown option '$arg' (try --help)" >&2; exit 2 ;;
  esac
done

if [ "$(id -u)" -ne 0 ]; then
  echo "install-deps.sh: must run as root (it calls apt-get)" >&2
  exit 1
fi

pkgs=(
  build-essential cmake ninja-build ccache pkg-config git
  libeigen3-dev libyaml-cpp-dev libgtest-dev libgmock-dev
  libpng-dev libjpeg62-turbo-dev zlib1g-dev
  libopencv-dev libceres-dev
  libprotobuf-dev protobuf-compiler libgrpc++-dev protobuf-compiler-grpc
  libtorch-dev
  libdraco-dev
  cyclonedds-dev cyclonedds-tools
  openssl
)
[ "$want_bench" = 1 ] && pkgs+=(libopen3d-dev)
[ "$want_fuzz" = 1 ] && pkgs+=(clang-14 libclang-rt-14-dev)

missing=()
for p in "${pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
  echo "install-deps.sh: all ${#pkgs[@]} packages already installed"
  exit 0
fi
echo "install-deps.sh: installing ${#missing[@]} packages: ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
echo "install-deps.sh: done"
