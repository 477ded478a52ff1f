// Comma-separated integer lists from command-line flags ("1,2", "300,500").
// Thread-safe (pure function).
#ifndef MDF_COMMON_PARSE_INTS_H_
#define MDF_COMMON_PARSE_INTS_H_

#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace mdf {

// The integers of `csv` in order (empty parts skipped; "" gives none), or
// INVALID_ARGUMENT "--<flag>: '<part>' is not an integer".
absl::StatusOr<std::vector<int>> ParseInts(absl::string_view csv,
                                           absl::string_view flag);

}  // namespace mdf

#endif  // MDF_COMMON_PARSE_INTS_H_
