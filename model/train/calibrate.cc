#include "model/train/calibrate.h"

#include <algorithm>
#include <span>
#include <utility>

#include "absl/strings/str_cat.h"
#include "common/logging.h"
#include "common/status_macros.h"
#include "model/model_file.h"

namespace mdf::train {
namespace {

absl::Status Invalid(const Episode& e, const std::string& array,
                     const std::string& what) {
  return absl::InvalidArgumentError(
      absl::StrCat(e.name, "/", array, ": ", what));
}

}  // namespace

absl::StatusOr<FeatureSequence> FeaturizeEpisode(const Model& model,
                                                 const Episode& e) {
  const ModelConfig& config = model.config();
  const int M = config.num_modalities(), D = config.feature_dim();
  const int64_t L = e.num_samples;
  FeatureSequence out;
  out.num_frames = static_cast<int>(L);
  out.features.assign(static_cast<size_t>(L) * D, 0.0f);
  out.observed.assign(static_cast<size_t>(L) * M, 0);
  std::vector<float> feature;
  auto put = [&](int64_t i, int m, std::span<const float> f) {
    std::copy(f.begin(), f.end(),
              out.features.begin() + i * D + config.feature_offset(m));
    out.observed[static_cast<size_t>(i) * M + m] = 1;
  };
  for (int m = 0; m < M; ++m) {
    const ModalityConfig& mc = config.modalities[m];
    feature.resize(mc.feature_dim);
    if (mc.name == "action") {
      if (e.actions.row_size() != mc.raw_dim) {
        return Invalid(e, "actions",
                       absl::StrCat("has ", e.actions.row_size(),
                                    " dims, expected ", mc.raw_dim));
      }
      // Frame i carries the action executed in the period ending at it.
      for (int64_t i = 1; i < L; ++i) {
        std::span<const float> raw(&e.actions.data[(i - 1) * mc.raw_dim],
                                   mc.raw_dim);
        MDF_RETURN_IF_ERROR(model.NormalizeFeature(m, raw, feature));
        put(i, m, feature);
      }
      continue;
    }
    if (mc.name == "reward") {
      if (mc.raw_dim != 1) {
        return Invalid(e, "rewards",
                       absl::StrCat("model reward has ", mc.raw_dim, " dims"));
      }
      // rewards[i] is of the state actions[i] reached, i.e. of frame i+1
      // (the reward a robot reports with that frame); frame 0 has none.
      for (int64_t i = 1; i < L; ++i) {
        MDF_RETURN_IF_ERROR(
            model.NormalizeFeature(m, {&e.rewards[i - 1], 1}, feature));
        put(i, m, feature);
      }
      continue;
    }
    const auto it = e.obs.find(mc.name);
    if (it == e.obs.end()) continue;  // Never observed in this dataset.
    const FloatArray& a = it->second;
    const std::string array = absl::StrCat("obs/", mc.name);
    if (mc.kind == ModalityKind::kPointCloud) {
      if (a.shape.size() != 3 || a.shape[1] != mc.num_points ||
          a.shape[2] != 3) {
        return Invalid(e, array,
                       absl::StrCat("must be [L, ", mc.num_points,
                                    ", 3] (the model's point count)"));
      }
      const int64_t n = a.row_size();
      for (int64_t i = 0; i < L; ++i) {
        MDF_ASSIGN_OR_RETURN(
            std::vector<float> latent,
            model.EncodeCloud(m, std::span<const float>(&a.data[i * n], n),
                              mc.num_points));
        MDF_RETURN_IF_ERROR(model.NormalizeFeature(m, latent, latent));
        put(i, m, latent);
      }
    } else {
      if (a.row_size() != mc.raw_dim) {
        return Invalid(
            e, array,
            absl::StrCat("has ", a.row_size(), " dims, expected ", mc.raw_dim));
      }
      for (int64_t i = 0; i < L; ++i) {
        std::span<const float> raw(&a.data[i * mc.raw_dim], mc.raw_dim);
        MDF_RETURN_IF_ERROR(model.NormalizeFeature(m, raw, feature));
        put(i, m, feature);
      }
    }
  }
  return out;
}

absl::StatusOr<CalibrateReport> CalibrateModelFile(
    const CalibrateOptions& options) {
  if (options.split != "valid" && options.split != "train" &&
      options.split != "all") {
    return absl::InvalidArgumentError(absl::StrCat(
        "split must be 'valid', 'train' or 'all', got '", options.split, "'"));
  }
  MDF_ASSIGN_OR_RETURN(ModelFile file, ReadModelFile(options.model_path));
  ModelConfig config = file.config;
  TensorMap tensors = file.tensors;
  MDF_ASSIGN_OR_RETURN(std::shared_ptr<const Model> model,
                       Model::FromFile(std::move(file)));
  MDF_ASSIGN_OR_RETURN(DatasetEpisodes data,
                       ReadDatasetShards(options.data_path));
  std::vector<const Episode*> selected;
  auto take = [&](const std::vector<Episode>& split) {
    for (const Episode& e : split) {
      if (e.success || options.include_failures) selected.push_back(&e);
    }
  };
  if (options.split != "train") take(data.valid);
  if (options.split != "valid") take(data.train);
  if (options.max_episodes > 0 &&
      selected.size() > static_cast<size_t>(options.max_episodes)) {
    selected.resize(options.max_episodes);
  }
  if (selected.empty()) {
    return absl::FailedPreconditionError(absl::StrCat(
        options.data_path, ": no ",
        options.include_failures ? "" : "successful ", "episode in split '",
        options.split,
        "' (a dataset without /mask/valid has every demo in train: use "
        "--split=all with held-out data)"));
  }
  CalibrateReport report;
  std::vector<FeatureSequence> sequences;
  for (const Episode* e : selected) {
    MDF_ASSIGN_OR_RETURN(FeatureSequence s, FeaturizeEpisode(*model, *e));
    report.frames += s.num_frames;
    sequences.push_back(std::move(s));
  }
  report.episodes = static_cast<int>(sequences.size());
  MonitorCalibrationOptions mo = options.monitor;
  mo.source["data"] = options.data_path;
  mo.source["split"] = options.split;
  mo.source["include_failures"] = options.include_failures;
  mo.source["episodes"] = report.episodes;
  mo.source["frames"] = report.frames;
  mo.source["tool"] = "mdf_train calibrate";
  spdlog::info("calibrate: {} episodes, {} frames, windows {}", report.episodes,
               report.frames, nlohmann::json(mo.windows).dump());
  MDF_ASSIGN_OR_RETURN(report.calibrations,
                       CalibrateMonitor(*model, sequences, mo));
  for (const MonitorCalibration& c : report.calibrations) {
    std::erase_if(
        config.monitor_calibration,
        [&](const MonitorCalibration& old) { return old.window == c.window; });
    config.monitor_calibration.push_back(c);
  }
  std::sort(config.monitor_calibration.begin(),
            config.monitor_calibration.end(),
            [](const MonitorCalibration& a, const MonitorCalibration& b) {
              return a.window < b.window;
            });
  report.out_path =
      options.out_path.empty() ? options.model_path : options.out_path;
  MDF_RETURN_IF_ERROR(WriteModelFile(report.out_path, config, tensors));
  return report;
}

}  // namespace mdf::train
