// Golden files for the torch-free parity check of the Eigen engine
// (tests/model/train/golden_parity_test.cc): a tiny random-weight model made
// by the torch modules plus inputs and the torch outputs for every parity
// case.
//
//   mdf_train golden --out_dir tests/testdata
//
// writes tests/testdata/tiny_model.safetensors (model file, TinyConfig of
// model/random_init.h, torch init perturbed so LayerNorm affines and biases
// are non-trivial) and tests/testdata/tiny_golden.json:
//   {"tolerance": 1e-4, "seed",
//    "encoder": {"modality", "num_points", "xyz": [N*3], "latent": []},
//    "decoder": {"modality", "level", "latent": [], "x": [n*3], "eps": []},
//    "mdf": [{"num_timesteps", "features": [T*D], "levels": [T*M],
//             "eps": [T*D]}],
//    "ddim": {"num_timesteps", "values", "roles": [T*M] (0 condition,
//             1 target, 2 discard), "steps", "eta", "seed", "initial_noise",
//             "discard_noise", "after_one_step": [T*D], "result": [T*D]},
//    "anomaly": [{"mode": "sweeping"|"global", "num_timesteps", "values",
//                 "levels", "draws", "eps", "scores": [T*M]}]}
#ifndef MDF_MODEL_TRAIN_GOLDEN_H_
#define MDF_MODEL_TRAIN_GOLDEN_H_

#include <cstdint>
#include <string>

#include "absl/status/status.h"

namespace mdf::train {

inline constexpr char kGoldenModelFile[] = "tiny_model.safetensors";
inline constexpr char kGoldenJsonFile[] = "tiny_golden.json";

// Writes both files into `dir` (created if missing). Deterministic in seed.
absl::Status WriteGoldenFiles(const std::string& dir, uint64_t seed);

}  // namespace mdf::train

#endif  // MDF_MODEL_TRAIN_GOLDEN_H_
