mdf_add_test(mdf_client_test
  SOURCES mdf_client_test.cc
  DEPS mdf::mdf_client mdf::mdf_grpc_service mdf::mdf_common_testing
  LABELS integration
  TIMEOUT 60)

mdf_add_test(retry_test
  SOURCES retry_test.cc
  DEPS mdf::mdf_client
  LABELS unit)

mdf_add_test(tls_test
  SOURCES tls_test.cc
  DEPS mdf::mdf_client mdf::mdf_grpc_service mdf::mdf_common_testing
  LABELS integration
  TIMEOUT 60)

# The real mdfctl / mdf_load binaries against an in-process server.
mdf_add_test(cli_test
  SOURCES cli_test.cc
  DEPS mdf::mdf_grpc_service mdf::mdf_client mdf::mdf_pointcloud
       mdf::mdf_common_testing nlohmann_json::nlohmann_json
  LABELS integration
  TIMEOUT 120)
add_dependencies(cli_test mdfctl mdf_load)

# The Python client (client/python) against the real mdf_server: pytest.
add_subdirectory(python)
