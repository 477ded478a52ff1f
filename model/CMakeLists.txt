# mdf_model: the Eigen inference engine and the model file. No gRPC, no proto,
# no torch (DESIGN.md §3).
find_package(OpenSSL REQUIRED COMPONENTS Crypto)

# Vectorization level of the engine's Eigen kernels. x86-64-v3 = AVX2 + FMA
# (Haswell / Zen 1 and later); set empty for a baseline SSE2 build. Only
# model/*.cc get it, and no Eigen type crosses a public header, so mixing
# with other flags elsewhere is ODR-safe.
# The default follows the build machine, so a CPU without AVX2/FMA never gets
# an engine that dies with SIGILL; pass -DMDF_MODEL_ARCH=... to cross-build.
set(_mdf_default_arch "")
if(EXISTS /proc/cpuinfo)
  file(READ /proc/cpuinfo _mdf_cpuinfo)
  if(_mdf_cpuinfo MATCHES " avx2" AND _mdf_cpuinfo MATCHES " fma")
    set(_mdf_default_arch "x86-64-v3")
  endif()
endif()
set(MDF_MODEL_ARCH "${_mdf_default_arch}" CACHE STRING
    "-march= level for the Eigen engine (empty: compiler default)")

mdf_add_library(mdf_model
  SOURCES
    config.cc
    safetensors.cc
    model_file.cc
    normal_rng.cc
    schedule.cc
    random_init.cc
    weight_precision.cc
    reduced_gemm.cc
    reduced_gemm_bf16.cc
    reduced_gemm_int8.cc
    model.cc
    sampling_job.cc
    anomaly_job.cc
    run_job.cc
    score_calibration.cc
    monitor_calibration.cc
  DEPS
    mdf_common mdf_pointcloud_params absl::status absl::statusor
    absl::strings nlohmann_json::nlohmann_json
  PRIVATE_DEPS
    Eigen3::Eigen OpenSSL::Crypto)
if(MDF_MODEL_ARCH AND CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64")
  target_compile_options(mdf_model PRIVATE -march=${MDF_MODEL_ARCH})
endif()
# Reduced-precision kernels (model/weight_precision.h): reduced_gemm_bf16.cc
# and reduced_gemm_int8.cc carry AVX512-BF16 / AVX512-VNNI / AVX-VNNI in
# per-function target attributes and are otherwise compiled like the rest,
# so the library still runs on any CPU of MDF_MODEL_ARCH: the model picks
# them at load when the CPU has them (__builtin_cpu_supports).

mdf_add_executable(mdf_model_tool
  SOURCES mdf_model_tool.cc
  DEPS mdf_model mdf_common absl::flags absl::flags_parse)

if(MDF_BUILD_TRAINING)
  mdf_add_required_subdirectory(train)
endif()
