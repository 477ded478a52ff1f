#include "model/train/probe.h"

#include <cmath>
#include <memory>
#include <span>
#include <utility>

#include "Eigen/Dense"
#include "absl/strings/str_cat.h"
#include "common/status_macros.h"
#include "model/model.h"
#include "model/train/h5_dataset.h"

namespace mdf::train {
namespace {

// Rows of one split: latent features, partial-cloud centroid, hole xy.
struct Rows {
  std::vector<std::vector<float>> latent;
  std::vector<Eigen::Vector2d> centroid;
  std::vector<Eigen::Vector2d> hole;           // Bore centre (the target).
  std::vector<Eigen::Vector2d> wall_centroid;  // pcd_full below the top.
  std::vector<std::vector<float>> proprio;     // Empty rows without proprio.
  std::vector<Eigen::Vector2d> action;         // Expert's next action, x y.
};

// Mean x, y of the cloud points with z < z_max; false when there is none.
bool CentroidBelow(const float* xyz, int64_t n, float z_max,
                   Eigen::Vector2d* out) {
  Eigen::Vector2d sum = Eigen::Vector2d::Zero();
  int64_t count = 0;
  for (int64_t i = 0; i < n; ++i) {
    if (xyz[3 * i + 2] < z_max) {
      sum += Eigen::Vector2d(xyz[3 * i], xyz[3 * i + 1]);
      ++count;
    }
  }
  if (count == 0) return false;
  *out = sum / static_cast<double>(count);
  return true;
}

// The hole centre from the privileged cloud: a least-squares circle fit
// (Kåsa: x² + y² + D x + E y + F = 0, linear in D, E, F) to the bore-wall
// points — those with z inside the bore band and within `gate` of the
// centre, refitted once around the first fit. The bore points lie exactly on
// the hole's circle, so the fit is exact to float precision (a peg inside
// the bore adds its own circle, within the 0.25 mm radial clearance of the
// hole's centre). The walls' centroid, the target before session 9, is not:
// pcd_full samples each episode's fixture surface at random, and the mean
// of ~300 wall points is off by ~2 mm per axis. False when fewer than 6
// points pass the gate.
bool BoreCentre(const float* xyz, int64_t n, float z_lo, float z_hi,
                double gate, Eigen::Vector2d* out) {
  std::vector<Eigen::Vector2d> band;
  for (int64_t i = 0; i < n; ++i) {
    const float z = xyz[3 * i + 2];
    if (z > z_lo && z < z_hi) band.emplace_back(xyz[3 * i], xyz[3 * i + 1]);
  }
  if (band.size() < 6) return false;
  Eigen::Vector2d centre = Eigen::Vector2d::Zero();
  for (const Eigen::Vector2d& p : band) centre += p;
  centre /= static_cast<double>(band.size());
  for (int pass = 0; pass < 2; ++pass) {
    std::vector<Eigen::Vector2d> ring;
    for (const Eigen::Vector2d& p : band) {
      if ((p - centre).norm() < gate) ring.push_back(p);
    }
    if (ring.size() < 6) return false;
    Eigen::MatrixXd a(static_cast<Eigen::Index>(ring.size()), 3);
    Eigen::VectorXd b(a.rows());
    for (Eigen::Index i = 0; i < a.rows(); ++i) {
      const Eigen::Vector2d& p = ring[static_cast<size_t>(i)];
      a.row(i) << p.x(), p.y(), 1.0;
      b[i] = -p.squaredNorm();
    }
    const Eigen::Vector3d def = a.colPivHouseholderQr().solve(b);
    centre = Eigen::Vector2d(-0.5 * def[0], -0.5 * def[1]);
    if (!centre.allFinite()) return false;
  }
  *out = centre;
  return true;
}

absl::StatusOr<Rows> Collect(const Model& model, int m,
                             const std::vector<Episode>& episodes,
                             const ProbeOptions& o) {
  Rows rows;
  const ModalityConfig& mc = model.config().modalities[m];
  int used = 0;
  for (const Episode& e : episodes) {
    if (o.max_episodes > 0 && used >= o.max_episodes) break;
    ++used;
    const auto cloud = e.obs.find(o.modality);
    const auto full = e.obs.find("pcd_full");
    if (cloud == e.obs.end()) {
      return absl::InvalidArgumentError(
          absl::StrCat(e.name, " has no obs/", o.modality));
    }
    if (full == e.obs.end()) {
      return absl::FailedPreconditionError(
          absl::StrCat(e.name, " has no obs/pcd_full (the probe target)"));
    }
    const FloatArray& c = cloud->second;
    const FloatArray& f = full->second;
    if (c.shape.size() != 3 || c.shape[2] != 3 || f.shape.size() != 3 ||
        f.shape[2] != 3) {
      return absl::InvalidArgumentError(
          absl::StrCat(e.name, ": clouds must be [L, N, 3]"));
    }
    const int64_t n = c.shape[1];
    const int64_t nf = f.shape[1];
    for (int64_t t = 0; t < e.num_samples; t += std::max(1, o.stride)) {
      const float* xyz = c.data.data() + t * n * 3;
      Eigen::Vector2d hole, centroid, wall_centroid;
      const float* full_xyz = f.data.data() + t * nf * 3;
      if (!BoreCentre(full_xyz, nf, o.fixture_top_z - o.hole_depth + 0.001f,
                      o.fixture_top_z - 0.002f, o.bore_gate_m, &hole) ||
          !CentroidBelow(full_xyz, nf, o.fixture_top_z - 0.002f,
                         &wall_centroid)) {
        continue;
      }
      if (!CentroidBelow(xyz, n, o.fixture_top_z + 0.002f, &centroid)) {
        centroid.setZero();  // Fixture hidden: the probe sees the zeros.
      }
      MDF_ASSIGN_OR_RETURN(
          std::vector<float> raw,
          model.EncodeCloud(m, std::span<const float>(xyz, n * 3),
                            static_cast<int>(n)));
      std::vector<float> normalized(mc.feature_dim);
      MDF_RETURN_IF_ERROR(model.NormalizeFeature(m, raw, normalized));
      rows.latent.push_back(std::move(normalized));
      rows.centroid.push_back(centroid);
      rows.hole.push_back(hole);
      rows.wall_centroid.push_back(wall_centroid);
      std::vector<float> proprio;
      if (const auto p = e.obs.find("proprio"); p != e.obs.end()) {
        const int64_t dim = p->second.row_size();
        proprio.assign(p->second.data.begin() + t * dim,
                       p->second.data.begin() + (t + 1) * dim);
      }
      rows.proprio.push_back(std::move(proprio));
      const int64_t adim = e.actions.row_size();
      rows.action.emplace_back(adim >= 2 ? e.actions.data[t * adim] : 0.0f,
                               adim >= 2 ? e.actions.data[t * adim + 1] : 0.0f);
    }
  }
  return rows;
}

Eigen::MatrixXd WithBias(const Eigen::MatrixXd& x) {
  Eigen::MatrixXd out(x.rows(), x.cols() + 1);
  out << x, Eigen::VectorXd::Ones(x.rows());
  return out;
}

// Ridge fit on standardized train features (bias unpenalized), scored on
// valid.
ProbeFit Fit(std::string target, std::string name,
             const Eigen::MatrixXd& x_train, const Eigen::MatrixXd& y_train,
             const Eigen::MatrixXd& x_valid, const Eigen::MatrixXd& y_valid,
             double ridge) {
  ProbeFit fit;
  fit.target = std::move(target);
  fit.features = std::move(name);
  fit.dims = static_cast<int>(x_train.cols());
  Eigen::MatrixXd pred;
  if (x_train.cols() == 0) {
    pred = y_train.colwise().mean().replicate(y_valid.rows(), 1);
  } else {
    const Eigen::RowVectorXd mu = x_train.colwise().mean();
    Eigen::RowVectorXd sd =
        ((x_train.rowwise() - mu).array().square().colwise().mean())
            .sqrt()
            .matrix();
    for (Eigen::Index j = 0; j < sd.size(); ++j) {
      if (!(sd[j] > 1e-12)) sd[j] = 1.0;
    }
    auto standardize = [&](const Eigen::MatrixXd& x) {
      return WithBias(
          ((x.rowwise() - mu).array().rowwise() / sd.array()).matrix());
    };
    const Eigen::MatrixXd a = standardize(x_train);
    Eigen::MatrixXd gram = a.transpose() * a;
    const double scale = static_cast<double>(a.rows());
    for (Eigen::Index j = 0; j + 1 < gram.rows(); ++j) {
      gram(j, j) += ridge * scale;
    }
    const Eigen::MatrixXd w = gram.ldlt().solve(a.transpose() * y_train);
    pred = standardize(x_valid) * w;
  }
  const Eigen::MatrixXd err = pred - y_valid;
  const Eigen::RowVectorXd y_mean = y_valid.colwise().mean();
  const Eigen::RowVectorXd ss_tot =
      (y_valid.rowwise() - y_mean).array().square().colwise().sum();
  const Eigen::RowVectorXd ss_res = err.array().square().colwise().sum();
  fit.r2_x = 1.0 - ss_res[0] / ss_tot[0];
  fit.r2_y = 1.0 - ss_res[1] / ss_tot[1];
  fit.rmse_mm = 1e3 * std::sqrt(err.array().square().mean());
  return fit;
}

struct Matrices {
  Eigen::MatrixXd latent, centroid, hole, proprio, action, wall_centroid;
};

Matrices ToMatrices(const Rows& r) {
  const Eigen::Index n = static_cast<Eigen::Index>(r.hole.size());
  const Eigen::Index d =
      r.latent.empty() ? 0 : static_cast<Eigen::Index>(r.latent[0].size());
  const Eigen::Index dp =
      r.proprio.empty() ? 0 : static_cast<Eigen::Index>(r.proprio[0].size());
  Matrices out{Eigen::MatrixXd(n, d), Eigen::MatrixXd(n, 2),
               Eigen::MatrixXd(n, 2), Eigen::MatrixXd(n, dp),
               Eigen::MatrixXd(n, 2), Eigen::MatrixXd(n, 2)};
  for (Eigen::Index i = 0; i < n; ++i) {
    for (Eigen::Index j = 0; j < d; ++j) out.latent(i, j) = r.latent[i][j];
    for (Eigen::Index j = 0; j < dp; ++j) {
      out.proprio(i, j) = j < static_cast<Eigen::Index>(r.proprio[i].size())
                              ? r.proprio[i][j]
                              : 0.0;
    }
    out.centroid.row(i) = r.centroid[i].transpose();
    out.hole.row(i) = r.hole[i].transpose();
    out.action.row(i) = r.action[i].transpose();
    out.wall_centroid.row(i) = r.wall_centroid[i].transpose();
  }
  return out;
}

}  // namespace

absl::StatusOr<ProbeReport> ProbeLatent(const ProbeOptions& options) {
  MDF_ASSIGN_OR_RETURN(std::shared_ptr<const Model> model,
                       Model::Load(options.model_path));
  MDF_ASSIGN_OR_RETURN(const int m,
                       model->config().ModalityIndex(options.modality));
  if (model->config().modalities[m].kind != ModalityKind::kPointCloud) {
    return absl::InvalidArgumentError(
        absl::StrCat(options.modality, " is not a point-cloud modality"));
  }
  MDF_ASSIGN_OR_RETURN(DatasetEpisodes data,
                       ReadDatasetShards(options.data_path));
  MDF_ASSIGN_OR_RETURN(Rows train, Collect(*model, m, data.train, options));
  MDF_ASSIGN_OR_RETURN(Rows valid, Collect(*model, m, data.valid, options));
  const int d = model->config().modalities[m].feature_dim;
  if (static_cast<int>(train.hole.size()) < d + 2 || valid.hole.size() < 2) {
    return absl::FailedPreconditionError(absl::StrCat(
        "too few frames to fit the probe: ", train.hole.size(), " train, ",
        valid.hole.size(), " valid (need > ", d + 1, " train, 2 valid)"));
  }
  const Matrices tr = ToMatrices(train), va = ToMatrices(valid);
  ProbeReport report;
  report.train_frames = static_cast<int>(train.hole.size());
  report.valid_frames = static_cast<int>(valid.hole.size());
  const Eigen::MatrixXd none_tr(tr.hole.rows(), 0);
  const Eigen::MatrixXd none_va(va.hole.rows(), 0);
  report.fits.push_back(Fit("hole_xy", "latent", tr.latent, tr.hole, va.latent,
                            va.hole, options.ridge));
  report.fits.push_back(Fit("hole_xy", "partial_centroid", tr.centroid, tr.hole,
                            va.centroid, va.hole, options.ridge));
  report.fits.push_back(Fit("hole_xy", "mean", none_tr, tr.hole, none_va,
                            va.hole, options.ridge));
  auto concat = [](const Eigen::MatrixXd& a, const Eigen::MatrixXd& b) {
    Eigen::MatrixXd out(a.rows(), a.cols() + b.cols());
    out << a, b;
    return out;
  };
  report.fits.push_back(
      Fit("action_xy", "latent+proprio", concat(tr.latent, tr.proprio),
          tr.action, concat(va.latent, va.proprio), va.action, options.ridge));
  report.fits.push_back(Fit("action_xy", "proprio", tr.proprio, tr.action,
                            va.proprio, va.action, options.ridge));
  report.fits.push_back(Fit("action_xy", "mean", none_tr, tr.action, none_va,
                            va.action, options.ridge));
  report.fits.push_back(Fit("hole_xy", "full_wall_centroid", tr.wall_centroid,
                            tr.hole, va.wall_centroid, va.hole, options.ridge));
  return report;
}

}  // namespace mdf::train
