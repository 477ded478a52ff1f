# Only when the simulator is built (MDF_BUILD_SIM, needs Bullet).
if(NOT MDF_BUILD_SIM)
  return()
endif()
mdf_add_test(sim_world_test SOURCES world_test.cc
  DEPS mdf::mdf_sim mdf::mdf_common_testing)
mdf_add_test(sim_cell_test SOURCES cell_test.cc
  DEPS mdf::mdf_sim mdf::mdf_common_testing Threads::Threads TIMEOUT 300)
mdf_add_test(sim_dataset_test SOURCES dataset_test.cc
  DEPS mdf::mdf_sim mdf::mdf_common_testing)
mdf_add_test(sim_plot_test SOURCES plot_test.cc
  DEPS mdf::mdf_sim mdf::mdf_common_testing)
# ~100 full expert episodes: minutes on one core.
mdf_add_test(sim_expert_test SOURCES expert_test.cc
  DEPS mdf::mdf_sim mdf::mdf_common_testing LABELS slow TIMEOUT 1800)

# Closed loop over a real loopback gRPC server (needs client/ and server/).
mdf_add_test(sim_closed_loop_test SOURCES closed_loop_test.cc
  DEPS mdf_sim_runner mdf::mdf_grpc_service mdf::mdf_client mdf::mdf_model
       mdf::mdf_common_testing
  LABELS integration TIMEOUT 300)
# Sim path vs server path of raw camera clouds (no gRPC needed).
mdf_add_test(sim_raw_cloud_parity_test SOURCES raw_cloud_parity_test.cc
  DEPS mdf_sim_runner mdf::mdf_serving mdf::mdf_model mdf::mdf_common_testing
  LABELS unit TIMEOUT 300)
mdf_add_test(sim_monitoring_loop_test SOURCES monitoring_loop_test.cc
  DEPS mdf_sim_runner mdf::mdf_grpc_service mdf::mdf_client mdf::mdf_model
       mdf::mdf_common_testing
  LABELS integration TIMEOUT 300)
mdf_add_test(sim_state_baselines_test SOURCES state_baselines_test.cc
  DEPS mdf_sim_runner mdf::mdf_common_testing LABELS unit)
mdf_add_test(sim_anomaly_sweep_test SOURCES anomaly_sweep_test.cc
  DEPS mdf_sim_runner mdf::mdf_common_testing LABELS unit)
mdf_add_test(sim_offline_eval_test SOURCES offline_eval_test.cc
  DEPS mdf_sim_runner mdf::mdf_grpc_service mdf::mdf_client mdf::mdf_model
       mdf::mdf_common_testing
  LABELS integration TIMEOUT 300)
