#!/usr/bin/env bash
# The main job: trains the paper's complete method (DepthNet, Ego-PoseNet, Obj-PoseNet, forward and
# inverse instance-wise warping, all five losses) on the built-in synthetic driving scenes, then
# evaluates the depth on held-out frames (insta_dm_train's defaults: --preset recommended, the
# paper's choices with lambda_h = 0.01; --preset paper for the paper's weights).
#   1. installs the Debian packages it needs (skipped when all are present), LibTorch included,
#   2. configures build/ with -DINSTA_DM_BUILD_TORCH_EXAMPLES=ON and builds build/apps/insta_dm_train,
#   3. runs it: the synthetic dataset is generated on first use into ~/.cache/insta_dm (or --cache),
#      then a training run (default 1200 steps at 208x64, about 14 minutes on 2 cores) writes
#      out/train/: log.csv (every loss term per step), pictures/*.png, checkpoint.pt, eval.json.
#
#   scripts/train.sh                               # train with the defaults
#   scripts/train.sh --steps 2000 --size 416x128   # longer, larger (any 'train' option)
#   scripts/train.sh --data /path/to/KITTI_VIS     # a KITTI-VIS-layout folder instead
#   scripts/train.sh ablation --steps 300          # the six configurations of the paper's Table 3
#   scripts/train.sh eval --checkpoint out/train/checkpoint.pt
#   scripts/train.sh infer --checkpoint out/train/checkpoint.pt photo.png
#   scripts/train.sh --help                        # every option
#   scripts/train.sh --nproc 2 --steps 600         # data-parallel: 2 local processes (scripts/launch_local.sh),
#                                                  # each with its own batch (apps/train/README.md)
# Environment: INSTA_DM_JOBS (parallel build jobs, default nproc). On a machine whose cores are busy
# with other work, OMP_WAIT_POLICY=PASSIVE makes each step several times faster (idle threads
# sleep instead of spinning); on an idle machine the default is faster.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
root="$(pwd)"
source scripts/common.sh
INSTA_DM_DEBIAN_PACKAGES+=(libtorch-dev libgloo-dev libcli11-dev libpng-dev libjpeg62-turbo-dev)

insta_dm_ensure_packages
if [[ ! -f build/CMakeCache.txt ]]; then
  insta_dm_configure_cmake
fi
if ! grep -q '^INSTA_DM_BUILD_TORCH_EXAMPLES:BOOL=ON$' build/CMakeCache.txt; then
  cmake -S . -B build -DINSTA_DM_BUILD_TORCH_EXAMPLES=ON
fi
echo "== building insta_dm_train (LibTorch: the first build takes several minutes)"
cmake --build build -j "$INSTA_DM_JOBS" --target insta_dm_train

cmd=train
case "${1:-}" in
  train | eval | infer | ablation | generate) cmd="$1"; shift ;;
  -h | --help) exec "$root/build/apps/insta_dm_train" train --help ;;
esac
args=()
nproc_=1
while [[ $# -gt 0 ]]; do
  case "$1" in
    --nproc) nproc_="${2:?--nproc needs a number}"; shift 2 ;;
    --nproc=*) nproc_="${1#--nproc=}"; shift ;;
    *) args+=("$1"); shift ;;
  esac
done
if [[ ! "$nproc_" =~ ^[1-9][0-9]*$ ]]; then echo "--nproc must be a positive integer, got '$nproc_'" >&2; exit 2; fi
if [[ "$nproc_" -gt 1 && "$cmd" != train ]]; then echo "--nproc applies to train only" >&2; exit 2; fi
if [[ "$cmd" == train || "$cmd" == ablation ]]; then
  has_out=0
  for a in "${args[@]}"; do [[ "$a" == --out || "$a" == --out=* ]] && has_out=1; done
  if [[ $has_out -eq 0 ]]; then
    if [[ "$cmd" == train ]]; then args=(--out out/train "${args[@]}"); else args=(--out out/ablation "${args[@]}"); fi
  fi
fi
if [[ "$nproc_" -gt 1 ]]; then
  exec "$root/scripts/launch_local.sh" "$nproc_" "$root/build/apps/insta_dm_train" "$cmd" "${args[@]}"
fi
exec "$root/build/apps/insta_dm_train" "$cmd" "${args[@]}"
