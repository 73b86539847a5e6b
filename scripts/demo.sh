#!/usr/bin/env bash
# The main job, for now: builds and runs the warp demo (examples/warp_demo.cpp), which warps a
# built-in synthetic image pair and writes a PNG. Installs the Debian packages it needs first
# (skipped when all are present). Arguments are passed on to warp_demo; it runs in out/, so
# its PNG lands there.
# Environment: INSTA_DM_JOBS (parallel jobs, default nproc).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
root="$(pwd)"
source scripts/common.sh

if [[ ! -f examples/warp_demo.cpp ]]; then
  echo "demo.sh: examples/warp_demo.cpp is not in this checkout yet" >&2
  exit 1
fi
insta_dm_ensure_packages
insta_dm_configure_cmake
cmake --build build -j "$INSTA_DM_JOBS" --target warp_demo

mkdir -p out
cd out
"$root/build/examples/warp_demo" "$@"
echo "== output in $root/out:"
ls -l -- *.png 2>/dev/null || true
