# MDF Serve: gRPC serving of Multimodal Diffusion Forcing models for robots.
#
# Layers (dependencies point down only, DESIGN.md §3):
#   common/      mdf_common        status helpers, logging
#                mdf_common_grpc   absl::Status <-> grpc::Status (the one edge)
#                mdf_pointcloud    camera-cloud preprocessing (PCL), shared by
#                                  sim_client/ and server/ (+ _params, no PCL,
#                                  for model/)
#   proto/       mdf_proto         generated messages + gRPC stubs
#   model/       mdf_model         Eigen inference engine (no gRPC, no torch)
#   model/train/ mdf_train         libtorch trainer/exporter (MDF_BUILD_TRAINING)
#   server/      mdf_serving, mdf_server
#   client/      mdf_client, mdfctl, mdf_load
#   sim_client/  mdf_sim, mdf_sim_client (MDF_BUILD_SIM)
cmake_minimum_required(VERSION 3.25)
project(mdf VERSION 0.1.0 LANGUAGES C CXX)  # C: PCL's VTK config needs it.

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
list(APPEND CMAKE_MODULE_PATH "${CMAKE_CURRENT_SOURCE_DIR}/cmake")

find_package(Torch QUIET)
find_package(Bullet QUIET)

option(MDF_BUILD_TESTS "Build GoogleTest tests" ON)
option(MDF_BUILD_BENCH "Build Google Benchmark benchmarks" ON)
option(MDF_BUILD_TRAINING "Build the libtorch trainer (model/train/)" ${Torch_FOUND})
option(MDF_BUILD_SIM "Build the Bullet simulated robot cell (sim_client/)" ${BULLET_FOUND})
option(MDF_WERROR "Treat warnings in project code as errors" ON)
set(MDF_SANITIZE "" CACHE STRING
    "Sanitizers for project code, e.g. 'address;undefined' or 'thread'")
option(MDF_BUILD_FUZZ
       "Build the libFuzzer targets (tests/fuzz/, docs/fuzzing.md; clang)" OFF)

include(MdfHelpers)
if(MDF_SANITIZE)
  list(JOIN MDF_SANITIZE "," _mdf_san)
  add_compile_options(-fsanitize=${_mdf_san} -fno-omit-frame-pointer)
  add_link_options(-fsanitize=${_mdf_san})
endif()
if(MDF_BUILD_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "MDF_BUILD_FUZZ needs clang (libFuzzer), got "
                        "${CMAKE_CXX_COMPILER_ID}: configure a fresh build "
                        "directory with CC=clang CXX=clang++ (scripts/fuzz.sh)")
  endif()
  if(MDF_SANITIZE)
    message(FATAL_ERROR "MDF_BUILD_FUZZ brings its own sanitizers "
                        "(address, undefined); leave MDF_SANITIZE empty")
  endif()
  # Coverage hooks + ASan/UBSan in every project object; the fuzz targets
  # add -fsanitize=fuzzer at link (libFuzzer's main). UBSan findings abort,
  # so the fuzzer records them as crashes.
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined
                      -fno-sanitize-recover=undefined -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

find_package(absl CONFIG REQUIRED)
find_package(Protobuf CONFIG QUIET)
if(NOT Protobuf_FOUND)
  find_package(Protobuf REQUIRED)
endif()
find_package(gRPC CONFIG REQUIRED)
find_package(Eigen3 3.4 CONFIG REQUIRED NO_MODULE)
find_package(spdlog CONFIG REQUIRED)
find_package(nlohmann_json CONFIG REQUIRED)
find_package(Threads REQUIRED)

if(MDF_BUILD_TESTS)
  find_package(GTest CONFIG REQUIRED)
  enable_testing()
  include(GoogleTest)
endif()

add_subdirectory(common)
add_subdirectory(proto)
# Every folder is required (a missing one is a configure error, never a
# silently smaller build); the options choose the optional layers.
mdf_add_required_subdirectory(model)
mdf_add_required_subdirectory(server)
mdf_add_required_subdirectory(client)
if(MDF_BUILD_SIM)
  mdf_add_required_subdirectory(sim_client)
endif()
if(MDF_BUILD_BENCH)
  mdf_add_required_subdirectory(bench)
endif()
if(MDF_BUILD_FUZZ)
  # A clang-only warning that gcc (the project's compiler, -Werror) does not
  # have: SessionRegistry keeps a metrics pointer it does not use yet. Kept
  # a warning in the fuzz build rather than failing it.
  target_compile_options(mdf_serving PRIVATE -Wno-error=unused-private-field)
endif()
if(MDF_BUILD_TESTS)
  add_subdirectory(tests)
elseif(MDF_BUILD_FUZZ)
  enable_testing()
  add_subdirectory(tests/fuzz)
endif()

message(STATUS "MDF: tests=${MDF_BUILD_TESTS} bench=${MDF_BUILD_BENCH} "
               "training=${MDF_BUILD_TRAINING} sim=${MDF_BUILD_SIM} "
               "sanitize='${MDF_SANITIZE}' fuzz=${MDF_BUILD_FUZZ} "
               "build=${CMAKE_BUILD_TYPE}")
