#!/usr/bin/env bash
# Sanitizer jobs (docs/fuzzing.md "Sanitizer jobs"). System libraries
# (gRPC, protobuf, absl, PCL) are not instrumented.
#
#   scripts/sanitize.sh asan   ASan+UBSan build in build-asan/: the unit and
#                              integration tests of common/, proto/, model/,
#                              server/, client/ and the fuzz corpus replays
#                              (ctest -L "unit|integration|fuzz" -LE slow).
#                              Not sim_client/ or model/train/ (Bullet,
#                              libtorch: uninstrumented and very slow there).
#                              Any ASan/UBSan report aborts the test. clang
#                              with exactly scripts/fuzz.sh's flags
#                              (MDF_BUILD_FUZZ=ON, tests on), so the two jobs
#                              share their library objects through ccache.
#   scripts/sanitize.sh tsan   TSan build in build-tsan/ (gcc): the server's
#                              in-process unit tests (scheduler, model
#                              manager, monitor, serving core, sessions,
#                              request builder) and the StreamControl
#                              session state machine through
#                              session_fuzzer's corpus, with
#                              scripts/tsan.supp. Not the tests over gRPC:
#                              its uninstrumented internals (TCP writes,
#                              slice buffers, arenas) report races no
#                              annotation or narrow suppression removes.
#
# Only the tested binaries are built (cmake --build --target ...).
# Env: MDF_JOBS (default nproc), MDF_TEST_JOBS (ctest -j, default 2).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
jobs="${MDF_JOBS:-$(nproc)}"
mode="${1:-}"
case "$mode" in
  asan)
    build_dir="$root/build-asan"
    compilers=(CC=clang CXX=clang++)
    options=(-DMDF_BUILD_FUZZ=ON)
    dirs="common|proto|model|server|client|fuzz"
    test_dir="$build_dir/tests"
    # The drain test's slow requests have a fixed deadline that ASan's ~5x
    # slowdown overruns (DEADLINE_EXCEEDED, no sanitizer report).
    labels=(-L "unit|integration|fuzz" -LE slow
            -E '^GrpcServiceTest.HealthIsNotServingUntilAModelLoadsAndWhileDraining$')
    ;;
  tsan)
    build_dir="$root/build-tsan"
    compilers=()
    options=(-DMDF_SANITIZE=thread)
    dirs="server|fuzz"
    only="scheduler_test|model_manager_test|monitor_test|serving_core_test|session_test|request_builder_test|session_fuzzer"
    test_dir="$build_dir/tests/server"
    labels=(-L unit -LE slow)
    ;;
  *)
    echo "usage: scripts/sanitize.sh asan|tsan" >&2
    exit 2
    ;;
esac

"$root/scripts/install-deps.sh" build fuzz
# -g puts the build directory into the objects, and ccache then keys on it:
# without this, build-asan/ and build-fuzz/ (same flags) could not share.
export CCACHE_NOHASHDIR=1
launcher=()
if command -v ccache >/dev/null 2>&1; then
  launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache -DCMAKE_C_COMPILER_LAUNCHER=ccache)
fi
if [[ ! -f "$build_dir/build.ninja" ]]; then
  env "${compilers[@]}" cmake -S "$root" -B "$build_dir" -G Ninja \
    "${launcher[@]}" -DCMAKE_BUILD_TYPE=RelWithDebInfo "${options[@]}" \
    -DMDF_BUILD_BENCH=OFF -DMDF_BUILD_SIM=OFF -DMDF_BUILD_TRAINING=OFF
fi
# The test executables of the selected folders, as the build system has them.
mapfile -t targets < <(ninja -C "$build_dir" -t targets all |
  sed -n -E "s#^tests/($dirs)/(.+/)?([A-Za-z0-9_]+_(test|fuzzer)): CXX_EXECUTABLE_LINKER.*#\3#p" |
  grep -E "^(${only:-.*})\$" | sort -u)
if ((${#targets[@]} == 0)); then
  echo "sanitize: no test targets found under tests/($dirs)" >&2
  exit 1
fi
echo "sanitize: $mode: building ${#targets[@]} test binaries: ${targets[*]}"
cmake --build "$build_dir" -j "$jobs" --target "${targets[@]}"

export ASAN_OPTIONS="${ASAN_OPTIONS:-halt_on_error=1:detect_leaks=1}"
export UBSAN_OPTIONS="${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}"
export TSAN_OPTIONS="${TSAN_OPTIONS:-halt_on_error=1:second_deadlock_stack=1:suppressions=$root/scripts/tsan.supp}"
ctest --test-dir "$test_dir" --output-on-failure --timeout 900 \
  -j "${MDF_TEST_JOBS:-2}" "${labels[@]}"
if [[ "$mode" == tsan ]]; then
  ctest --test-dir "$build_dir/tests/fuzz" --output-on-failure --timeout 900 \
    -R '^fuzz_session_fuzzer$'
fi
echo "sanitize: $mode clean"
