if(NOT TARGET mdf_client OR NOT TARGET mdf_grpc_service)
  return()
endif()

mdf_add_test(mdf_client_test
  SOURCES mdf_client_test.cc
  DEPS mdf::mdf_client mdf::mdf_grpc_service mdf::mdf_common_testing
  LABELS integration
  TIMEOUT 60)

mdf_add_test(tls_test
  SOURCES tls_test.cc
  DEPS mdf::mdf_client mdf::mdf_grpc_service mdf::mdf_common_testing
  LABELS integration
  TIMEOUT 60)
