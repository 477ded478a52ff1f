// The MDF model file: a safetensors file (model/safetensors.h) whose
// `__metadata__` holds
//   "format": "mdf", "format_version": "1", "config": ModelConfig::ToJson()
// and whose tensors are exactly ExpectedTensorShapes(config), named as in
// model/ARCHITECTURE.md. A Python user opens it with `safetensors`.
//
// Thread-safety: free functions; no shared state.
#ifndef MDF_MODEL_MODEL_FILE_H_
#define MDF_MODEL_MODEL_FILE_H_

#include <cstdint>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "model/config.h"
#include "model/safetensors.h"

namespace mdf {

inline constexpr char kModelFormat[] = "mdf";
// Structural version of the file layout; bump when tensors or config keys
// change incompatibly. The reader accepts exactly these.
inline constexpr int kModelFormatVersion = 1;

struct ModelFile {
  ModelConfig config;
  TensorMap tensors;
  // Lowercase hex SHA-256 of the file bytes (ModelInfo.checksum). Empty when
  // not read from bytes.
  std::string sha256;
};

struct TensorSpec {
  std::string name;
  std::vector<int64_t> shape;
};

// Every tensor the config requires, in ARCHITECTURE.md order: the MDF
// transformer ("mdf.*") and one autoencoder per point-cloud modality
// ("pcd.<name>.*"). REQUIRES: config.Validate().ok().
std::vector<TensorSpec> ExpectedTensorShapes(const ModelConfig& config);

// OK iff `tensors` holds exactly the expected names with the expected shapes
// and only finite values. INVALID_ARGUMENT naming the tensor otherwise:
// "missing tensor 'mdf.ln_f.bias' (expected shape [256])",
// "tensor 'mdf.in_proj.weight': expected shape [256, 541], got [256, 540]",
// "tensor 'mdf.out_proj.bias' has a non-finite value at index 3",
// "unexpected tensor 'foo'".
absl::Status CheckTensors(const ModelConfig& config, const TensorMap& tensors);

// Validates config and tensors (as above), then writes the file.
absl::Status WriteModelFile(const std::string& path, const ModelConfig& config,
                            const TensorMap& tensors);
absl::StatusOr<std::string> SerializeModelFile(const ModelConfig& config,
                                               const TensorMap& tensors);

// Reads and fully validates a model file. Errors name the problem: the
// safetensors errors of ParseSafetensors, then "not an MDF model file"
// (format != "mdf"), "unsupported format_version 'X' (this build reads: 1)",
// config JSON errors (field named), and the CheckTensors errors.
absl::StatusOr<ModelFile> ReadModelFile(const std::string& path);
absl::StatusOr<ModelFile> ParseModelFile(std::string_view bytes);

// Lowercase hex SHA-256 (OpenSSL EVP).
std::string Sha256Hex(std::string_view bytes);

}  // namespace mdf

#endif  // MDF_MODEL_MODEL_FILE_H_
