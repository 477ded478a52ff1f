# The serving core without gRPC (unit), then the gRPC layer over a real
# loopback server (integration).
foreach(_t scheduler model_manager monitor serving_core session
           request_builder)
  mdf_add_test(${_t}_test SOURCES ${_t}_test.cc
    DEPS mdf::mdf_serving mdf::mdf_common_testing LABELS unit)
endforeach()

foreach(_t grpc_service hostile_input privileged hardening)
  mdf_add_test(${_t}_test SOURCES ${_t}_test.cc
    DEPS mdf::mdf_grpc_service mdf::mdf_client mdf::mdf_common_testing
    LABELS integration TIMEOUT 120)
endforeach()
mdf_add_test(raw_cloud_test
  SOURCES raw_cloud_test.cc
  DEPS mdf::mdf_grpc_service mdf::mdf_pointcloud mdf::mdf_common_testing
  LABELS integration
  TIMEOUT 120)
mdf_add_test(call_timer_test
  SOURCES call_timer_test.cc
  DEPS mdf::mdf_grpc_service mdf::mdf_common_testing
  LABELS unit)
mdf_add_test(monitoring_test
  SOURCES monitoring_test.cc
  DEPS mdf::mdf_grpc_service mdf::mdf_common_testing
  LABELS integration
  TIMEOUT 120)

# The real mdf_server binary as a subprocess (SIGTERM, flags).
mdf_add_test(sigterm_drain_test
  SOURCES sigterm_drain_test.cc
  DEPS mdf::mdf_client mdf::mdf_model mdf::mdf_common_testing
  LABELS integration
  TIMEOUT 60)
add_dependencies(sigterm_drain_test mdf_server)
