#include "common/parse_ints.h"

#include <string>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"

namespace mdf {

absl::StatusOr<std::vector<int>> ParseInts(absl::string_view csv,
                                           absl::string_view flag) {
  std::vector<int> out;
  for (absl::string_view part : absl::StrSplit(csv, ',', absl::SkipEmpty())) {
    int v = 0;
    if (!absl::SimpleAtoi(part, &v)) {
      return absl::InvalidArgumentError(absl::StrCat(
          "--", flag, ": '", std::string(part), "' is not an integer"));
    }
    out.push_back(v);
  }
  return out;
}

}  // namespace mdf
