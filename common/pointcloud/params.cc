#include "common/pointcloud/params.h"

#include <cmath>

#include "absl/strings/str_cat.h"

namespace mdf::pointcloud {
namespace {

nlohmann::json Vec(const std::array<float, 3>& v) { return {v[0], v[1], v[2]}; }

absl::Status Invalid(absl::string_view what) {
  return absl::InvalidArgumentError(absl::StrCat("pointcloud params: ", what));
}

}  // namespace

void to_json(nlohmann::json& j, const PreprocessParams& p) {
  j = nlohmann::json{{"crop_min", Vec(p.crop_min)},
                     {"crop_max", Vec(p.crop_max)},
                     {"voxel_size", p.voxel_size},
                     {"outlier_neighbors", p.outlier_neighbors},
                     {"outlier_std_ratio", p.outlier_std_ratio},
                     {"num_points", p.num_points},
                     {"seed", p.seed}};
}

void from_json(const nlohmann::json& j, PreprocessParams& p) {
  auto vec = [&](const char* key, std::array<float, 3>& out) {
    if (!j.contains(key)) return;
    const auto& a = j.at(key);
    if (!a.is_array() || a.size() != 3) {
      throw nlohmann::json::type_error::create(
          302, absl::StrCat(key, " must be an array of 3 numbers"), &a);
    }
    for (int i = 0; i < 3; ++i) out[i] = a.at(i).get<float>();
  };
  vec("crop_min", p.crop_min);
  vec("crop_max", p.crop_max);
  if (j.contains("voxel_size")) p.voxel_size = j.at("voxel_size").get<float>();
  if (j.contains("outlier_neighbors")) {
    p.outlier_neighbors = j.at("outlier_neighbors").get<int>();
  }
  if (j.contains("outlier_std_ratio")) {
    p.outlier_std_ratio = j.at("outlier_std_ratio").get<float>();
  }
  if (j.contains("num_points")) p.num_points = j.at("num_points").get<int>();
  if (j.contains("seed")) p.seed = j.at("seed").get<uint32_t>();
}

absl::Status ValidateParams(const PreprocessParams& p) {
  if (p.num_points < 1) {
    return Invalid(absl::StrCat("num_points must be >= 1, got ", p.num_points));
  }
  for (int k = 0; k < 3; ++k) {
    if (!std::isfinite(p.crop_min[k]) || !std::isfinite(p.crop_max[k])) {
      return Invalid("crop_min and crop_max must be finite");
    }
    if (p.crop_min[k] > p.crop_max[k]) {
      return Invalid(absl::StrCat("crop_min > crop_max on axis ", k, " (",
                                  p.crop_min[k], " > ", p.crop_max[k], ")"));
    }
  }
  if (!std::isfinite(p.voxel_size)) {
    return Invalid("voxel_size must be finite");
  }
  if (p.outlier_neighbors < 0) {
    return Invalid(absl::StrCat("outlier_neighbors must be >= 0, got ",
                                p.outlier_neighbors));
  }
  if (p.outlier_neighbors > 0 &&
      !(std::isfinite(p.outlier_std_ratio) && p.outlier_std_ratio > 0.0f)) {
    return Invalid(absl::StrCat("outlier_std_ratio must be > 0, got ",
                                p.outlier_std_ratio));
  }
  return absl::OkStatus();
}

absl::StatusOr<PreprocessParams> ParamsFromJson(const nlohmann::json& j) {
  if (!j.is_object()) return Invalid("must be a JSON object");
  PreprocessParams p;
  try {
    p = j.get<PreprocessParams>();
  } catch (const nlohmann::json::exception& e) {
    return Invalid(e.what());
  }
  if (absl::Status s = ValidateParams(p); !s.ok()) return s;
  return p;
}

}  // namespace mdf::pointcloud
