# The pipeline is checked against PCL itself (the farthest-point sampler must
# choose exactly what pcl::FarthestPointSampling chooses), so the test sees
# PCL's headers and libraries too.
find_package(PCL 1.13 QUIET REQUIRED COMPONENTS common filters kdtree search)
mdf_add_test(pointcloud_preprocess_test SOURCES preprocess_test.cc
  DEPS mdf::mdf_pointcloud mdf::mdf_common_testing ${PCL_LIBRARIES})
target_include_directories(pointcloud_preprocess_test SYSTEM PRIVATE
  ${PCL_INCLUDE_DIRS})
target_compile_definitions(pointcloud_preprocess_test PRIVATE ${PCL_DEFINITIONS})
