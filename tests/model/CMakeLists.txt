# Unit tests of the Eigen engine and the model file (label unit, fast).
foreach(_t config safetensors model_file schedule model sampling_job normal_rng
           anomaly_job score_calibration monitor_calibration
           hostile_model_file reduced_precision)
  mdf_add_test(${_t}_test SOURCES ${_t}_test.cc
    DEPS mdf::mdf_model mdf::mdf_common_testing LABELS unit)
endforeach()

# Interposes malloc to count allocations, which clashes with the sanitizers'
# own allocator: only in plain builds.
if(NOT MDF_SANITIZE AND NOT MDF_BUILD_FUZZ)
  mdf_add_test(forward_alloc_test SOURCES forward_alloc_test.cc
    DEPS mdf::mdf_model mdf::mdf_common_testing LABELS unit)
endif()

# The reduced-precision weight paths against fp32 on every shipped model.
mdf_add_test(shipped_precision_test SOURCES shipped_precision_test.cc
  DEPS mdf::mdf_model mdf::mdf_common_testing LABELS parity)

# model/train/'s tests (the golden check in every build, the rest with
# MDF_BUILD_TRAINING).
mdf_add_required_subdirectory(train)
