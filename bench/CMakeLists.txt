# Benchmarks (Google Benchmark). Optional: skipped with a message when the
# library is missing.
find_package(benchmark QUIET)
if(NOT benchmark_FOUND)
  message(STATUS "MDF: Google Benchmark not found (libbenchmark-dev); "
                 "bench/ skipped")
  return()
endif()

# Eigen engine: forward, policy sampling, point-cloud AE, anomaly sweep.
mdf_add_executable(mdf_engine_bench
  SOURCES engine_bench.cc
  DEPS mdf_model benchmark::benchmark)
# Eigen vs libtorch on the same weights, when the trainer is built.
if(TARGET mdf_train)
  target_link_libraries(mdf_engine_bench PRIVATE mdf_train)
  target_compile_definitions(mdf_engine_bench PRIVATE MDF_HAVE_TORCH=1)
else()
  target_compile_definitions(mdf_engine_bench PRIVATE MDF_HAVE_TORCH=0)
endif()

# The CPU's measured fp32 FMA peak, shared by the benchmarks.
mdf_add_library(mdf_fma_peak SOURCES fma_peak.cc)
target_link_libraries(mdf_engine_bench PRIVATE mdf_fma_peak)
# The C++ half of compare_runtimes.sh (engine precisions, libtorch, FMA
# peak on one model file; ONNX Runtime runs in bench/runtimes/).
mdf_add_executable(mdf_runtime_compare
  SOURCES runtime_compare.cc
  DEPS mdf_model mdf_fma_peak absl::flags absl::flags_parse
       absl::flags_usage absl::strings nlohmann_json::nlohmann_json)
if(TARGET mdf_train)
  target_link_libraries(mdf_runtime_compare PRIVATE mdf_train)
  target_compile_definitions(mdf_runtime_compare PRIVATE MDF_HAVE_TORCH=1)
else()
  target_compile_definitions(mdf_runtime_compare PRIVATE MDF_HAVE_TORCH=0)
endif()

# Raw camera-cloud preprocessing beside the engine's encode and
# policy sample of the same control period.
mdf_add_executable(mdf_pointcloud_bench
  SOURCES pointcloud_bench.cc
  DEPS mdf_model mdf_pointcloud mdf_client benchmark::benchmark)

if(TARGET mdf_train)
  # The data-parallel trainer's gradient all-reduce alone (Gloo, loopback).
  mdf_add_executable(mdf_allreduce_bench
    SOURCES allreduce_bench.cc
    DEPS mdf_train benchmark::benchmark)
endif()
