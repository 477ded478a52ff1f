// The project's one logging choice: spdlog (Debian libspdlog-dev).
//
// Use spdlog's free functions everywhere (`spdlog::info("loaded {}", path)`);
// binaries call InitLogging() once at start-up. The default logger writes to
// stderr, is thread-safe, and prefixes each line with time, level and thread.
#ifndef MDF_COMMON_LOGGING_H_
#define MDF_COMMON_LOGGING_H_

#include <string_view>

#include "absl/status/status.h"
#include "spdlog/spdlog.h"  // IWYU pragma: export

namespace mdf {

// Sets the default logger's level ("trace", "debug", "info", "warn", "error",
// "critical", "off") and line format. Returns INVALID_ARGUMENT for an unknown
// level name. Thread-safe; call before starting worker threads.
absl::Status InitLogging(std::string_view level = "info");

}  // namespace mdf

#endif  // MDF_COMMON_LOGGING_H_
