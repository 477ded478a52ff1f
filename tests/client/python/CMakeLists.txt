# The Python client's tests (client/python): pytest against the real
# mdf_server binary, run by run_pytest.sh, which first installs mdf_client
# into a virtual environment with the documented command. python_test_helper
# writes the served test model and is the C++ client of the interop checks.
mdf_add_executable(python_test_helper
  SOURCES python_test_helper.cc
  DEPS mdf::mdf_client mdf::mdf_serving mdf::mdf_model mdf::mdf_pointcloud
       GTest::gtest absl::flags absl::flags_parse absl::flags_usage)
target_include_directories(python_test_helper PRIVATE ${PROJECT_SOURCE_DIR})

# Sanitizer and fuzz builds test the C++ side only.
if(MDF_SANITIZE OR MDF_BUILD_FUZZ)
  return()
endif()
# Exit 77 = skipped (Debian's python3-grpcio, -protobuf, -numpy, -pytest or
# -venv missing: scripts/install-deps.sh python installs them).
add_test(NAME python_client_pytest
         COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/run_pytest.sh)
set_tests_properties(python_client_pytest PROPERTIES
  LABELS integration
  TIMEOUT 300
  SKIP_RETURN_CODE 77
  ENVIRONMENT "MDF_BUILD_DIR=${PROJECT_BINARY_DIR}")
