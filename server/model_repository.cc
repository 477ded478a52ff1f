#include "server/model_repository.h"

#include <algorithm>
#include <filesystem>
#include <system_error>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"

namespace mdf::serving {
namespace fs = std::filesystem;

absl::StatusOr<std::vector<ModelVersionPath>> ListVersions(
    const std::string& root, const std::string& name) {
  const fs::path dir = fs::path(root) / name;
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) {
    return absl::NotFoundError(
        absl::StrCat("model directory '", dir.string(), "' does not exist"));
  }
  std::vector<ModelVersionPath> versions;
  for (const fs::directory_entry& entry : fs::directory_iterator(dir, ec)) {
    int64_t version = 0;
    if (!entry.is_directory(ec) ||
        !absl::SimpleAtoi(entry.path().filename().string(), &version) ||
        version < 1) {
      continue;
    }
    const fs::path file = entry.path() / kModelFileName;
    if (!fs::is_regular_file(file, ec)) continue;
    versions.push_back({version, file.string()});
  }
  if (ec) {
    return absl::UnavailableError(
        absl::StrCat("cannot list '", dir.string(), "': ", ec.message()));
  }
  std::sort(versions.begin(), versions.end(),
            [](const ModelVersionPath& a, const ModelVersionPath& b) {
              return a.version < b.version;
            });
  return versions;
}

absl::StatusOr<std::vector<std::string>> ListModelNames(
    const std::string& root) {
  std::error_code ec;
  if (!fs::is_directory(root, ec)) {
    return absl::NotFoundError(
        absl::StrCat("model repository '", root, "' is not a directory"));
  }
  std::vector<std::string> names;
  for (const fs::directory_entry& entry : fs::directory_iterator(root, ec)) {
    if (!entry.is_directory(ec)) continue;
    const std::string name = entry.path().filename().string();
    absl::StatusOr<std::vector<ModelVersionPath>> versions =
        ListVersions(root, name);
    if (versions.ok() && !versions->empty()) names.push_back(name);
  }
  std::sort(names.begin(), names.end());
  return names;
}

}  // namespace mdf::serving
