# Shared by scripts/train.sh and scripts/test.sh (source it, do not run it).

# The Debian 12 packages the build, the tests, the examples and the benchmarks need.
INSTA_DM_DEBIAN_PACKAGES=(build-essential cmake ninja-build pkg-config libeigen3-dev catch2 meson
                          libbenchmark-dev libpng-dev libjpeg62-turbo-dev libceres-dev libcli11-dev
                          pybind11-dev python3-dev python3-numpy python3-pytest python3-torch
                          libtorch-dev libgloo-dev
                          clang libclang-rt-14-dev libomp-14-dev)  # scripts/sanitizers.sh, tests/fuzz

# Installs whichever of the packages above dpkg does not list as installed (nothing to do, and no
# apt-get, on a rerun). Uses sudo only when not root.
insta_dm_ensure_packages() {
  if ! command -v dpkg-query >/dev/null 2>&1; then
    echo "not a Debian system: install the equivalents of ${INSTA_DM_DEBIAN_PACKAGES[*]} yourself" >&2
    return 0
  fi
  local missing=() p
  for p in "${INSTA_DM_DEBIAN_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
  done
  [[ ${#missing[@]} -eq 0 ]] && return 0
  local sudo=()
  if [[ "$(id -u)" -ne 0 ]]; then sudo=(sudo); fi
  echo "== installing Debian packages: ${missing[*]}"
  "${sudo[@]}" apt-get update
  "${sudo[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends "${missing[@]}"
}

INSTA_DM_JOBS="${INSTA_DM_JOBS:-$(nproc 2>/dev/null || echo 2)}"

# Configures build/ (Ninja, -O2 with assertions kept; tests, examples, benchmarks, the Python
# bindings and the LibTorch training example on).
# train.sh and test.sh share it, so whichever runs second only builds what is missing.
insta_dm_configure_cmake() {
  if [[ -f build/CMakeCache.txt ]] && ! grep -q '^CMAKE_GENERATOR:INTERNAL=Ninja$' build/CMakeCache.txt; then
    echo "build/ was configured with another generator than Ninja: remove it (rm -rf build)" >&2
    return 1
  fi
  cmake -S . -B build -G Ninja \
    -DCMAKE_BUILD_TYPE=Release -DCMAKE_CXX_FLAGS_RELEASE=-O2 \
    -DINSTA_DM_BUILD_TESTS=ON -DINSTA_DM_BUILD_EXAMPLES=ON -DINSTA_DM_BUILD_BENCHMARKS=ON \
    -DINSTA_DM_BUILD_PYTHON=ON -DINSTA_DM_BUILD_TORCH_EXAMPLES=ON -DINSTA_DM_BUILD_TOOLS=ON
}
