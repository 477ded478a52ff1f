#include "sim_client/dataset.h"

#include <algorithm>
#include <numeric>
#include <random>

#include "absl/strings/str_cat.h"
#include "common/status_macros.h"
#include "hdf5.h"

namespace mdf::sim {
namespace {

// RAII for HDF5 identifiers.
class Hid {
 public:
  Hid() = default;
  Hid(hid_t id, herr_t (*close)(hid_t)) : id_(id), close_(close) {}
  ~Hid() { reset(); }
  Hid(Hid&& o) noexcept : id_(o.id_), close_(o.close_) { o.id_ = -1; }
  Hid& operator=(Hid&& o) noexcept {
    if (this != &o) {
      reset();
      id_ = o.id_;
      close_ = o.close_;
      o.id_ = -1;
    }
    return *this;
  }
  hid_t get() const { return id_; }
  bool ok() const { return id_ >= 0; }
  void reset() {
    if (id_ >= 0 && close_ != nullptr) close_(id_);
    id_ = -1;
  }

 private:
  hid_t id_ = -1;
  herr_t (*close_)(hid_t) = nullptr;
};

absl::Status Check(herr_t err, const std::string& what) {
  if (err < 0) return absl::InternalError(absl::StrCat("HDF5: ", what));
  return absl::OkStatus();
}

absl::StatusOr<Hid> Check(Hid h, const std::string& what) {
  if (!h.ok()) return absl::InternalError(absl::StrCat("HDF5: ", what));
  return h;
}

Hid VarStringType() {
  Hid t(H5Tcopy(H5T_C_S1), H5Tclose);
  H5Tset_size(t.get(), H5T_VARIABLE);
  H5Tset_cset(t.get(), H5T_CSET_UTF8);
  return t;
}

absl::Status WriteStringAttr(hid_t obj, const char* name,
                             const std::string& value) {
  Hid type = VarStringType();
  Hid space(H5Screate(H5S_SCALAR), H5Sclose);
  MDF_ASSIGN_OR_RETURN(Hid attr,
                       Check(Hid(H5Acreate2(obj, name, type.get(), space.get(),
                                            H5P_DEFAULT, H5P_DEFAULT),
                                 H5Aclose),
                             name));
  const char* ptr = value.c_str();
  return Check(H5Awrite(attr.get(), type.get(), &ptr), name);
}

template <typename T>
absl::Status WriteScalarAttr(hid_t obj, const char* name, hid_t type, T value) {
  Hid space(H5Screate(H5S_SCALAR), H5Sclose);
  MDF_ASSIGN_OR_RETURN(
      Hid attr, Check(Hid(H5Acreate2(obj, name, type, space.get(), H5P_DEFAULT,
                                     H5P_DEFAULT),
                          H5Aclose),
                      name));
  return Check(H5Awrite(attr.get(), type, &value), name);
}

// Chunked, gzip-compressed dataset (chunks = 16 samples).
absl::Status WriteArray(hid_t parent, const char* name, hid_t mem_type,
                        hid_t file_type, const void* data,
                        const std::vector<hsize_t>& dims) {
  Hid space(
      H5Screate_simple(static_cast<int>(dims.size()), dims.data(), nullptr),
      H5Sclose);
  Hid plist(H5Pcreate(H5P_DATASET_CREATE), H5Pclose);
  // No modification times: the same episodes give a byte-identical file.
  H5Pset_obj_track_times(plist.get(), false);
  std::vector<hsize_t> chunk = dims;
  chunk[0] = std::max<hsize_t>(1, std::min<hsize_t>(dims[0], 16));
  if (dims[0] > 0) {
    H5Pset_chunk(plist.get(), static_cast<int>(chunk.size()), chunk.data());
    if (H5Zfilter_avail(H5Z_FILTER_DEFLATE) > 0) H5Pset_deflate(plist.get(), 4);
  }
  MDF_ASSIGN_OR_RETURN(
      Hid ds, Check(Hid(H5Dcreate2(parent, name, file_type, space.get(),
                                   H5P_DEFAULT, plist.get(), H5P_DEFAULT),
                        H5Dclose),
                    name));
  if (dims[0] == 0) return absl::OkStatus();
  return Check(
      H5Dwrite(ds.get(), mem_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data), name);
}

absl::Status WriteNames(hid_t parent, const char* name,
                        const std::vector<std::string>& names) {
  size_t len = 1;
  for (const auto& n : names) len = std::max(len, n.size());
  std::vector<char> buf(names.size() * len, '\0');
  for (size_t i = 0; i < names.size(); ++i) {
    std::copy(names[i].begin(), names[i].end(), buf.begin() + i * len);
  }
  Hid type(H5Tcopy(H5T_C_S1), H5Tclose);
  H5Tset_size(type.get(), len);
  H5Tset_strpad(type.get(), H5T_STR_NULLPAD);
  const hsize_t dims[1] = {names.size()};
  Hid space(H5Screate_simple(1, dims, nullptr), H5Sclose);
  Hid plist(H5Pcreate(H5P_DATASET_CREATE), H5Pclose);
  H5Pset_obj_track_times(plist.get(), false);
  MDF_ASSIGN_OR_RETURN(
      Hid ds, Check(Hid(H5Dcreate2(parent, name, type.get(), space.get(),
                                   H5P_DEFAULT, plist.get(), H5P_DEFAULT),
                        H5Dclose),
                    name));
  if (names.empty()) return absl::OkStatus();
  return Check(
      H5Dwrite(ds.get(), type.get(), H5S_ALL, H5S_ALL, H5P_DEFAULT, buf.data()),
      name);
}

template <typename T>
absl::StatusOr<std::vector<T>> ReadArray(hid_t parent, const std::string& name,
                                         hid_t mem_type, size_t expected) {
  MDF_ASSIGN_OR_RETURN(
      Hid ds, Check(Hid(H5Dopen2(parent, name.c_str(), H5P_DEFAULT), H5Dclose),
                    absl::StrCat("no dataset ", name)));
  Hid space(H5Dget_space(ds.get()), H5Sclose);
  const hssize_t n = H5Sget_simple_extent_npoints(space.get());
  if (n < 0 || static_cast<size_t>(n) != expected) {
    return absl::DataLossError(
        absl::StrCat(name, ": ", n, " elements, want ", expected));
  }
  std::vector<T> out(expected);
  if (expected == 0) return out;
  MDF_RETURN_IF_ERROR(Check(
      H5Dread(ds.get(), mem_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, out.data()),
      name));
  return out;
}

// Group creation properties without modification times.
Hid GroupPlist() {
  Hid plist(H5Pcreate(H5P_GROUP_CREATE), H5Pclose);
  H5Pset_obj_track_times(plist.get(), false);
  return plist;
}

}  // namespace

absl::StatusOr<EpisodeRecord> RecordExpertEpisode(Cell& cell, uint64_t seed,
                                                  const ExpertConfig& cfg) {
  MDF_RETURN_IF_ERROR(cell.Reset(seed));
  Expert expert(cfg);
  expert.Reset(cell, seed);
  EpisodeRecord ep;
  ep.seed = seed;
  ep.num_points = cell.config().num_points;
  const size_t cloud = static_cast<size_t>(ep.num_points) * 3;
  std::mt19937_64 dart_rng(seed ^ 0xda27da27da27da27ull);
  std::normal_distribution<double> dart(0.0, 1.0);
  const int kick_step =
      cfg.dart_kick_std > 0 ? static_cast<int>(dart_rng() % 3) : -1;
  int descend_steps = 0;
  while (!cell.done()) {
    MDF_ASSIGN_OR_RETURN(Observation obs, cell.Observe());
    const Expert::Phase phase = expert.phase();  // The one Act() acts in.
    const Vector6d action = expert.Act(cell);
    Vector6d executed = action;
    auto push_laterally = [&](double std_m) {
      executed.x() += std_m * dart(dart_rng);
      executed.y() += std_m * dart(dart_rng);
    };
    if (cfg.dart_noise_std > 0 && (phase == Expert::Phase::kApproach ||
                                   phase == Expert::Phase::kDescend)) {
      push_laterally(cfg.dart_noise_std);
    }
    if (phase == Expert::Phase::kDescend && descend_steps++ == kick_step &&
        cfg.dart_kick_std > 0) {
      push_laterally(cfg.dart_kick_std);
    }
    MDF_RETURN_IF_ERROR(cell.Step(executed));
    ep.pcd_partial.insert(ep.pcd_partial.end(), obs.pcd_partial.data(),
                          obs.pcd_partial.data() + cloud);
    ep.pcd_full.insert(ep.pcd_full.end(), obs.pcd_full.data(),
                       obs.pcd_full.data() + cloud);
    for (int i = 0; i < 6; ++i) ep.wrench.push_back(float(obs.wrench[i]));
    for (int i = 0; i < kProprioDim; ++i) {
      ep.proprio.push_back(float(obs.proprio[i]));
    }
    // Record the expert's action, clipped as executed (without DART noise
    // it is the executed one).
    for (int i = 0; i < 3; ++i) {
      ep.actions.push_back(float(std::clamp(action[i], -cell.config().max_dpos,
                                            cell.config().max_dpos)));
    }
    for (int i = 3; i < 6; ++i) {
      ep.actions.push_back(float(std::clamp(action[i], -cell.config().max_drot,
                                            cell.config().max_drot)));
    }
    ep.rewards.push_back(float(cell.reward()));
    ep.dones.push_back(cell.done() ? 1 : 0);
    ++ep.length;
  }
  ep.success = cell.success();
  return ep;
}

absl::StatusOr<std::unique_ptr<DatasetWriter>> DatasetWriter::Create(
    const std::string& path, const std::string& env_json) {
  const hid_t f =
      H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
  if (f < 0) {
    return absl::UnavailableError(absl::StrCat("cannot create ", path));
  }
  std::unique_ptr<DatasetWriter> w(new DatasetWriter(f));
  w->data_group_ =
      H5Gcreate2(f, "data", H5P_DEFAULT, GroupPlist().get(), H5P_DEFAULT);
  if (w->data_group_ < 0) return absl::InternalError("HDF5: /data");
  MDF_RETURN_IF_ERROR(WriteStringAttr(w->data_group_, "env", env_json));
  const std::string modalities = nlohmann::json{
      {"obs", {"pcd_partial", "pcd_full", "wrench", "proprio"}},
      {"actions", 6},
      {"rewards", 1}}.dump();
  MDF_RETURN_IF_ERROR(
      WriteStringAttr(w->data_group_, "modalities", modalities));
  return w;
}

DatasetWriter::~DatasetWriter() {
  if (data_group_ >= 0) H5Gclose(data_group_);
  if (file_ >= 0) H5Fclose(file_);
}

absl::Status DatasetWriter::Append(const EpisodeRecord& ep) {
  const size_t l = ep.length, n = ep.num_points;
  if (ep.pcd_partial.size() != l * n * 3 || ep.pcd_full.size() != l * n * 3 ||
      ep.wrench.size() != l * 6 || ep.proprio.size() != l * kProprioDim ||
      ep.actions.size() != l * 6 || ep.rewards.size() != l ||
      ep.dones.size() != l) {
    return absl::InvalidArgumentError(
        "episode arrays do not match length/num_points");
  }
  const std::string name = absl::StrCat("demo_", names_.size());
  MDF_ASSIGN_OR_RETURN(
      Hid demo, Check(Hid(H5Gcreate2(data_group_, name.c_str(), H5P_DEFAULT,
                                     GroupPlist().get(), H5P_DEFAULT),
                          H5Gclose),
                      name));
  MDF_RETURN_IF_ERROR(WriteScalarAttr<int64_t>(demo.get(), "num_samples",
                                               H5T_NATIVE_INT64, ep.length));
  MDF_RETURN_IF_ERROR(WriteScalarAttr<uint64_t>(demo.get(), "seed",
                                                H5T_NATIVE_UINT64, ep.seed));
  MDF_RETURN_IF_ERROR(WriteScalarAttr<uint8_t>(
      demo.get(), "success", H5T_NATIVE_UINT8, ep.success ? 1 : 0));
  MDF_ASSIGN_OR_RETURN(Hid obs,
                       Check(Hid(H5Gcreate2(demo.get(), "obs", H5P_DEFAULT,
                                            GroupPlist().get(), H5P_DEFAULT),
                                 H5Gclose),
                             "obs"));
  const hid_t f32 = H5T_NATIVE_FLOAT, f32le = H5T_IEEE_F32LE;
  MDF_RETURN_IF_ERROR(WriteArray(obs.get(), "pcd_partial", f32, f32le,
                                 ep.pcd_partial.data(), {l, n, 3}));
  MDF_RETURN_IF_ERROR(WriteArray(obs.get(), "pcd_full", f32, f32le,
                                 ep.pcd_full.data(), {l, n, 3}));
  MDF_RETURN_IF_ERROR(
      WriteArray(obs.get(), "wrench", f32, f32le, ep.wrench.data(), {l, 6}));
  MDF_RETURN_IF_ERROR(WriteArray(obs.get(), "proprio", f32, f32le,
                                 ep.proprio.data(), {l, kProprioDim}));
  MDF_RETURN_IF_ERROR(
      WriteArray(demo.get(), "actions", f32, f32le, ep.actions.data(), {l, 6}));
  MDF_RETURN_IF_ERROR(
      WriteArray(demo.get(), "rewards", f32, f32le, ep.rewards.data(), {l}));
  MDF_RETURN_IF_ERROR(WriteArray(demo.get(), "dones", H5T_NATIVE_UINT8,
                                 H5T_STD_U8LE, ep.dones.data(), {l}));
  names_.push_back(name);
  total_samples_ += ep.length;
  return absl::OkStatus();
}

absl::Status DatasetWriter::Finish(double valid_fraction, uint64_t seed) {
  if (finished_) return absl::FailedPreconditionError("Finish called twice");
  finished_ = true;
  std::vector<size_t> order(names_.size());
  std::iota(order.begin(), order.end(), size_t{0});
  std::mt19937_64 rng(seed);
  std::shuffle(order.begin(), order.end(), rng);
  size_t n_valid = static_cast<size_t>(valid_fraction * names_.size() + 0.5);
  if (names_.size() >= 2)
    n_valid = std::clamp<size_t>(n_valid, 1, names_.size() - 1);
  else
    n_valid = 0;
  std::vector<size_t> valid_idx(order.begin(), order.begin() + n_valid);
  std::vector<size_t> train_idx(order.begin() + n_valid, order.end());
  std::sort(valid_idx.begin(), valid_idx.end());
  std::sort(train_idx.begin(), train_idx.end());
  std::vector<std::string> train, valid;
  for (size_t i : train_idx) train.push_back(names_[i]);
  for (size_t i : valid_idx) valid.push_back(names_[i]);
  MDF_ASSIGN_OR_RETURN(Hid mask,
                       Check(Hid(H5Gcreate2(file_, "mask", H5P_DEFAULT,
                                            GroupPlist().get(), H5P_DEFAULT),
                                 H5Gclose),
                             "mask"));
  MDF_RETURN_IF_ERROR(WriteNames(mask.get(), "train", train));
  MDF_RETURN_IF_ERROR(WriteNames(mask.get(), "valid", valid));
  MDF_RETURN_IF_ERROR(WriteScalarAttr<int64_t>(
      data_group_, "total", H5T_NATIVE_INT64, total_samples_));
  return Check(H5Fflush(file_, H5F_SCOPE_GLOBAL), "flush");
}

absl::StatusOr<EpisodeRecord> ReadDemo(const std::string& path,
                                       const std::string& demo_name) {
  MDF_ASSIGN_OR_RETURN(
      Hid file,
      Check(Hid(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose),
            absl::StrCat("cannot open ", path)));
  const std::string g = absl::StrCat("/data/", demo_name);
  MDF_ASSIGN_OR_RETURN(
      Hid demo,
      Check(Hid(H5Gopen2(file.get(), g.c_str(), H5P_DEFAULT), H5Gclose),
            absl::StrCat("no group ", g)));
  EpisodeRecord ep;
  int64_t len = 0;
  uint8_t success = 0;
  {
    Hid a(H5Aopen(demo.get(), "num_samples", H5P_DEFAULT), H5Aclose);
    MDF_RETURN_IF_ERROR(
        Check(H5Aread(a.get(), H5T_NATIVE_INT64, &len), "num_samples"));
    Hid s(H5Aopen(demo.get(), "seed", H5P_DEFAULT), H5Aclose);
    MDF_RETURN_IF_ERROR(
        Check(H5Aread(s.get(), H5T_NATIVE_UINT64, &ep.seed), "seed"));
    Hid c(H5Aopen(demo.get(), "success", H5P_DEFAULT), H5Aclose);
    MDF_RETURN_IF_ERROR(
        Check(H5Aread(c.get(), H5T_NATIVE_UINT8, &success), "success"));
  }
  ep.length = static_cast<int>(len);
  ep.success = success != 0;
  // N from the dataset shape.
  {
    MDF_ASSIGN_OR_RETURN(
        Hid ds, Check(Hid(H5Dopen2(demo.get(), "obs/pcd_partial", H5P_DEFAULT),
                          H5Dclose),
                      "obs/pcd_partial"));
    Hid space(H5Dget_space(ds.get()), H5Sclose);
    hsize_t dims[3] = {0, 0, 0};
    if (H5Sget_simple_extent_ndims(space.get()) != 3) {
      return absl::DataLossError("pcd_partial is not rank 3");
    }
    H5Sget_simple_extent_dims(space.get(), dims, nullptr);
    ep.num_points = static_cast<int>(dims[1]);
  }
  const size_t l = ep.length, n = ep.num_points;
  const hid_t f32 = H5T_NATIVE_FLOAT;
  MDF_ASSIGN_OR_RETURN(
      ep.pcd_partial,
      ReadArray<float>(demo.get(), "obs/pcd_partial", f32, l * n * 3));
  MDF_ASSIGN_OR_RETURN(ep.pcd_full, ReadArray<float>(demo.get(), "obs/pcd_full",
                                                     f32, l * n * 3));
  MDF_ASSIGN_OR_RETURN(ep.wrench,
                       ReadArray<float>(demo.get(), "obs/wrench", f32, l * 6));
  MDF_ASSIGN_OR_RETURN(ep.proprio, ReadArray<float>(demo.get(), "obs/proprio",
                                                    f32, l * kProprioDim));
  MDF_ASSIGN_OR_RETURN(ep.actions,
                       ReadArray<float>(demo.get(), "actions", f32, l * 6));
  MDF_ASSIGN_OR_RETURN(ep.rewards,
                       ReadArray<float>(demo.get(), "rewards", f32, l));
  MDF_ASSIGN_OR_RETURN(
      ep.dones, ReadArray<uint8_t>(demo.get(), "dones", H5T_NATIVE_UINT8, l));
  return ep;
}

absl::StatusOr<std::vector<std::string>> ReadMask(const std::string& path,
                                                  const std::string& split) {
  MDF_ASSIGN_OR_RETURN(
      Hid file,
      Check(Hid(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose),
            absl::StrCat("cannot open ", path)));
  const std::string name = absl::StrCat("/mask/", split);
  MDF_ASSIGN_OR_RETURN(
      Hid ds,
      Check(Hid(H5Dopen2(file.get(), name.c_str(), H5P_DEFAULT), H5Dclose),
            absl::StrCat("no dataset ", name)));
  Hid type(H5Dget_type(ds.get()), H5Tclose);
  const size_t len = H5Tget_size(type.get());
  Hid space(H5Dget_space(ds.get()), H5Sclose);
  const hssize_t count = H5Sget_simple_extent_npoints(space.get());
  std::vector<std::string> out;
  if (count <= 0) return out;
  std::vector<char> buf(static_cast<size_t>(count) * len);
  MDF_RETURN_IF_ERROR(Check(
      H5Dread(ds.get(), type.get(), H5S_ALL, H5S_ALL, H5P_DEFAULT, buf.data()),
      name));
  for (hssize_t i = 0; i < count; ++i) {
    const char* p = buf.data() + i * len;
    out.emplace_back(p, strnlen(p, len));
  }
  return out;
}

absl::StatusOr<std::string> ReadDataAttribute(const std::string& path,
                                              const std::string& name) {
  MDF_ASSIGN_OR_RETURN(
      Hid file,
      Check(Hid(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose),
            absl::StrCat("cannot open ", path)));
  MDF_ASSIGN_OR_RETURN(
      Hid attr, Check(Hid(H5Aopen_by_name(file.get(), "/data", name.c_str(),
                                          H5P_DEFAULT, H5P_DEFAULT),
                          H5Aclose),
                      absl::StrCat("no attribute ", name)));
  Hid type = VarStringType();
  char* value = nullptr;
  MDF_RETURN_IF_ERROR(Check(H5Aread(attr.get(), type.get(), &value), name));
  std::string out = value != nullptr ? value : "";
  H5free_memory(value);
  return out;
}

}  // namespace mdf::sim
