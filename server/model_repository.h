// Finds model versions on disk. Layout (DESIGN.md §2):
//   <root>/<name>/<version>/model.safetensors
// where <version> is a positive decimal integer. Directories that are not
// numeric, and version directories without a model file, are ignored (a
// version being copied in is not visible until its model file exists).
//
// Thread-safety: free functions; they only read the file system.
#ifndef MDF_SERVER_MODEL_REPOSITORY_H_
#define MDF_SERVER_MODEL_REPOSITORY_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"

namespace mdf::serving {

inline constexpr char kModelFileName[] = "model.safetensors";

struct ModelVersionPath {
  int64_t version = 0;  // >= 1.
  std::string path;     // .../<version>/model.safetensors
};

// Model names (sub-directories of `root` holding at least one version), sorted.
// NOT_FOUND if `root` is not a directory.
absl::StatusOr<std::vector<std::string>> ListModelNames(
    const std::string& root);

// Versions of model `name`, ascending. NOT_FOUND if `root`/`name` is not a
// directory; an empty list if it has no version with a model file.
absl::StatusOr<std::vector<ModelVersionPath>> ListVersions(
    const std::string& root, const std::string& name);

}  // namespace mdf::serving

#endif  // MDF_SERVER_MODEL_REPOSITORY_H_
