#include "model/model.h"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <random>

#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/random_init.h"
#include "tests/model/test_util.h"

namespace mdf {
namespace {

using ::mdf::testing::IsOk;
using ::mdf::testing::OwnedWindow;
using ::mdf::testing::RandomWindow;
using ::mdf::testing::StatusIs;
using ::testing::HasSubstr;

// ---------------------------------------------------------------------------
// A deliberately naive reference, written straight from ARCHITECTURE.md with
// scalar loops in double. It shares no code with model.cc.
using Vec = std::vector<double>;

class NaiveMdf {
 public:
  NaiveMdf(const ModelConfig& c, const TensorMap& t) : c_(c), t_(t) {}

  Vec Linear(const std::string& name, const Vec& x) const {
    const Tensor& w = t_.at(name + ".weight");
    const Tensor& b = t_.at(name + ".bias");
    const int out = w.shape[0], in = w.shape[1];
    EXPECT_EQ(static_cast<int>(x.size()), in) << name;
    Vec y(out);
    for (int o = 0; o < out; ++o) {
      double s = b.data[o];
      for (int i = 0; i < in; ++i) s += w.data[o * in + i] * x[i];
      y[o] = s;
    }
    return y;
  }

  Vec LayerNorm(const std::string& name, const Vec& x) const {
    const Tensor& w = t_.at(name + ".weight");
    const Tensor& b = t_.at(name + ".bias");
    double mean = 0, var = 0;
    for (double v : x) mean += v;
    mean /= x.size();
    for (double v : x) var += (v - mean) * (v - mean);
    var /= x.size();
    Vec y(x.size());
    for (size_t i = 0; i < x.size(); ++i) {
      y[i] = (x[i] - mean) / std::sqrt(var + 1e-5) * w.data[i] + b.data[i];
    }
    return y;
  }

  static Vec Sinusoidal(double s, int dim) {
    const int h = dim / 2;
    Vec e(dim);
    for (int j = 0; j < h; ++j) {
      const double f = std::exp(-std::log(10000.0) * j / h);
      e[j] = std::sin(s * f);
      e[h + j] = std::cos(s * f);
    }
    return e;
  }

  static double Silu(double v) { return v / (1 + std::exp(-v)); }

  Vec NoiseEmbedding(int k) const {
    Vec a = Linear("mdf.noise_emb.fc1",
                   Sinusoidal(k, c_.transformer.noise_embed_dim));
    for (double& v : a) v = Silu(v);
    return Linear("mdf.noise_emb.fc2", a);
  }

  // ε̂ [T, D] of one window.
  std::vector<float> Eps(const OwnedWindow& w) const {
    const int T = w.T, D = c_.feature_dim(), M = c_.num_modalities();
    const int d = c_.transformer.d_model, H = c_.transformer.num_heads;
    const int dh = d / H;
    std::vector<Vec> h(T);
    for (int t = 0; t < T; ++t) {
      Vec token;
      int off = 0;
      for (int m = 0; m < M; ++m) {
        for (int j = 0; j < c_.modalities[m].feature_dim; ++j) {
          token.push_back(w.features[t * D + off + j]);
        }
        off += c_.modalities[m].feature_dim;
        const Vec e = NoiseEmbedding(w.levels[t * M + m]);
        token.insert(token.end(), e.begin(), e.end());
      }
      h[t] = Linear("mdf.in_proj", token);
      const Vec pos = Sinusoidal(t, d);
      for (int i = 0; i < d; ++i) h[t][i] += pos[i];
    }
    for (int l = 0; l < c_.transformer.num_layers; ++l) {
      const std::string b = "mdf.blocks." + std::to_string(l) + ".";
      std::vector<Vec> qkv(T);
      for (int t = 0; t < T; ++t) {
        qkv[t] = Linear(b + "attn.qkv", LayerNorm(b + "ln1", h[t]));
      }
      for (int t = 0; t < T; ++t) {
        Vec cat(d, 0.0);
        for (int hd = 0; hd < H; ++hd) {
          Vec score(T);
          double mx = -1e300;
          for (int s = 0; s < T; ++s) {
            double dot = 0;
            for (int i = 0; i < dh; ++i) {
              dot += qkv[t][hd * dh + i] * qkv[s][d + hd * dh + i];
            }
            score[s] = dot / std::sqrt(static_cast<double>(dh));
            mx = std::max(mx, score[s]);
          }
          double z = 0;
          for (double& v : score) z += (v = std::exp(v - mx));
          for (int s = 0; s < T; ++s) {
            for (int i = 0; i < dh; ++i) {
              cat[hd * dh + i] += score[s] / z * qkv[s][2 * d + hd * dh + i];
            }
          }
        }
        const Vec a = Linear(b + "attn.proj", cat);
        for (int i = 0; i < d; ++i) h[t][i] += a[i];
      }
      for (int t = 0; t < T; ++t) {
        Vec f = Linear(b + "fc1", LayerNorm(b + "ln2", h[t]));
        for (double& v : f) v = 0.5 * v * (1 + std::erf(v / std::sqrt(2.0)));
        const Vec g = Linear(b + "fc2", f);
        for (int i = 0; i < d; ++i) h[t][i] += g[i];
      }
    }
    std::vector<float> out;
    for (int t = 0; t < T; ++t) {
      const Vec e = Linear("mdf.out_proj", LayerNorm("mdf.ln_f", h[t]));
      out.insert(out.end(), e.begin(), e.end());
    }
    return out;
  }

  Vec Encode(const std::string& m, const ModalityConfig& mc,
             const std::vector<float>& xyz) const {
    const std::string p = "pcd." + m + ".encoder.";
    Vec g(PcdConfig::kEncoderWidths[2], -1e300);
    for (size_t i = 0; i < xyz.size() / 3; ++i) {
      Vec x(3);
      for (int k = 0; k < 3; ++k) {
        x[k] = (xyz[i * 3 + k] - mc.cloud_center[k]) / mc.cloud_scale;
      }
      Vec a = LayerNorm(p + "ln1", Linear(p + "fc1", x));
      for (double& v : a) v = std::max(v, 0.0);
      Vec b = LayerNorm(p + "ln2", Linear(p + "fc2", a));
      for (double& v : b) v = std::max(v, 0.0);
      const Vec c = LayerNorm(p + "ln3", Linear(p + "fc3", b));
      for (size_t j = 0; j < g.size(); ++j) g[j] = std::max(g[j], c[j]);
    }
    return Linear(p + "head", g);
  }

  Vec DecoderEps(const std::string& m, const std::vector<float>& z,
                 const float* x, int k) const {
    const std::string p = "pcd." + m + ".decoder.";
    const Vec te = Sinusoidal(k, c_.pcd.decoder_time_dim);
    Vec u(3 + z.size() + te.size());
    for (int i = 0; i < 3; ++i) u[i] = x[i];
    for (size_t i = 0; i < z.size(); ++i) u[3 + i] = z[i];
    for (size_t i = 0; i < te.size(); ++i) u[3 + z.size() + i] = te[i];
    for (const char* l : {"fc1", "fc2", "fc3"}) {
      u = Linear(p + l, u);
      for (double& v : u) v = Silu(v);
    }
    return Linear(p + "fc4", u);
  }

 private:
  const ModelConfig& c_;
  const TensorMap& t_;
};
// ---------------------------------------------------------------------------

class ModelTest : public ::testing::Test {
 protected:
  void SetUp() override {
    config_ = TinyConfig();
    tensors_ = RandomWeights(config_, 11);
    ModelFile f{config_, tensors_, ""};
    model_ = *Model::FromFile(std::move(f));
  }

  std::vector<std::vector<float>> Run(const std::vector<OwnedWindow>& ws) {
    std::vector<WindowRef> refs;
    std::vector<std::vector<float>> out;
    std::vector<float*> ptrs;
    for (const OwnedWindow& w : ws) {
      refs.push_back(w.ref());
      out.emplace_back(size_t(w.T) * config_.feature_dim());
    }
    for (auto& o : out) ptrs.push_back(o.data());
    EXPECT_THAT(model_->PredictNoise(refs, ptrs, &ws_), IsOk());
    return out;
  }

  static float MaxAbsDiff(const std::vector<float>& a,
                          const std::vector<float>& b) {
    EXPECT_EQ(a.size(), b.size());
    float m = 0;
    for (size_t i = 0; i < a.size(); ++i)
      m = std::max(m, std::abs(a[i] - b[i]));
    return m;
  }

  ModelConfig config_;
  TensorMap tensors_;
  std::shared_ptr<const Model> model_;
  ForwardWorkspace ws_;
};

TEST_F(ModelTest, ForwardMatchesNaiveReferenceWithin1e4) {
  const NaiveMdf naive(config_, tensors_);
  const std::vector<OwnedWindow> windows = {
      RandomWindow(config_, 6, 1), RandomWindow(config_, 3, 2),
      RandomWindow(config_, 1, 3), RandomWindow(config_, 5, 4)};
  const auto eps = Run(windows);
  for (size_t b = 0; b < windows.size(); ++b) {
    const std::vector<float> ref = naive.Eps(windows[b]);
    EXPECT_LE(MaxAbsDiff(eps[b], ref), 1e-4f) << "window " << b;
  }
  // Not trivially zero.
  EXPECT_GT(std::abs(eps[0][0]) + std::abs(eps[0][1]), 1e-3f);
}

TEST_F(ModelTest, ForwardIsDeterministic) {
  const std::vector<OwnedWindow> windows = {RandomWindow(config_, 6, 5),
                                            RandomWindow(config_, 2, 6)};
  const auto a = Run(windows);
  const auto b = Run(windows);
  EXPECT_EQ(a, b);
}

TEST_F(ModelTest, WindowAloneEqualsWindowInMixedBatch) {
  const OwnedWindow target = RandomWindow(config_, 4, 7);
  const auto alone = Run({target});
  std::vector<OwnedWindow> batch;
  for (int i = 0; i < 10; ++i) {
    batch.push_back(i == 5 ? target
                           : RandomWindow(config_, 1 + i % 6, 100 + i));
  }
  const auto mixed = Run(batch);
  EXPECT_LE(MaxAbsDiff(alone[0], mixed[5]), 1e-5f);
  // Stronger than required: every row runs the same kernel sequence, so the
  // result is bit-identical (model.h promises this).
  EXPECT_EQ(alone[0], mixed[5]);
}

TEST_F(ModelTest, ShortWindowIgnoresOtherWindowsContent) {
  // T < t_max: keys of other (longer) windows must not leak in.
  const OwnedWindow short_w = RandomWindow(config_, 2, 8);
  const auto a = Run({RandomWindow(config_, 6, 9), short_w});
  const auto b = Run({RandomWindow(config_, 6, 10), short_w});
  EXPECT_LE(MaxAbsDiff(a[1], b[1]), 1e-5f);
  // And the short window's own prefix is not what a longer window with the
  // same prefix computes (bidirectional attention sees the extra tokens).
  OwnedWindow longer = RandomWindow(config_, 6, 11);
  std::copy(short_w.features.begin(), short_w.features.end(),
            longer.features.begin());
  std::copy(short_w.levels.begin(), short_w.levels.end(),
            longer.levels.begin());
  const auto c = Run({longer});
  std::vector<float> prefix(c[0].begin(), c[0].begin() + a[1].size());
  EXPECT_GT(MaxAbsDiff(prefix, a[1]), 1e-4f);
}

TEST_F(ModelTest, WorkspaceStopsGrowingAfterWarmup) {
  const std::vector<OwnedWindow> windows = {RandomWindow(config_, 6, 1),
                                            RandomWindow(config_, 6, 2)};
  Run(windows);
  const size_t cap = ws_.capacity_bytes();
  EXPECT_GT(cap, 0u);
  Run(windows);
  Run({RandomWindow(config_, 3, 3)});
  EXPECT_EQ(ws_.capacity_bytes(), cap);
}

TEST_F(ModelTest, RejectsBadWindows) {
  OwnedWindow w = RandomWindow(config_, 3, 1);
  std::vector<float> out(6 * config_.feature_dim());
  float* ptr = out.data();
  WindowRef ref = w.ref();
  ref.num_timesteps = 7;  // > t_max 6
  EXPECT_THAT(model_->PredictNoise({&ref, 1}, {&ptr, 1}, &ws_),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("window 0: num_timesteps 7")));
  ref = w.ref();
  w.levels[4] = 1000;
  EXPECT_THAT(model_->PredictNoise({&ref, 1}, {&ptr, 1}, &ws_),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("level 1000 at cell 4")));
  EXPECT_THAT(model_->PredictNoise({&ref, 1}, {}, &ws_),
              StatusIs(absl::StatusCode::kInvalidArgument));
  EXPECT_THAT(model_->PredictNoise({&ref, 1}, {&ptr, 1}, nullptr),
              StatusIs(absl::StatusCode::kInvalidArgument));
  EXPECT_THAT(model_->PredictNoise({}, {}, &ws_), IsOk());
}

std::vector<float> RandomCloud(int n, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<float> normal(0.0f, 0.05f);
  std::vector<float> xyz(size_t(n) * 3);
  for (int i = 0; i < n; ++i) {
    xyz[i * 3] = 0.5f + normal(rng);
    xyz[i * 3 + 1] = normal(rng);
    xyz[i * 3 + 2] = 0.2f + normal(rng);
  }
  return xyz;
}

TEST_F(ModelTest, EncoderMatchesNaiveAndIsPermutationInvariant) {
  const std::vector<float> xyz = RandomCloud(16, 3);
  absl::StatusOr<std::vector<float>> z = model_->EncodeCloud(0, xyz, 16);
  ASSERT_THAT(z, IsOk());
  ASSERT_EQ(z->size(), 4u);
  const Vec ref = NaiveMdf(config_, tensors_)
                      .Encode("pcd_partial", config_.modalities[0], xyz);
  for (int i = 0; i < 4; ++i) EXPECT_NEAR((*z)[i], ref[i], 1e-4) << i;
  // Shuffle points.
  std::vector<int> perm(16);
  std::iota(perm.begin(), perm.end(), 0);
  std::shuffle(perm.begin(), perm.end(), std::mt19937(5));
  std::vector<float> shuffled(xyz.size());
  for (int i = 0; i < 16; ++i) {
    std::copy_n(&xyz[perm[i] * 3], 3, &shuffled[i * 3]);
  }
  absl::StatusOr<std::vector<float>> z2 = model_->EncodeCloud(0, shuffled, 16);
  ASSERT_THAT(z2, IsOk());
  for (int i = 0; i < 4; ++i) EXPECT_NEAR((*z)[i], (*z2)[i], 1e-6) << i;
  // Batched variant agrees.
  const std::span<const float> clouds[] = {xyz, shuffled};
  auto both = model_->EncodeClouds(0, clouds);
  ASSERT_THAT(both, IsOk());
  EXPECT_EQ((*both)[0], *z);
}

TEST_F(ModelTest, EncoderRejectsBadInput) {
  const std::vector<float> xyz = RandomCloud(4, 1);
  EXPECT_THAT(model_->EncodeCloud(1, xyz, 4),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("not a point cloud")));
  EXPECT_THAT(model_->EncodeCloud(0, xyz, 5),
              StatusIs(absl::StatusCode::kInvalidArgument));
  std::vector<float> bad = xyz;
  bad[5] = std::nanf("");
  EXPECT_THAT(model_->EncodeCloud(0, bad, 4),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("point 1 is not finite")));
}

TEST_F(ModelTest, DecoderEpsMatchesNaive) {
  const std::vector<float> z = {0.3f, -0.1f, 0.7f, 0.0f};
  const std::vector<float> x = {0.1f, -0.2f, 0.5f, 1.0f, 0.0f, -1.0f};
  auto eps = model_->DecoderEps(0, z, x, 321);
  ASSERT_THAT(eps, IsOk());
  const NaiveMdf naive(config_, tensors_);
  for (int p = 0; p < 2; ++p) {
    const Vec ref = naive.DecoderEps("pcd_partial", z, &x[p * 3], 321);
    for (int k = 0; k < 3; ++k) EXPECT_NEAR((*eps)[p * 3 + k], ref[k], 1e-4);
  }
}

TEST_F(ModelTest, DecoderShapeAndDeterminismPerSeed) {
  const std::vector<float> z = {0.3f, -0.1f, 0.7f, 0.0f};
  auto a = model_->DecodeCloud(0, z, 37, 10, 0.0f, 5);
  auto b = model_->DecodeCloud(0, z, 37, 10, 0.0f, 5);
  auto c = model_->DecodeCloud(0, z, 37, 10, 0.0f, 6);
  auto d = model_->DecodeCloud(0, z, 37, 10, 1.0f, 5);
  ASSERT_THAT(a, IsOk());
  ASSERT_THAT(d, IsOk());
  EXPECT_EQ(a->size(), 37u * 3);
  EXPECT_EQ(*a, *b);
  EXPECT_NE(*a, *c);
  EXPECT_NE(*a, *d);
  for (float v : *a) EXPECT_TRUE(std::isfinite(v));
  EXPECT_THAT(model_->DecodeCloud(0, z, 0, 10, 0.0f, 5),
              StatusIs(absl::StatusCode::kInvalidArgument));
  EXPECT_THAT(model_->DecodeCloud(0, {}, 8, 10, 0.0f, 5),
              StatusIs(absl::StatusCode::kInvalidArgument));
}

TEST_F(ModelTest, NormalizeRoundTrips) {
  const std::vector<float> raw = {1.0f, 2.0f, 3.0f};
  std::vector<float> norm(3), back(3);
  ASSERT_THAT(model_->NormalizeFeature(1, raw, norm), IsOk());
  EXPECT_FLOAT_EQ(norm[1], (2.0f - 1.0f) / 3.0f);
  ASSERT_THAT(model_->DenormalizeFeature(1, norm, back), IsOk());
  for (int i = 0; i < 3; ++i) EXPECT_NEAR(back[i], raw[i], 1e-6);
  EXPECT_THAT(model_->NormalizeFeature(2, raw, norm),
              StatusIs(absl::StatusCode::kInvalidArgument));
}

TEST_F(ModelTest, ForwardFlopsScalesWithTokens) {
  EXPECT_GT(model_->ForwardFlops(6), 5.9 * model_->ForwardFlops(1));
}

}  // namespace
}  // namespace mdf
