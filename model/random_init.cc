#include "model/random_init.h"

#include <cmath>
#include <random>

#include "model/model_file.h"

namespace mdf {
namespace {

ModalityConfig Vector(const std::string& name, int dim) {
  ModalityConfig m;
  m.name = name;
  m.kind = ModalityKind::kVector;
  m.raw_dim = dim;
  m.feature_dim = dim;
  m.mean.assign(dim, 0.0f);
  m.std.assign(dim, 1.0f);
  return m;
}

ModalityConfig Cloud(const std::string& name, int latent, int points) {
  ModalityConfig m;
  m.name = name;
  m.kind = ModalityKind::kPointCloud;
  m.raw_dim = 3;
  m.feature_dim = latent;
  m.num_points = points;
  m.mean.assign(latent, 0.0f);
  m.std.assign(latent, 1.0f);
  return m;
}

bool EndsWith(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() &&
         s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

}  // namespace

TensorMap RandomWeights(const ModelConfig& config, uint64_t seed) {
  std::mt19937_64 engine(seed);
  std::uniform_real_distribution<double> unit(-1.0, 1.0);
  TensorMap out;
  for (const TensorSpec& spec : ExpectedTensorShapes(config)) {
    Tensor t;
    t.shape = spec.shape;
    t.data.resize(t.num_elements());
    const bool is_norm = spec.name.find(".ln") != std::string::npos;
    const bool is_weight = EndsWith(spec.name, ".weight");
    double center = 0.0, bound;
    if (is_norm) {
      center = is_weight ? 1.0 : 0.0;
      bound = 0.1;
    } else if (is_weight) {
      bound = 1.0 / std::sqrt(static_cast<double>(spec.shape[1]));
    } else {
      bound = 0.05;
    }
    for (float& v : t.data)
      v = static_cast<float>(center + bound * unit(engine));
    out.emplace(spec.name, std::move(t));
  }
  return out;
}

ModelConfig TinyConfig() {
  ModelConfig c;
  c.transformer = {.d_model = 16,
                   .num_layers = 2,
                   .num_heads = 2,
                   .d_ff = 32,
                   .t_max = 6,
                   .noise_embed_dim = 8,
                   .noise_hidden_dim = 8};
  c.pcd.decoder_hidden_dim = 16;
  c.pcd.decoder_time_dim = 8;
  ModalityConfig pcd = Cloud("pcd_partial", 4, 16);
  pcd.mean = {0.1f, -0.2f, 0.0f, 0.3f};
  pcd.std = {1.5f, 0.5f, 1.0f, 2.0f};
  pcd.cloud_center = {0.5f, 0.0f, 0.2f};
  pcd.cloud_scale = 0.1f;
  ModalityConfig wrench = Vector("wrench", 3);
  wrench.mean = {0.0f, 1.0f, -2.0f};
  wrench.std = {2.0f, 3.0f, 0.5f};
  ModalityConfig action = Vector("action", 2);
  action.mean = {0.01f, -0.01f};
  action.std = {0.05f, 0.02f};
  c.modalities = {pcd, wrench, action};
  c.anomaly.levels = {10, 100, 300};
  c.anomaly.draws = 2;
  c.default_sampling_steps = 10;
  c.provenance = {{"generator", "TinyConfig"}};
  return c;
}

ModelConfig ReferenceConfig() {
  ModelConfig c;
  c.transformer = {.d_model = 256,
                   .num_layers = 4,
                   .num_heads = 4,
                   .d_ff = 1024,
                   .t_max = 10,
                   .noise_embed_dim = 128,
                   .noise_hidden_dim = 64};
  c.pcd.decoder_hidden_dim = 128;
  c.pcd.decoder_time_dim = 32;
  c.modalities = {Cloud("pcd_partial", 64, 512), Cloud("pcd_full", 64, 512),
                  Vector("wrench", 6),           Vector("action", 6),
                  Vector("proprio", 16),         Vector("reward", 1)};
  for (int i = 0; i < 2; ++i) {
    c.modalities[i].cloud_center = {0.55f, 0.0f, 0.1f};
    c.modalities[i].cloud_scale = 0.15f;
  }
  // The simulated cell's camera preprocessing (sim_client/cell.cc), so raw
  // camera clouds work against a random reference model too.
  pointcloud::PreprocessParams camera;
  camera.crop_min = {0.35f, -0.30f, 0.003f};
  camera.crop_max = {0.80f, 0.30f, 0.30f};
  camera.voxel_size = 0.004f;
  camera.num_points = 512;
  camera.seed = 0;
  c.modalities[0].preprocessing = camera;
  c.provenance = {{"generator", "ReferenceConfig"}};
  return c;
}

}  // namespace mdf
