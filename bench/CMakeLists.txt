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

# Raw camera-cloud preprocessing beside the engine's encode and
# policy sample of the same control period.
mdf_add_executable(mdf_pointcloud_bench
  SOURCES pointcloud_bench.cc
  DEPS mdf_model mdf_pointcloud mdf_client benchmark::benchmark)
