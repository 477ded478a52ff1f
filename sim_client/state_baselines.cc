#include "sim_client/state_baselines.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <numeric>
#include <random>

#include "absl/strings/str_cat.h"
#include "sim_client/offline_eval.h"
#include "sim_client/render.h"

namespace mdf::sim {
namespace {

constexpr int kCandidates = 16;  // nearest keys scored by Chamfer

pointcloud::PointMatrix Frame(const std::vector<float>& all, int index, int n) {
  pointcloud::PointMatrix m(n, 3);
  std::memcpy(m.data(), all.data() + static_cast<size_t>(index) * n * 3,
              static_cast<size_t>(n) * 3 * sizeof(float));
  return m;
}

Eigen::Matrix<float, 1, 9> Key(const pointcloud::PointMatrix& p) {
  Eigen::Matrix<float, 1, 9> k;
  k << p.colwise().mean(), p.colwise().minCoeff(), p.colwise().maxCoeff();
  return k;
}

// Share of `a`'s points within tau of some point of `b`.
double Within(const pointcloud::PointMatrix& a,
              const pointcloud::PointMatrix& b, double tau) {
  const float tau2 = static_cast<float>(tau * tau);
  int hits = 0;
  for (Eigen::Index i = 0; i < a.rows(); ++i) {
    hits += (b.rowwise() - a.row(i)).rowwise().squaredNorm().minCoeff() <= tau2;
  }
  return static_cast<double>(hits) / static_cast<double>(a.rows());
}

}  // namespace

double FScore(const pointcloud::PointMatrix& estimate,
              const pointcloud::PointMatrix& truth, double tau) {
  const double p = Within(estimate, truth, tau);
  const double r = Within(truth, estimate, tau);
  return p + r > 0 ? 2 * p * r / (p + r) : 0.0;
}

absl::StatusOr<StateBaselines> StateBaselines::Build(
    const std::vector<EpisodeRecord>& train, int stride, uint64_t seed) {
  if (stride < 1) return absl::InvalidArgumentError("stride must be >= 1");
  StateBaselines b;
  int n = -1;
  for (const EpisodeRecord& e : train) {
    if (n < 0) n = e.num_points;
    if (e.num_points != n) {
      return absl::InvalidArgumentError(
          absl::StrCat("episode ", e.seed, " has ", e.num_points,
                       " points per cloud, the first one ", n));
    }
    for (int i = 0; i < e.length; i += stride) {
      b.partials_.push_back(Frame(e.pcd_partial, i, n));
      b.fulls_.push_back(Frame(e.pcd_full, i, n));
      b.keys_.push_back(Key(b.partials_.back()));
    }
  }
  if (b.partials_.empty() || n < 1) {
    return absl::InvalidArgumentError("no training frame for the baselines");
  }
  // Pooled offsets from the partial centroid, N drawn uniformly.
  std::mt19937_64 rng(seed);
  b.mean_offsets_.resize(n, 3);
  for (int j = 0; j < n; ++j) {
    const size_t f = rng() % b.fulls_.size();
    const Eigen::RowVector3f c = b.keys_[f].head<3>();
    b.mean_offsets_.row(j) = b.fulls_[f].row(rng() % n) - c;
  }
  return b;
}

pointcloud::PointMatrix StateBaselines::MeanCloud(
    const pointcloud::PointMatrix& partial) const {
  const Eigen::RowVector3f c = partial.colwise().mean();
  pointcloud::PointMatrix out = mean_offsets_;
  out.rowwise() += c;
  return out;
}

pointcloud::PointMatrix StateBaselines::NearestNeighbour(
    const pointcloud::PointMatrix& partial) const {
  const Eigen::Matrix<float, 1, 9> key = Key(partial);
  std::vector<float> d(keys_.size());
  for (size_t i = 0; i < keys_.size(); ++i) {
    d[i] = (keys_[i] - key).squaredNorm();
  }
  std::vector<int> order(keys_.size());
  std::iota(order.begin(), order.end(), 0);
  const int k = std::min<int>(kCandidates, static_cast<int>(order.size()));
  std::partial_sort(order.begin(), order.begin() + k, order.end(),
                    [&](int a, int b) { return d[a] < d[b]; });
  int best = order[0];
  double best_cd = ChamferDistance(partial, partials_[best]);
  for (int j = 1; j < k; ++j) {
    const double cd = ChamferDistance(partial, partials_[order[j]]);
    if (cd < best_cd) {
      best_cd = cd;
      best = order[j];
    }
  }
  pointcloud::PointMatrix out = fulls_[best];
  const Eigen::RowVector3f shift = key.head<3>() - keys_[best].head<3>();
  out.rowwise() += shift;
  return out;
}

absl::Status WriteHoleFigure(const std::string& path,
                             const std::vector<HolePanel>& panels,
                             double half_width, double surface_z, double z_band,
                             double hole_diameter) {
  constexpr int kPanel = 240;
  if (panels.empty() || half_width <= 0) {
    return absl::InvalidArgumentError("no hole panels to draw");
  }
  RgbImage img;
  img.width = static_cast<int>(panels.size()) * kPanel;
  img.height = 2 * kPanel;
  img.rgb.assign(static_cast<size_t>(img.width) * img.height * 3, 255);
  auto put = [&](int x, int y, const uint8_t* c, int size) {
    for (int dy = 0; dy < size; ++dy) {
      for (int dx = 0; dx < size; ++dx) {
        const int px = x + dx, py = y + dy;
        if (px < 0 || py < 0 || px >= img.width || py >= img.height) continue;
        uint8_t* p = &img.rgb[(static_cast<size_t>(py) * img.width + px) * 3];
        std::copy(c, c + 3, p);
      }
    }
  };
  const uint8_t green[3] = {30, 150, 60}, blue[3] = {40, 80, 200},
                grey[3] = {170, 170, 170};
  const double scale = kPanel / (2 * half_width);
  for (size_t k = 0; k < panels.size(); ++k) {
    const HolePanel& p = panels[k];
    for (int row = 0; row < 2; ++row) {
      const int x0 = static_cast<int>(k) * kPanel, y0 = row * kPanel;
      for (int i = 0; i < kPanel; ++i) {
        put(x0 + i, y0, grey, 1);
        put(x0, y0 + i, grey, 1);
      }
      // The true hole outline.
      for (int a = 0; a < 360; ++a) {
        const double r = 0.5 * hole_diameter * scale;
        put(x0 + kPanel / 2 + static_cast<int>(r * std::cos(a * M_PI / 180)),
            y0 + kPanel / 2 - static_cast<int>(r * std::sin(a * M_PI / 180)),
            grey, 1);
      }
      const pointcloud::PointMatrix& c = row == 0 ? p.truth : p.estimate;
      for (Eigen::Index i = 0; i < c.rows(); ++i) {
        const double dx = c(i, 0) - p.centre.x(), dy = c(i, 1) - p.centre.y();
        if (std::abs(dx) > half_width || std::abs(dy) > half_width ||
            std::abs(c(i, 2) - surface_z) > z_band) {
          continue;
        }
        put(x0 + kPanel / 2 + static_cast<int>(dx * scale) - 1,
            y0 + kPanel / 2 - static_cast<int>(dy * scale) - 1,
            row == 0 ? green : blue, 3);
      }
    }
  }
  return WritePng(path, img);
}

}  // namespace mdf::sim
