// Shared helpers for tests/model: tiny random models and random windows.
#ifndef MDF_TESTS_MODEL_TEST_UTIL_H_
#define MDF_TESTS_MODEL_TEST_UTIL_H_

#include <cstdint>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "gtest/gtest.h"
#include "model/model.h"
#include "model/random_init.h"

namespace mdf::testing {

inline std::shared_ptr<const Model> TinyModel(uint64_t seed = 1) {
  ModelFile file;
  file.config = TinyConfig();
  file.tensors = RandomWeights(file.config, seed);
  absl::StatusOr<std::shared_ptr<const Model>> model =
      Model::FromFile(std::move(file));
  EXPECT_TRUE(model.ok()) << model.status();
  return model.ok() ? *model : nullptr;
}

// A window with random features and levels, owning its memory.
struct OwnedWindow {
  int T = 0;
  std::vector<float> features;
  std::vector<int32_t> levels;
  WindowRef ref() const { return {T, features.data(), levels.data()}; }
};

inline OwnedWindow RandomWindow(const ModelConfig& c, int T, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<float> normal;
  std::uniform_int_distribution<int32_t> level(0,
                                               c.schedule.num_train_steps - 1);
  OwnedWindow w;
  w.T = T;
  w.features.resize(size_t(T) * c.feature_dim());
  for (float& v : w.features) v = normal(rng);
  w.levels.resize(size_t(T) * c.num_modalities());
  for (int32_t& v : w.levels) v = level(rng);
  return w;
}

inline std::string TempPath(const std::string& name) {
  return ::testing::TempDir() + "/" + name;
}

}  // namespace mdf::testing

#endif  // MDF_TESTS_MODEL_TEST_UTIL_H_
