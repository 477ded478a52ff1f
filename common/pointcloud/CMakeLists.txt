# mdf_pointcloud: crop → voxel grid → FPS for camera clouds (simulator and
# server). PCL components without VTK/MPI only (TOOLCHAIN.md).
find_package(PCL 1.13 REQUIRED COMPONENTS common filters kdtree search)

mdf_add_library(mdf_pointcloud
  SOURCES preprocess.cc
  DEPS Eigen3::Eigen absl::status absl::statusor nlohmann_json::nlohmann_json
  PRIVATE_DEPS absl::strings ${PCL_LIBRARIES})
target_include_directories(mdf_pointcloud SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
target_compile_definitions(mdf_pointcloud PRIVATE ${PCL_DEFINITIONS})
