# model/train/: the libtorch trainer (DESIGN.md §3). Only added when
# MDF_BUILD_TRAINING is ON (Torch found); torch stays out of every other
# folder.
#   mdf_train_data  HDF5 dataset reader/writer + synthetic generator (no torch)
#   mdf_train       torch modules, DDIM/anomaly in torch, import/export,
#                   trainer, its data-parallel process group (c10d Gloo),
#                   torch forward for the benchmark
#   mdf_calibrate   monitor-score calibration from demos (no torch)
#   mdf_train_cli   the `mdf_train` executable (synth | ae | mdf | calibrate | probe)
find_package(HDF5 COMPONENTS C QUIET)
if(NOT HDF5_FOUND)
  message(WARNING "model/train: libhdf5 not found (apt libhdf5-dev); "
                  "the trainer is not built")
  return()
endif()

mdf_add_library(mdf_train_data
  SOURCES h5_dataset.cc synth.cc
  DEPS mdf_common absl::status absl::statusor absl::strings
       nlohmann_json::nlohmann_json
  PRIVATE_DEPS ${HDF5_C_LIBRARIES})
target_include_directories(mdf_train_data SYSTEM PRIVATE ${HDF5_INCLUDE_DIRS})
target_compile_definitions(mdf_train_data PRIVATE ${HDF5_DEFINITIONS})

# `mdf_train calibrate`: HDF5 + the Eigen engine, no torch.
mdf_add_library(mdf_calibrate
  SOURCES calibrate.cc
  DEPS mdf_model mdf_train_data mdf_common absl::status absl::statusor
       absl::strings)

# `mdf_train probe`: linear probe of a cloud latent (HDF5 + engine, no torch).
mdf_add_library(mdf_probe
  SOURCES probe.cc
  DEPS mdf_model mdf_train_data mdf_common absl::status absl::statusor
       absl::strings Eigen3::Eigen)

# Translation units that include torch take ~30 s each: keep them few.
mdf_add_library(mdf_train
  SOURCES torch_modules.cc trainer.cc level_sampler.cc golden.cc torch_forward.cc
          distributed.cc
  DEPS mdf_model mdf_train_data mdf_common absl::status absl::statusor
       absl::strings absl::str_format absl::time ${TORCH_LIBRARIES})
# distributed.cc: libtorch's c10d headers declare ProcessGroupGloo under
# USE_C10D_GLOO, which the torch target defines (Debian's libtorch is built
# with Gloo); they include the Gloo headers of libgloo-dev.

mdf_add_executable(mdf_train_cli
  SOURCES mdf_train_main.cc
  DEPS mdf_train mdf_calibrate mdf_probe mdf_train_data mdf_common absl::flags absl::flags_parse
       absl::flags_usage absl::strings)
set_target_properties(mdf_train_cli PROPERTIES OUTPUT_NAME mdf_train)
