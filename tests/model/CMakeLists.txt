# Unit tests of the Eigen engine and the model file (label unit, fast).
foreach(_t config safetensors model_file schedule model sampling_job
           anomaly_job forward_alloc)
  mdf_add_test(${_t}_test SOURCES ${_t}_test.cc
    DEPS mdf::mdf_model mdf::mdf_common_testing LABELS unit)
endforeach()
