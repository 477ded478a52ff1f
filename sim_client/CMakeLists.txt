# mdf_sim: the Bullet KUKA iiwa peg-insertion cell. No dependency
# on model/, server/ or the proto (DESIGN.md §3).
#
# Bullet must be the double-precision build: Debian ships both, and the
# top-level find_package(Bullet) picks the single-precision config. Mixing
# BT_USE_DOUBLE_PRECISION with the float libraries is an ABI error, so use
# the bullet-float64 pkg-config module (sim_anchors.md §0).
find_package(PkgConfig REQUIRED)
pkg_check_modules(BULLET64 REQUIRED IMPORTED_TARGET bullet-float64)
find_package(PNG REQUIRED)
set(HDF5_PREFER_PARALLEL FALSE)
find_package(HDF5 REQUIRED COMPONENTS C)

add_library(mdf_bullet64 INTERFACE)
target_link_libraries(mdf_bullet64 INTERFACE PkgConfig::BULLET64)
# Bullet headers are not warning-clean under -Wpedantic.
get_target_property(_bt_inc PkgConfig::BULLET64 INTERFACE_INCLUDE_DIRECTORIES)
target_include_directories(mdf_bullet64 SYSTEM INTERFACE ${_bt_inc})

mdf_add_library(mdf_sim
  SOURCES world.cc controller.cc camera.cc cell.cc expert.cc dataset.cc render.cc
          plot.cc score_plot.cc eval_stats.cc
  DEPS mdf_bullet64 mdf::mdf_common mdf::mdf_pointcloud Eigen3::Eigen
       absl::status absl::statusor nlohmann_json::nlohmann_json
  PRIVATE_DEPS absl::strings ${HDF5_C_LIBRARIES} PNG::PNG)
target_include_directories(mdf_sim SYSTEM PRIVATE ${HDF5_C_INCLUDE_DIRS})
target_compile_definitions(mdf_sim PRIVATE ${HDF5_C_DEFINITIONS})

mdf_add_executable(mdf_sim_main
  SOURCES main.cc
  DEPS mdf::mdf_sim mdf::mdf_common absl::flags absl::flags_parse
       absl::flags_usage absl::str_format Threads::Threads)
set_target_properties(mdf_sim_main PROPERTIES OUTPUT_NAME mdf_sim)

# Closed-loop runner: the robot side over gRPC (client/ only, never the model
# or the server). A separate target so the collector and its tests need no
# gRPC.
mdf_add_library(mdf_sim_runner
  SOURCES closed_loop.cc offline_eval.cc anomaly_injection.cc anomaly_sweep.cc
          state_baselines.cc
  DEPS mdf::mdf_sim mdf::mdf_client mdf::mdf_proto nlohmann_json::nlohmann_json
  PRIVATE_DEPS mdf::mdf_common absl::strings absl::str_format
               absl::synchronization absl::time Threads::Threads)
mdf_add_executable(mdf_sim_client
  SOURCES mdf_sim_client_main.cc
  DEPS mdf_sim_runner mdf::mdf_client mdf::mdf_common absl::flags
       absl::flags_parse absl::flags_reflection absl::flags_usage
       absl::strings absl::time)
mdf_add_executable(mdf_offline_eval
  SOURCES mdf_offline_eval_main.cc
  DEPS mdf_sim_runner mdf::mdf_client mdf::mdf_common mdf::mdf_model absl::flags
       absl::flags_parse absl::flags_usage absl::strings absl::time)
