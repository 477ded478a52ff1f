#!/usr/bin/env bash
# Installs dependencies (if missing), configures and builds MDF Serve.
#
# Usage: scripts/build.sh [extra cmake -D options...]
# Env:   MDF_BUILD_DIR (default: build), MDF_JOBS (default: nproc)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build_dir="${MDF_BUILD_DIR:-$root/build}"
jobs="${MDF_JOBS:-$(nproc)}"

"$root/scripts/install-deps.sh"

launcher=()
if command -v ccache >/dev/null 2>&1; then
  launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache -DCMAKE_C_COMPILER_LAUNCHER=ccache)
fi
if [[ ! -f "$build_dir/build.ninja" ]]; then
  cmake -S "$root" -B "$build_dir" -G Ninja "${launcher[@]}" "$@"
elif (($# > 0)); then
  cmake "$build_dir" "$@"
fi
cmake --build "$build_dir" -j "$jobs"
