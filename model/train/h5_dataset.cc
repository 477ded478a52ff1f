#include "model/train/h5_dataset.h"

#include <hdf5.h>

#include <algorithm>
#include <cstdlib>
#include <functional>
#include <numeric>
#include <set>
#include <utility>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "common/status_macros.h"
#include "nlohmann/json.hpp"

namespace mdf::train {
namespace {

// Owns one hid_t and closes it with the matching H5*close function.
class Handle {
 public:
  Handle() = default;
  Handle(hid_t id, herr_t (*close)(hid_t)) : id_(id), close_(close) {}
  ~Handle() { Reset(); }
  Handle(Handle&& o) noexcept
      : id_(std::exchange(o.id_, -1)), close_(o.close_) {}
  Handle& operator=(Handle&& o) noexcept {
    if (this != &o) {
      Reset();
      id_ = std::exchange(o.id_, -1);
      close_ = o.close_;
    }
    return *this;
  }
  Handle(const Handle&) = delete;
  Handle& operator=(const Handle&) = delete;

  hid_t get() const { return id_; }
  bool valid() const { return id_ >= 0; }

 private:
  void Reset() {
    if (id_ >= 0 && close_ != nullptr) close_(id_);
    id_ = -1;
  }
  hid_t id_ = -1;
  herr_t (*close_)(hid_t) = nullptr;
};

// The library prints its error stack to stderr by default; we report errors
// as absl::Status instead.
void SilenceHdf5() {
  static const bool silenced = [] {
    H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
    return true;
  }();
  (void)silenced;
}

absl::Status Check(herr_t rc, const std::string& what) {
  if (rc < 0) return absl::InternalError(absl::StrCat("HDF5: ", what));
  return absl::OkStatus();
}

absl::StatusOr<Handle> CheckId(hid_t id, herr_t (*close)(hid_t),
                               const std::string& what) {
  if (id < 0) return absl::InternalError(absl::StrCat("HDF5: ", what));
  return Handle(id, close);
}

bool LinkExists(hid_t loc, const std::string& name) {
  return H5Lexists(loc, name.c_str(), H5P_DEFAULT) > 0;
}

// ---------------------------------------------------------------- writing --

absl::Status WriteStringAttr(hid_t loc, const char* name,
                             const std::string& value) {
  MDF_ASSIGN_OR_RETURN(
      Handle type, CheckId(H5Tcopy(H5T_C_S1), H5Tclose, "copy string type"));
  MDF_RETURN_IF_ERROR(Check(H5Tset_size(type.get(), H5T_VARIABLE), "vlen"));
  MDF_RETURN_IF_ERROR(Check(H5Tset_cset(type.get(), H5T_CSET_UTF8), "utf8"));
  MDF_ASSIGN_OR_RETURN(
      Handle space, CheckId(H5Screate(H5S_SCALAR), H5Sclose, "scalar space"));
  MDF_ASSIGN_OR_RETURN(
      Handle attr, CheckId(H5Acreate2(loc, name, type.get(), space.get(),
                                      H5P_DEFAULT, H5P_DEFAULT),
                           H5Aclose, absl::StrCat("create attribute ", name)));
  const char* ptr = value.c_str();
  return Check(H5Awrite(attr.get(), type.get(), &ptr),
               absl::StrCat("write attribute ", name));
}

absl::Status WriteInt64Attr(hid_t loc, const char* name, int64_t value) {
  MDF_ASSIGN_OR_RETURN(
      Handle space, CheckId(H5Screate(H5S_SCALAR), H5Sclose, "scalar space"));
  MDF_ASSIGN_OR_RETURN(
      Handle attr, CheckId(H5Acreate2(loc, name, H5T_STD_I64LE, space.get(),
                                      H5P_DEFAULT, H5P_DEFAULT),
                           H5Aclose, absl::StrCat("create attribute ", name)));
  return Check(H5Awrite(attr.get(), H5T_NATIVE_INT64, &value),
               absl::StrCat("write attribute ", name));
}

absl::Status WriteArray(hid_t loc, const std::string& name, hid_t file_type,
                        hid_t mem_type, const std::vector<int64_t>& shape,
                        const void* data) {
  std::vector<hsize_t> dims(shape.begin(), shape.end());
  MDF_ASSIGN_OR_RETURN(Handle space,
                       CheckId(H5Screate_simple(static_cast<int>(dims.size()),
                                                dims.data(), nullptr),
                               H5Sclose, absl::StrCat("dataspace for ", name)));
  MDF_ASSIGN_OR_RETURN(
      Handle set, CheckId(H5Dcreate2(loc, name.c_str(), file_type, space.get(),
                                     H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT),
                          H5Dclose, absl::StrCat("create dataset ", name)));
  return Check(
      H5Dwrite(set.get(), mem_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data),
      absl::StrCat("write dataset ", name));
}

absl::Status WriteFloatArray(hid_t loc, const std::string& name,
                             const FloatArray& a) {
  return WriteArray(loc, name, H5T_IEEE_F32LE, H5T_NATIVE_FLOAT, a.shape,
                    a.data.data());
}

// Fixed-length byte strings, as robomimic's `np.array(names, dtype="S")`.
absl::Status WriteNames(hid_t loc, const std::string& name,
                        const std::vector<std::string>& names) {
  size_t width = 1;
  for (const auto& n : names) width = std::max(width, n.size());
  std::vector<char> buf(names.size() * width, '\0');
  for (size_t i = 0; i < names.size(); ++i) {
    std::copy(names[i].begin(), names[i].end(), buf.begin() + i * width);
  }
  MDF_ASSIGN_OR_RETURN(
      Handle type, CheckId(H5Tcopy(H5T_C_S1), H5Tclose, "copy string type"));
  MDF_RETURN_IF_ERROR(Check(H5Tset_size(type.get(), width), "string size"));
  MDF_RETURN_IF_ERROR(
      Check(H5Tset_strpad(type.get(), H5T_STR_NULLPAD), "string pad"));
  const hsize_t dims[1] = {names.size()};
  MDF_ASSIGN_OR_RETURN(Handle space,
                       CheckId(H5Screate_simple(1, dims, nullptr), H5Sclose,
                               absl::StrCat("dataspace for ", name)));
  MDF_ASSIGN_OR_RETURN(
      Handle set, CheckId(H5Dcreate2(loc, name.c_str(), type.get(), space.get(),
                                     H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT),
                          H5Dclose, absl::StrCat("create dataset ", name)));
  if (names.empty()) return absl::OkStatus();
  return Check(H5Dwrite(set.get(), type.get(), H5S_ALL, H5S_ALL, H5P_DEFAULT,
                        buf.data()),
               absl::StrCat("write dataset ", name));
}

// ---------------------------------------------------------------- reading --

// Reads a string attribute stored fixed- or variable-length; "" if absent.
absl::StatusOr<std::string> ReadStringAttr(hid_t loc, const char* name) {
  if (H5Aexists(loc, name) <= 0) return std::string();
  MDF_ASSIGN_OR_RETURN(Handle attr,
                       CheckId(H5Aopen(loc, name, H5P_DEFAULT), H5Aclose,
                               absl::StrCat("open attribute ", name)));
  MDF_ASSIGN_OR_RETURN(Handle ftype, CheckId(H5Aget_type(attr.get()), H5Tclose,
                                             "attribute type"));
  if (H5Tget_class(ftype.get()) != H5T_STRING) {
    return absl::DataLossError(
        absl::StrCat("attribute ", name, " is not a string"));
  }
  MDF_ASSIGN_OR_RETURN(
      Handle mtype, CheckId(H5Tcopy(H5T_C_S1), H5Tclose, "copy string type"));
  if (H5Tis_variable_str(ftype.get()) > 0) {
    MDF_RETURN_IF_ERROR(Check(H5Tset_size(mtype.get(), H5T_VARIABLE), "vlen"));
    MDF_RETURN_IF_ERROR(
        Check(H5Tset_cset(mtype.get(), H5Tget_cset(ftype.get())), "cset"));
    char* ptr = nullptr;
    MDF_RETURN_IF_ERROR(Check(H5Aread(attr.get(), mtype.get(), &ptr),
                              absl::StrCat("read attribute ", name)));
    std::string out = ptr != nullptr ? ptr : "";
    // libhdf5 allocated the string with malloc.
    H5free_memory(ptr);
    return out;
  }
  const size_t size = H5Tget_size(ftype.get());
  std::string out(size + 1, '\0');
  MDF_RETURN_IF_ERROR(Check(H5Tset_size(mtype.get(), size + 1), "size"));
  MDF_RETURN_IF_ERROR(Check(H5Aread(attr.get(), mtype.get(), out.data()),
                            absl::StrCat("read attribute ", name)));
  out.resize(std::strlen(out.c_str()));
  return out;
}

// Reads an integer (or boolean-enum) scalar attribute; `fallback` if absent
// or not convertible.
int64_t ReadIntAttr(hid_t loc, const char* name, int64_t fallback) {
  if (H5Aexists(loc, name) <= 0) return fallback;
  Handle attr(H5Aopen(loc, name, H5P_DEFAULT), H5Aclose);
  if (!attr.valid()) return fallback;
  int64_t value = fallback;
  if (H5Aread(attr.get(), H5T_NATIVE_INT64, &value) >= 0) return value;
  // h5py stores numpy bools as an enum over int8; read the raw byte.
  Handle type(H5Aget_type(attr.get()), H5Tclose);
  if (type.valid() && H5Tget_class(type.get()) == H5T_ENUM &&
      H5Tget_size(type.get()) == 1) {
    int8_t byte = 0;
    Handle base(H5Tget_super(type.get()), H5Tclose);
    if (base.valid() && H5Aread(attr.get(), type.get(), &byte) >= 0) {
      return byte;
    }
  }
  return fallback;
}

absl::StatusOr<std::vector<int64_t>> DatasetShape(hid_t set,
                                                  const std::string& what) {
  MDF_ASSIGN_OR_RETURN(Handle space, CheckId(H5Dget_space(set), H5Sclose,
                                             absl::StrCat("space of ", what)));
  const int rank = H5Sget_simple_extent_ndims(space.get());
  if (rank < 0) return absl::DataLossError(absl::StrCat("bad rank: ", what));
  std::vector<hsize_t> dims(rank);
  H5Sget_simple_extent_dims(space.get(), dims.data(), nullptr);
  return std::vector<int64_t>(dims.begin(), dims.end());
}

template <typename T>
absl::Status ReadArray(hid_t loc, const std::string& name, hid_t mem_type,
                       const std::string& what, std::vector<int64_t>* shape,
                       std::vector<T>* data) {
  if (!LinkExists(loc, name)) {
    return absl::DataLossError(absl::StrCat("missing dataset ", what));
  }
  MDF_ASSIGN_OR_RETURN(
      Handle set, CheckId(H5Dopen2(loc, name.c_str(), H5P_DEFAULT), H5Dclose,
                          absl::StrCat("open ", what)));
  MDF_ASSIGN_OR_RETURN(*shape, DatasetShape(set.get(), what));
  const int64_t n = std::accumulate(shape->begin(), shape->end(), int64_t{1},
                                    std::multiplies<>());
  data->resize(n);
  if (n == 0) return absl::OkStatus();
  if (H5Dread(set.get(), mem_type, H5S_ALL, H5S_ALL, H5P_DEFAULT,
              data->data()) < 0) {
    return absl::DataLossError(
        absl::StrCat("cannot read ", what, " (element type not convertible to ",
                     mem_type == H5T_NATIVE_FLOAT ? "float32" : "uint8", ")"));
  }
  return absl::OkStatus();
}

absl::StatusOr<std::vector<std::string>> ReadNames(hid_t loc,
                                                   const std::string& name) {
  MDF_ASSIGN_OR_RETURN(
      Handle set, CheckId(H5Dopen2(loc, name.c_str(), H5P_DEFAULT), H5Dclose,
                          absl::StrCat("open ", name)));
  MDF_ASSIGN_OR_RETURN(std::vector<int64_t> shape,
                       DatasetShape(set.get(), name));
  const size_t n = shape.empty() ? 1 : static_cast<size_t>(shape[0]);
  MDF_ASSIGN_OR_RETURN(Handle ftype,
                       CheckId(H5Dget_type(set.get()), H5Tclose, "mask type"));
  if (H5Tget_class(ftype.get()) != H5T_STRING) {
    return absl::DataLossError(absl::StrCat(name, " is not a string array"));
  }
  std::vector<std::string> out;
  if (n == 0) return out;
  MDF_ASSIGN_OR_RETURN(
      Handle mtype, CheckId(H5Tcopy(H5T_C_S1), H5Tclose, "copy string type"));
  if (H5Tis_variable_str(ftype.get()) > 0) {
    MDF_RETURN_IF_ERROR(Check(H5Tset_size(mtype.get(), H5T_VARIABLE), "vlen"));
    MDF_RETURN_IF_ERROR(
        Check(H5Tset_cset(mtype.get(), H5Tget_cset(ftype.get())), "cset"));
    std::vector<char*> ptrs(n, nullptr);
    MDF_RETURN_IF_ERROR(Check(H5Dread(set.get(), mtype.get(), H5S_ALL, H5S_ALL,
                                      H5P_DEFAULT, ptrs.data()),
                              absl::StrCat("read ", name)));
    for (char* p : ptrs) {
      out.emplace_back(p != nullptr ? p : "");
      H5free_memory(p);
    }
    return out;
  }
  const size_t width = H5Tget_size(ftype.get());
  MDF_RETURN_IF_ERROR(Check(H5Tset_size(mtype.get(), width), "size"));
  MDF_RETURN_IF_ERROR(
      Check(H5Tset_strpad(mtype.get(), H5T_STR_NULLPAD), "pad"));
  std::vector<char> buf(n * width);
  MDF_RETURN_IF_ERROR(Check(H5Dread(set.get(), mtype.get(), H5S_ALL, H5S_ALL,
                                    H5P_DEFAULT, buf.data()),
                            absl::StrCat("read ", name)));
  for (size_t i = 0; i < n; ++i) {
    const char* s = buf.data() + i * width;
    out.emplace_back(s, strnlen(s, width));
  }
  return out;
}

// demo_<i> sorted by i; other names after, lexicographically.
bool DemoLess(const std::string& a, const std::string& b) {
  int64_t ia = 0, ib = 0;
  const bool na =
      absl::StartsWith(a, "demo_") && absl::SimpleAtoi(a.substr(5), &ia);
  const bool nb =
      absl::StartsWith(b, "demo_") && absl::SimpleAtoi(b.substr(5), &ib);
  if (na && nb) return ia < ib;
  if (na != nb) return na;
  return a < b;
}

herr_t CollectGroupName(hid_t loc, const char* name, const H5L_info_t*,
                        void* out) {
  Handle obj(H5Oopen(loc, name, H5P_DEFAULT), H5Oclose);
  if (obj.valid() && H5Iget_type(obj.get()) == H5I_GROUP) {
    static_cast<std::vector<std::string>*>(out)->emplace_back(name);
  }
  return 0;
}

}  // namespace

int64_t FloatArray::row_size() const {
  return std::accumulate(shape.begin() + (shape.empty() ? 0 : 1), shape.end(),
                         int64_t{1}, std::multiplies<>());
}

absl::Status ValidateEpisode(const Episode& e) {
  const int64_t L = e.num_samples;
  if (L <= 0) {
    return absl::InvalidArgumentError(
        absl::StrCat(e.name, ": num_samples must be positive, got ", L));
  }
  auto check = [&](const std::string& what,
                   const FloatArray& a) -> absl::Status {
    if (a.rows() != L ||
        static_cast<int64_t>(a.data.size()) != a.rows() * a.row_size()) {
      return absl::InvalidArgumentError(absl::StrCat(
          e.name, "/", what, ": shape [", absl::StrJoin(a.shape, ","),
          "] with ", a.data.size(), " values does not match ", L, " frames"));
    }
    return absl::OkStatus();
  };
  for (const auto& [name, a] : e.obs) {
    MDF_RETURN_IF_ERROR(check(absl::StrCat("obs/", name), a));
  }
  MDF_RETURN_IF_ERROR(check("actions", e.actions));
  if (static_cast<int64_t>(e.rewards.size()) != L ||
      static_cast<int64_t>(e.dones.size()) != L) {
    return absl::InvalidArgumentError(
        absl::StrCat(e.name, ": rewards/dones must have ", L, " entries"));
  }
  return absl::OkStatus();
}

// ----------------------------------------------------------------- writer --

absl::StatusOr<std::unique_ptr<H5DatasetWriter>> H5DatasetWriter::Create(
    const std::string& path, const std::string& env_json,
    const std::string& modalities_json) {
  SilenceHdf5();
  const hid_t file =
      H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
  if (file < 0) {
    return absl::PermissionDeniedError(
        absl::StrCat("cannot create HDF5 file ", path));
  }
  std::unique_ptr<H5DatasetWriter> writer(new H5DatasetWriter(file));
  MDF_ASSIGN_OR_RETURN(
      Handle data,
      CheckId(H5Gcreate2(file, "data", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT),
              H5Gclose, "create /data"));
  MDF_RETURN_IF_ERROR(WriteStringAttr(data.get(), "env", env_json));
  MDF_RETURN_IF_ERROR(
      WriteStringAttr(data.get(), "modalities", modalities_json));
  return writer;
}

H5DatasetWriter::~H5DatasetWriter() {
  if (file_id_ >= 0) H5Fclose(file_id_);
}

absl::Status H5DatasetWriter::WriteEpisode(const Episode& e) {
  if (file_id_ < 0) return absl::FailedPreconditionError("writer is closed");
  MDF_RETURN_IF_ERROR(ValidateEpisode(e));
  if (std::find(written_.begin(), written_.end(), e.name) != written_.end()) {
    return absl::InvalidArgumentError(
        absl::StrCat("episode ", e.name, " written twice"));
  }
  const std::string group_path = absl::StrCat("/data/", e.name);
  MDF_ASSIGN_OR_RETURN(
      Handle group, CheckId(H5Gcreate2(file_id_, group_path.c_str(),
                                       H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT),
                            H5Gclose, absl::StrCat("create ", group_path)));
  MDF_RETURN_IF_ERROR(
      WriteInt64Attr(group.get(), "num_samples", e.num_samples));
  MDF_RETURN_IF_ERROR(WriteInt64Attr(group.get(), "seed", e.seed));
  MDF_RETURN_IF_ERROR(
      WriteInt64Attr(group.get(), "success", e.success ? 1 : 0));
  MDF_ASSIGN_OR_RETURN(Handle obs,
                       CheckId(H5Gcreate2(group.get(), "obs", H5P_DEFAULT,
                                          H5P_DEFAULT, H5P_DEFAULT),
                               H5Gclose, "create obs group"));
  for (const auto& [name, a] : e.obs) {
    MDF_RETURN_IF_ERROR(WriteFloatArray(obs.get(), name, a));
  }
  MDF_RETURN_IF_ERROR(WriteFloatArray(group.get(), "actions", e.actions));
  MDF_RETURN_IF_ERROR(WriteArray(group.get(), "rewards", H5T_IEEE_F32LE,
                                 H5T_NATIVE_FLOAT, {e.num_samples},
                                 e.rewards.data()));
  MDF_RETURN_IF_ERROR(WriteArray(group.get(), "dones", H5T_STD_U8LE,
                                 H5T_NATIVE_UINT8, {e.num_samples},
                                 e.dones.data()));
  written_.push_back(e.name);
  return absl::OkStatus();
}

absl::Status H5DatasetWriter::Close(
    const std::vector<std::string>& train_names,
    const std::vector<std::string>& valid_names) {
  if (file_id_ < 0) return absl::FailedPreconditionError("writer is closed");
  for (const auto* names : {&train_names, &valid_names}) {
    for (const auto& n : *names) {
      if (std::find(written_.begin(), written_.end(), n) == written_.end()) {
        return absl::InvalidArgumentError(
            absl::StrCat("mask names unknown episode ", n));
      }
    }
  }
  {
    MDF_ASSIGN_OR_RETURN(Handle mask,
                         CheckId(H5Gcreate2(file_id_, "mask", H5P_DEFAULT,
                                            H5P_DEFAULT, H5P_DEFAULT),
                                 H5Gclose, "create /mask"));
    MDF_RETURN_IF_ERROR(WriteNames(mask.get(), "train", train_names));
    MDF_RETURN_IF_ERROR(WriteNames(mask.get(), "valid", valid_names));
  }
  const herr_t rc = H5Fclose(file_id_);
  file_id_ = -1;
  return Check(rc, "close file");
}

// ----------------------------------------------------------------- reader --

absl::StatusOr<std::unique_ptr<H5DatasetReader>> H5DatasetReader::Open(
    const std::string& path) {
  SilenceHdf5();
  if (H5Fis_hdf5(path.c_str()) <= 0) {
    return absl::NotFoundError(
        absl::StrCat(path, " does not exist or is not an HDF5 file"));
  }
  const hid_t file = H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  if (file < 0) {
    return absl::DataLossError(absl::StrCat("cannot open HDF5 file ", path));
  }
  std::unique_ptr<H5DatasetReader> r(new H5DatasetReader(file, path));
  if (!LinkExists(file, "data")) {
    return absl::DataLossError(
        absl::StrCat(path, ": no /data group (not a robomimic-layout file)"));
  }
  MDF_ASSIGN_OR_RETURN(Handle data, CheckId(H5Gopen2(file, "data", H5P_DEFAULT),
                                            H5Gclose, "open /data"));
  MDF_ASSIGN_OR_RETURN(r->env_json_, ReadStringAttr(data.get(), "env"));
  MDF_ASSIGN_OR_RETURN(r->modalities_json_,
                       ReadStringAttr(data.get(), "modalities"));
  std::vector<std::string> groups;
  if (H5Literate(data.get(), H5_INDEX_NAME, H5_ITER_NATIVE, nullptr,
                 CollectGroupName, &groups) < 0) {
    return absl::DataLossError(absl::StrCat(path, ": cannot list /data"));
  }
  for (auto& g : groups) {
    if (absl::StartsWith(g, "demo_")) r->names_.push_back(std::move(g));
  }
  std::sort(r->names_.begin(), r->names_.end(), DemoLess);
  if (LinkExists(file, "mask") && LinkExists(file, "mask/train")) {
    MDF_ASSIGN_OR_RETURN(r->train_, ReadNames(file, "mask/train"));
    if (LinkExists(file, "mask/valid")) {
      MDF_ASSIGN_OR_RETURN(r->valid_, ReadNames(file, "mask/valid"));
    }
    const std::set<std::string> known(r->names_.begin(), r->names_.end());
    for (const auto* names : {&r->train_, &r->valid_}) {
      for (const auto& n : *names) {
        if (!known.contains(n)) {
          return absl::DataLossError(absl::StrCat(path, ": /mask lists ", n,
                                                  " which is not under /data"));
        }
      }
    }
  } else {
    r->train_ = r->names_;
  }
  return r;
}

H5DatasetReader::~H5DatasetReader() {
  if (file_id_ >= 0) H5Fclose(file_id_);
}

absl::StatusOr<Episode> H5DatasetReader::ReadEpisode(
    const std::string& name) const {
  if (std::find(names_.begin(), names_.end(), name) == names_.end()) {
    return absl::NotFoundError(
        absl::StrCat(path_, ": no episode /data/", name));
  }
  const std::string where = absl::StrCat(path_, ":/data/", name);
  MDF_ASSIGN_OR_RETURN(
      Handle group,
      CheckId(
          H5Gopen2(file_id_, absl::StrCat("data/", name).c_str(), H5P_DEFAULT),
          H5Gclose, absl::StrCat("open ", where)));
  Episode e;
  e.name = name;
  e.seed = ReadIntAttr(group.get(), "seed", 0);
  e.success = ReadIntAttr(group.get(), "success", 0) != 0;
  MDF_RETURN_IF_ERROR(ReadArray(group.get(), "actions", H5T_NATIVE_FLOAT,
                                where + "/actions", &e.actions.shape,
                                &e.actions.data));
  e.num_samples = ReadIntAttr(group.get(), "num_samples", e.actions.rows());
  std::vector<int64_t> shape;
  MDF_RETURN_IF_ERROR(ReadArray(group.get(), "rewards", H5T_NATIVE_FLOAT,
                                where + "/rewards", &shape, &e.rewards));
  if (LinkExists(group.get(), "dones")) {
    MDF_RETURN_IF_ERROR(ReadArray(group.get(), "dones", H5T_NATIVE_UINT8,
                                  where + "/dones", &shape, &e.dones));
  } else {
    e.dones.assign(e.num_samples, 0);
    if (e.num_samples > 0) e.dones.back() = 1;
  }
  if (LinkExists(group.get(), "obs")) {
    MDF_ASSIGN_OR_RETURN(
        Handle obs, CheckId(H5Gopen2(group.get(), "obs", H5P_DEFAULT), H5Gclose,
                            absl::StrCat("open ", where, "/obs")));
    H5G_info_t info;
    MDF_RETURN_IF_ERROR(Check(H5Gget_info(obs.get(), &info), "obs info"));
    for (hsize_t i = 0; i < info.nlinks; ++i) {
      char buf[256];
      const ssize_t len =
          H5Lget_name_by_idx(obs.get(), ".", H5_INDEX_NAME, H5_ITER_INC, i, buf,
                             sizeof(buf), H5P_DEFAULT);
      if (len <= 0) continue;
      const std::string key(buf, static_cast<size_t>(len));
      FloatArray a;
      MDF_RETURN_IF_ERROR(ReadArray(obs.get(), key, H5T_NATIVE_FLOAT,
                                    absl::StrCat(where, "/obs/", key), &a.shape,
                                    &a.data));
      e.obs.emplace(key, std::move(a));
    }
  }
  absl::Status valid = ValidateEpisode(e);
  if (!valid.ok()) {
    return absl::DataLossError(absl::StrCat(path_, ": ", valid.message()));
  }
  return e;
}

absl::StatusOr<DatasetEpisodes> ReadDatasetShards(
    const std::string& paths_csv) {
  DatasetEpisodes out;
  for (absl::string_view p :
       absl::StrSplit(paths_csv, ',', absl::SkipEmpty())) {
    out.paths.emplace_back(p);
  }
  if (out.paths.empty()) {
    return absl::InvalidArgumentError("no dataset file given");
  }
  const bool sharded = out.paths.size() > 1;
  // The env without its "expert" key (the cell; an env that is not JSON is
  // compared as its text), and the experts by shard.
  auto split_expert = [](const std::string& env_json) {
    nlohmann::json env = nlohmann::json::parse(env_json, nullptr,
                                               /*allow_exceptions=*/false);
    if (env.is_discarded())
      return std::pair{nlohmann::json(env_json), nlohmann::json(nullptr)};
    nlohmann::json expert = nullptr;
    if (env.is_object() && env.contains("expert")) {
      expert = std::move(env["expert"]);
      env.erase("expert");
    }
    return std::pair{std::move(env), std::move(expert)};
  };
  nlohmann::json first_cell;
  nlohmann::json experts = nlohmann::json::array();
  bool experts_differ = false;
  for (size_t i = 0; i < out.paths.size(); ++i) {
    MDF_ASSIGN_OR_RETURN(std::unique_ptr<H5DatasetReader> reader,
                         H5DatasetReader::Open(out.paths[i]));
    auto [cell, expert] = split_expert(reader->env_json());
    if (i == 0) {
      out.env_json = reader->env_json();
      out.modalities_json = reader->modalities_json();
      first_cell = std::move(cell);
    } else if (cell != first_cell) {
      return absl::FailedPreconditionError(absl::StrCat(
          out.paths[i], ": its /data env attribute differs from ", out.paths[0],
          "'s; shards must come from one cell configuration"));
    } else {
      experts_differ |= expert != experts[0];
    }
    experts.push_back(std::move(expert));
    for (auto [names, episodes] :
         {std::pair{&reader->train_names(), &out.train},
          std::pair{&reader->valid_names(), &out.valid}}) {
      for (const std::string& name : *names) {
        MDF_ASSIGN_OR_RETURN(Episode e, reader->ReadEpisode(name));
        if (sharded) e.name = absl::StrCat(i, "/", e.name);
        episodes->push_back(std::move(e));
      }
    }
  }
  if (experts_differ) {  // Only object envs have experts to differ.
    first_cell["experts"] = std::move(experts);
    out.env_json = first_cell.dump();
  }
  return out;
}

}  // namespace mdf::train
