// Early-return helpers for absl::Status / absl::StatusOr.
//
// abseil 20220623 ships neither RETURN_IF_ERROR nor ASSIGN_OR_RETURN; these are
// the project's only definitions. Both evaluate their argument exactly once.
//
//   MDF_RETURN_IF_ERROR(file.Write(bytes));
//   MDF_ASSIGN_OR_RETURN(const Model model, Model::Load(path));
#ifndef MDF_COMMON_STATUS_MACROS_H_
#define MDF_COMMON_STATUS_MACROS_H_

#include <utility>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace mdf::internal {
inline const absl::Status& AsStatus(const absl::Status& s) { return s; }
template <typename T>
const absl::Status& AsStatus(const absl::StatusOr<T>& s) {
  return s.status();
}
}  // namespace mdf::internal

#define MDF_STATUS_CONCAT_INNER_(a, b) a##b
#define MDF_STATUS_CONCAT_(a, b) MDF_STATUS_CONCAT_INNER_(a, b)

// Returns the status of `expr` from the enclosing function if it is not OK.
// `expr` may be an absl::Status or an absl::StatusOr<T>.
#define MDF_RETURN_IF_ERROR(expr)                       \
  do {                                                  \
    if (const auto& mdf_status_ = (expr);               \
        !::mdf::internal::AsStatus(mdf_status_).ok()) { \
      return ::mdf::internal::AsStatus(mdf_status_);    \
    }                                                   \
  } while (false)

// Evaluates `rexpr` (an absl::StatusOr<T>); on error returns its status,
// otherwise moves the value into `lhs`, which may be a declaration.
#define MDF_ASSIGN_OR_RETURN(lhs, rexpr)                                       \
  MDF_ASSIGN_OR_RETURN_IMPL_(MDF_STATUS_CONCAT_(mdf_statusor_, __LINE__), lhs, \
                             rexpr)

#define MDF_ASSIGN_OR_RETURN_IMPL_(statusor, lhs, rexpr) \
  auto statusor = (rexpr);                               \
  if (!statusor.ok()) {                                  \
    return std::move(statusor).status();                 \
  }                                                      \
  lhs = std::move(statusor).value()

#endif  // MDF_COMMON_STATUS_MACROS_H_
