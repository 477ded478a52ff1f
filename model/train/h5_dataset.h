// Demonstration datasets in robomimic's HDF5 layout (DESIGN.md §5).
//
//   /data                          attrs: env (JSON string), modalities (JSON)
//   /data/demo_<i>                 attrs: num_samples, seed, success
//   /data/demo_<i>/obs/<name>      float32 [L, ...]  (pcd_partial [L,N,3],
//                                  pcd_full [L,N,3], wrench [L,6],
//                                  proprio [L,16], any other obs key)
//   /data/demo_<i>/actions         float32 [L, 6]
//   /data/demo_<i>/rewards         float32 [L]
//   /data/demo_<i>/dones           uint8   [L]
//   /mask/train, /mask/valid       1-D datasets of demo names
//
// The writer stores strings the way h5py does by default (attributes as
// variable-length UTF-8, mask entries as fixed-length byte strings like
// robomimic). The reader accepts fixed- or variable-length strings, any
// integer type for the demo attributes, and any floating or integer element
// type for the arrays (converted to float32 by libhdf5), so files written by
// sim_client/'s writer or by h5py read the same way.
//
// Thread-safety: libhdf5 (Debian's serial build) is not thread-safe; use one
// reader or writer per process at a time, from one thread.
#ifndef MDF_MODEL_TRAIN_H5_DATASET_H_
#define MDF_MODEL_TRAIN_H5_DATASET_H_

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace mdf::train {

// A dense row-major float32 array. INVARIANT: data.size() == prod(shape).
struct FloatArray {
  std::vector<int64_t> shape;
  std::vector<float> data;

  int64_t rows() const { return shape.empty() ? 0 : shape[0]; }
  // Elements per leading index (prod(shape[1:])), 1 for a 1-D array.
  int64_t row_size() const;
};

// One demonstration of L frames. obs[i] is observed before actions[i] is
// executed (robomimic convention).
struct Episode {
  std::string name;         // "demo_<i>"
  int64_t num_samples = 0;  // L
  int64_t seed = 0;
  bool success = false;
  std::map<std::string, FloatArray> obs;  // "pcd_partial" -> [L, N, 3], ...
  FloatArray actions;                     // [L, action_dim]
  std::vector<float> rewards;             // [L]
  std::vector<uint8_t> dones;             // [L]
};

// Checks the invariants above (every array has L rows, shapes match data).
absl::Status ValidateEpisode(const Episode& episode);

// Streams episodes into a new file. Close() (or destruction) finalizes it;
// the masks are written by Close().
class H5DatasetWriter {
 public:
  // Creates (truncates) `path`. `env_json` and `modalities_json` become the
  // /data attributes `env` and `modalities`.
  static absl::StatusOr<std::unique_ptr<H5DatasetWriter>> Create(
      const std::string& path, const std::string& env_json,
      const std::string& modalities_json);

  ~H5DatasetWriter();
  H5DatasetWriter(const H5DatasetWriter&) = delete;
  H5DatasetWriter& operator=(const H5DatasetWriter&) = delete;

  // Writes /data/<episode.name>. Returns INVALID_ARGUMENT if the episode is
  // malformed or its name was already written.
  absl::Status WriteEpisode(const Episode& episode);

  // Writes /mask/train and /mask/valid and closes the file. Every name must
  // have been written. REQUIRES: called at most once.
  absl::Status Close(const std::vector<std::string>& train_names,
                     const std::vector<std::string>& valid_names);

 private:
  explicit H5DatasetWriter(int64_t file_id) : file_id_(file_id) {}
  int64_t file_id_;  // hid_t; < 0 once closed.
  std::vector<std::string> written_;
};

// Random access to the episodes of an existing file.
class H5DatasetReader {
 public:
  static absl::StatusOr<std::unique_ptr<H5DatasetReader>> Open(
      const std::string& path);

  ~H5DatasetReader();
  H5DatasetReader(const H5DatasetReader&) = delete;
  H5DatasetReader& operator=(const H5DatasetReader&) = delete;

  const std::string& path() const { return path_; }
  // /data attributes; empty when absent.
  const std::string& env_json() const { return env_json_; }
  const std::string& modalities_json() const { return modalities_json_; }
  // Every /data/demo_* group, sorted by demo index.
  const std::vector<std::string>& episode_names() const { return names_; }
  // /mask/train and /mask/valid; when the file has no masks, train holds
  // every episode and valid is empty.
  const std::vector<std::string>& train_names() const { return train_; }
  const std::vector<std::string>& valid_names() const { return valid_; }

  // Reads one episode completely. NOT_FOUND for an unknown name;
  // DATA_LOSS naming the dataset for a malformed one.
  absl::StatusOr<Episode> ReadEpisode(const std::string& name) const;

 private:
  H5DatasetReader(int64_t file_id, std::string path)
      : file_id_(file_id), path_(std::move(path)) {}
  int64_t file_id_;
  std::string path_;
  std::string env_json_;
  std::string modalities_json_;
  std::vector<std::string> names_;
  std::vector<std::string> train_;
  std::vector<std::string> valid_;
};

// The train and valid episodes of one dataset, or of several shards of one
// collection given as "a.h5,b.h5,..." (e.g. one file per index of the
// Kubernetes Indexed Job deploy/k8s/jobs/collect-job.yaml). With several
// files, episode names become "<file index>/<name>" so they stay unique.
// Every shard must carry the same /data env attribute (same cell, rates and
// preprocessing), else FAILED_PRECONDITION naming the shard — except its
// "expert" key: demonstrations of differently tuned experts in one cell
// (e.g. with and without DART noise) may be mixed, and env_json then lists
// every shard's expert under "experts" (in shard order).
struct DatasetEpisodes {
  std::vector<std::string> paths;
  std::string env_json;         // of the first shard (see above)
  std::string modalities_json;  // of the first shard
  std::vector<Episode> train;
  std::vector<Episode> valid;
};
absl::StatusOr<DatasetEpisodes> ReadDatasetShards(const std::string& paths_csv);

}  // namespace mdf::train

#endif  // MDF_MODEL_TRAIN_H5_DATASET_H_
