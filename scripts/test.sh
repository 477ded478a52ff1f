#!/usr/bin/env bash
# The project's one test command (README, CI): installs dependencies if
# missing, builds, checks formatting and runs every ctest test.
#
# Usage: scripts/test.sh [ctest args...]   e.g. scripts/test.sh -L unit
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build_dir="${MDF_BUILD_DIR:-$root/build}"

"$root/scripts/build.sh"
"$root/scripts/check-format.sh"
cd "$build_dir"
ctest --output-on-failure --timeout 900 -j "${MDF_TEST_JOBS:-2}" "$@"
