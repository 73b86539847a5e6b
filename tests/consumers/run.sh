#!/usr/bin/env bash
# Installs insta_dm into a temporary prefix and builds and runs the two consumer projects
# against it: cmake/ (find_package) and pkgconfig/ (a plain Makefile with pkg-config).
#
#   tests/consumers/run.sh [--build-dir DIR] [--work-dir DIR] [--keep]
#
#   --build-dir DIR  install from this already configured insta_dm build tree (what the ctest
#                    test "consumers" does); default: configure a fresh one under the work dir.
#   --work-dir DIR   where the prefix and consumer builds go; default: a mktemp dir, removed
#                    afterwards unless --keep.
# Environment: CMAKE (default cmake), CMAKE_GENERATOR (default Ninja when available), CXX.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
src="$(cd "$here/../.." && pwd)"
cmake_bin="${CMAKE:-cmake}"
build_dir=""
work_dir=""
keep=0
while [[ $# -gt 0 ]]; do
  case "$1" in
    --build-dir) build_dir="$2"; shift 2 ;;
    --work-dir) work_dir="$2"; shift 2 ;;
    --keep) keep=1; shift ;;
    -h|--help) sed -n '2,12p' "${BASH_SOURCE[0]}"; exit 0 ;;
    *) echo "run.sh: unknown argument '$1'" >&2; exit 2 ;;
  esac
done
if [[ -z "${CMAKE_GENERATOR:-}" ]] && command -v ninja >/dev/null 2>&1; then
  export CMAKE_GENERATOR=Ninja
fi

if [[ -z "$work_dir" ]]; then
  work_dir="$(mktemp -d "${TMPDIR:-/tmp}/insta_dm_consumers.XXXXXX")"
  if [[ $keep -eq 0 ]]; then trap 'rm -rf "$work_dir"' EXIT; fi
fi
mkdir -p "$work_dir"
work_dir="$(cd "$work_dir" && pwd)"
prefix="$work_dir/prefix"
rm -rf "$prefix" "$work_dir/cmake-consumer" "$work_dir/pkgconfig-consumer"

step() { printf '\n== consumers: %s\n' "$*"; }

# 1. Install into the temporary prefix.
if [[ -z "$build_dir" ]]; then
  build_dir="$work_dir/insta_dm-build"
  step "configure insta_dm into $build_dir"
  "$cmake_bin" -S "$src" -B "$build_dir" -DINSTA_DM_BUILD_TESTS=OFF >/dev/null
fi
step "install $build_dir into $prefix"
"$cmake_bin" --install "$build_dir" --prefix "$prefix" >/dev/null
config="$prefix/share/cmake/insta_dm/insta_dmConfig.cmake"
for f in "$config" "$prefix/share/cmake/insta_dm/insta_dmConfigVersion.cmake" \
         "$prefix/share/pkgconfig/insta_dm.pc" "$prefix/include/insta_dm/warp.hpp"; do
  [[ -f "$f" ]] || { echo "consumers: missing installed file $f" >&2; exit 1; }
done
# Every header of the source tree is installed.
( cd "$src/include" && find insta_dm -name '*.hpp' ) | sort > "$work_dir/headers.src"
( cd "$prefix/include" && find insta_dm -name '*.hpp' ) | sort > "$work_dir/headers.installed"
if ! diff -u "$work_dir/headers.src" "$work_dir/headers.installed"; then
  echo "consumers: installed headers differ from include/insta_dm" >&2; exit 1
fi
if grep -q 'set(insta_dm_WITH_OPENMP ON)' "$config"; then openmp=1; else openmp=0; fi
echo "installed $(wc -l < "$work_dir/headers.installed") headers, OpenMP: $openmp"

# The two consumers are independent: build them at the same time (each one compiles the warp).
cmake_consumer() {
  "$cmake_bin" -S "$here/cmake" -B "$work_dir/cmake-consumer" \
    -DCMAKE_PREFIX_PATH="$prefix" -DCMAKE_FIND_USE_PACKAGE_REGISTRY=OFF \
    -DCMAKE_FIND_USE_SYSTEM_PACKAGE_REGISTRY=OFF -DCMAKE_BUILD_TYPE=Release \
    ${CXX:+-DCMAKE_CXX_COMPILER="$CXX"}
  local found_dir
  found_dir="$(sed -n 's/^insta_dm_DIR:PATH=//p' "$work_dir/cmake-consumer/CMakeCache.txt")"
  if [[ "$found_dir" != "$prefix/"* ]]; then
    echo "consumers: find_package found insta_dm at '$found_dir', not in $prefix" >&2; return 1
  fi
  "$cmake_bin" --build "$work_dir/cmake-consumer"
  "$work_dir/cmake-consumer/consumer" --expect-openmp=$openmp
}

# Only the temporary prefix on pkg-config's search path (before anything else).
pkgconfig_consumer() {
  export PKG_CONFIG_PATH="$prefix/share/pkgconfig${PKG_CONFIG_PATH:+:$PKG_CONFIG_PATH}"
  echo "pkg-config --cflags insta_dm: $(pkg-config --cflags insta_dm)"
  echo "pkg-config --libs insta_dm:   $(pkg-config --libs insta_dm)"
  local pc_version cmake_version
  pc_version="$(pkg-config --modversion insta_dm)"
  cmake_version="$(sed -n 's/^set(PACKAGE_VERSION "\(.*\)")$/\1/p' "$prefix/share/cmake/insta_dm/insta_dmConfigVersion.cmake")"
  if [[ "$pc_version" != "$cmake_version" ]]; then
    echo "consumers: pkg-config says version $pc_version, the CMake package $cmake_version" >&2; return 1
  fi
  mkdir -p "$work_dir/pkgconfig-consumer"
  make --no-print-directory -C "$here/pkgconfig" BUILD_DIR="$work_dir/pkgconfig-consumer" ${CXX:+CXX="$CXX"}
  "$work_dir/pkgconfig-consumer/consumer" --expect-openmp=$openmp
}

( set -e; cmake_consumer ) > "$work_dir/cmake-consumer.log" 2>&1 &
cmake_pid=$!
( set -e; pkgconfig_consumer ) > "$work_dir/pkgconfig-consumer.log" 2>&1 &
pkgconfig_pid=$!
status=0
step "find_package consumer (cmake/)"
if wait $cmake_pid; then cat "$work_dir/cmake-consumer.log"; else
  cat "$work_dir/cmake-consumer.log"; echo "consumers: the find_package consumer FAILED" >&2; status=1; fi
step "pkg-config consumer (pkgconfig/)"
if wait $pkgconfig_pid; then cat "$work_dir/pkgconfig-consumer.log"; else
  cat "$work_dir/pkgconfig-consumer.log"; echo "consumers: the pkg-config consumer FAILED" >&2; status=1; fi
[[ $status -eq 0 ]] || exit 1
step "both consumers passed"
