mdf_add_test(pointcloud_preprocess_test SOURCES preprocess_test.cc
  DEPS mdf::mdf_pointcloud mdf::mdf_common_testing)
