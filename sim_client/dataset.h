// Demonstration datasets in robomimic's HDF5 layout (DESIGN.md §5):
//
//   /data                          attrs: env (JSON string), modalities (JSON
//                                  string), total (int64, samples)
//   /data/demo_<i>                 attrs: num_samples, seed, success
//   /data/demo_<i>/obs/pcd_partial float32 [L, N, 3]  base frame, m
//   /data/demo_<i>/obs/pcd_full    float32 [L, N, 3]
//   /data/demo_<i>/obs/wrench      float32 [L, 6]     N, N·m, sensor frame
//   /data/demo_<i>/obs/proprio     float32 [L, 16]
//   /data/demo_<i>/actions         float32 [L, 6]
//   /data/demo_<i>/rewards         float32 [L]
//   /data/demo_<i>/dones           uint8   [L]
//   /mask/train, /mask/valid       fixed-length byte strings (demo names)
//
// robomimic convention: actions[i] is executed after observing obs[i];
// rewards[i] and dones[i] describe the state reached by actions[i].
//
// Thread-safety: DatasetWriter is not thread-safe (the serial HDF5 library
// is not either): write from one thread.
#ifndef MDF_SIM_CLIENT_DATASET_H_
#define MDF_SIM_CLIENT_DATASET_H_

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "sim_client/cell.h"
#include "sim_client/expert.h"

namespace mdf::sim {

// One episode, flattened row-major, float32 as stored.
struct EpisodeRecord {
  uint64_t seed = 0;
  bool success = false;
  int length = 0;                  // L
  int num_points = 0;              // N
  std::vector<float> pcd_partial;  // L·N·3
  std::vector<float> pcd_full;     // L·N·3
  std::vector<float> wrench;       // L·6
  std::vector<float> proprio;      // L·16
  std::vector<float> actions;      // L·6
  std::vector<float> rewards;      // L
  std::vector<uint8_t> dones;      // L
};

// Runs the scripted expert for one episode on `cell` and records it. The
// recorded action is the expert's, clipped as Cell::Step clips it; with
// expert.dart_noise_std > 0 the executed one has lateral noise added before
// contact (ExpertConfig), drawn from a stream seeded by `seed`.
absl::StatusOr<EpisodeRecord> RecordExpertEpisode(
    Cell& cell, uint64_t seed, const ExpertConfig& expert = {});

class DatasetWriter {
 public:
  // Creates (truncates) `path` and writes the /data attributes.
  static absl::StatusOr<std::unique_ptr<DatasetWriter>> Create(
      const std::string& path, const std::string& env_json);
  ~DatasetWriter();  // closes the file (Finish() first to write masks)
  DatasetWriter(const DatasetWriter&) = delete;
  DatasetWriter& operator=(const DatasetWriter&) = delete;

  // Writes the next demo as /data/demo_<count>. INVALID_ARGUMENT when the
  // record's arrays do not match its length/num_points.
  absl::Status Append(const EpisodeRecord& episode);
  // Writes /mask/train and /mask/valid (a seeded shuffle; at least one
  // valid demo when there are two or more) and /data attr total, flushes.
  absl::Status Finish(double valid_fraction, uint64_t seed);
  int num_demos() const { return static_cast<int>(names_.size()); }

 private:
  explicit DatasetWriter(int64_t file) : file_(file) {}
  int64_t file_;  // hid_t
  int64_t data_group_ = -1;
  std::vector<std::string> names_;
  int64_t total_samples_ = 0;
  bool finished_ = false;
};

// Reader used by tests and tools: one demo back from a file.
absl::StatusOr<EpisodeRecord> ReadDemo(const std::string& path,
                                       const std::string& demo_name);
// Names listed under /mask/<split> ("train" or "valid").
absl::StatusOr<std::vector<std::string>> ReadMask(const std::string& path,
                                                  const std::string& split);
// A string attribute of /data ("env" or "modalities").
absl::StatusOr<std::string> ReadDataAttribute(const std::string& path,
                                              const std::string& name);

}  // namespace mdf::sim

#endif  // MDF_SIM_CLIENT_DATASET_H_
