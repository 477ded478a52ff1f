# Tests of model/train/ (the libtorch trainer). Everything but the golden
# check needs MDF_BUILD_TRAINING (Torch + libhdf5 found).

# The Eigen engine against torch-made goldens in tests/testdata/ (no torch
# needed, so it runs in every build; regenerate with `mdf_train golden
# --out_dir tests/testdata`). Without its files the configure fails.
mdf_require_test_data(golden_parity_test
  tests/testdata/tiny_golden.json tests/testdata/tiny_model.safetensors)
mdf_add_test(golden_parity_test SOURCES golden_parity_test.cc
  DEPS mdf::mdf_model mdf::mdf_common_testing nlohmann_json::nlohmann_json
  LABELS parity)

if(MDF_BUILD_TRAINING AND TARGET mdf_train_data)
  find_package(HDF5 COMPONENTS C REQUIRED)
  mdf_add_test(h5_dataset_test SOURCES h5_dataset_test.cc
    DEPS mdf::mdf_train_data mdf::mdf_common_testing ${HDF5_C_LIBRARIES}
    LABELS unit)
  target_include_directories(h5_dataset_test SYSTEM PRIVATE ${HDF5_INCLUDE_DIRS})
  mdf_add_test(synth_test SOURCES synth_test.cc
    DEPS mdf::mdf_train_data mdf::mdf_common_testing LABELS unit)
  mdf_add_test(probe_test SOURCES probe_test.cc
    DEPS mdf::mdf_probe mdf::mdf_train_data mdf::mdf_model
         mdf::mdf_common_testing
    LABELS unit)
  mdf_add_test(calibrate_test SOURCES calibrate_test.cc
    DEPS mdf::mdf_calibrate mdf::mdf_train_data mdf::mdf_model
         mdf::mdf_common_testing
    LABELS unit)
endif()

if(MDF_BUILD_TRAINING AND TARGET mdf_train)
  mdf_add_test(parity_test SOURCES parity_test.cc
    DEPS mdf::mdf_train mdf::mdf_model mdf::mdf_common_testing
    LABELS parity TIMEOUT 300)
  mdf_add_test(shipped_parity_test SOURCES shipped_parity_test.cc
    DEPS mdf::mdf_train mdf::mdf_model mdf::mdf_common_testing
    LABELS parity)
endif()

if(MDF_BUILD_TRAINING AND TARGET mdf_train)
  # Trains a small MDF inside each case (~70 s on 2 idle cores, two torch
  # threads; run serially, since side by side they oversubscribe the cores
  # and take ~8 min each): label `learning`, excluded from the default test
  # command (scripts/test.sh), run by CI as its own step.
  mdf_add_test(learning_test SOURCES learning_test.cc
    DEPS mdf::mdf_train mdf::mdf_train_data mdf::mdf_model
         mdf::mdf_common_testing
    LABELS learning TIMEOUT 1800 RUN_SERIAL)
endif()

if(MDF_BUILD_TRAINING AND TARGET mdf_train)
  mdf_add_test(trainer_test SOURCES trainer_test.cc
    DEPS mdf::mdf_train mdf::mdf_train_data mdf::mdf_model
         mdf::mdf_common_testing
    LABELS unit)
endif()

if(MDF_BUILD_TRAINING AND TARGET mdf_train)
  # Two-rank Gloo groups on 127.0.0.1, one thread per rank (~10 s: the
  # timeout cases wait out 2 s timeouts).
  mdf_add_test(distributed_test SOURCES distributed_test.cc
    DEPS mdf::mdf_train mdf::mdf_common_testing
    LABELS unit)
endif()

if(MDF_BUILD_TRAINING AND TARGET mdf_train AND TARGET mdf_train_cli)
  # Two `mdf_train` processes per case (one per rank) on 127.0.0.1: run each
  # case alone, so the ranks do not compete with other tests for the cores.
  mdf_add_test(data_parallel_test SOURCES data_parallel_test.cc
    DEPS mdf::mdf_train mdf::mdf_train_data mdf::mdf_common_testing
    LABELS unit TIMEOUT 300 RUN_SERIAL)
  add_dependencies(data_parallel_test mdf_train_cli)
endif()

if(MDF_BUILD_TRAINING AND TARGET mdf_train)
  mdf_add_test(level_sampler_test SOURCES level_sampler_test.cc
    DEPS mdf::mdf_train mdf::mdf_common_testing
    LABELS unit)
endif()
