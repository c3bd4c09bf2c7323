#!/usr/bin/env bash
# The whole test suite, set-up included: installs the Debian packages,
# builds, and runs every test with ctest. Tests that need something absent
# here (a GPU, a file of ../shared/data) report themselves as skipped.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "$(id -u)" -eq 0 ]; then
  deploy/install-deps.sh
else
  echo "run-tests.sh: not root, assuming the packages of deploy/install-deps.sh are installed"
fi
deploy/build.sh
cd "${TANDEM_BUILD_DIR:-build}"
ctest --output-on-failure -j "${TANDEM_JOBS:-$(nproc)}" "$@"
