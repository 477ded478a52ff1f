# mdf_pointcloud: crop → voxel grid → FPS for camera clouds (simulator and
# server). PCL components without VTK/MPI only (TOOLCHAIN.md).
# Optional for server-only builds (the container image): without PCL the
# target is absent and the simulator (which needs it) is skipped.
find_package(PCL 1.13 QUIET COMPONENTS common filters kdtree search)
if(NOT PCL_FOUND)
  message(STATUS "MDF: PCL not found; mdf_pointcloud (and the simulator) skipped")
  return()
endif()

mdf_add_library(mdf_pointcloud
  SOURCES preprocess.cc
  DEPS Eigen3::Eigen absl::status absl::statusor nlohmann_json::nlohmann_json
  PRIVATE_DEPS absl::strings ${PCL_LIBRARIES})
target_include_directories(mdf_pointcloud SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
target_compile_definitions(mdf_pointcloud PRIVATE ${PCL_DEFINITIONS})
