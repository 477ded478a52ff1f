#include "common/logging.h"

#include <memory>
#include <string>

#include "absl/strings/str_cat.h"
#include "spdlog/sinks/stdout_color_sinks.h"

namespace mdf {

absl::Status InitLogging(std::string_view level) {
  const std::string name(level);
  const spdlog::level::level_enum parsed = spdlog::level::from_str(name);
  // from_str maps unknown names to "off"; only accept "off" when asked for.
  if (parsed == spdlog::level::off && name != "off") {
    return absl::InvalidArgumentError(absl::StrCat(
        "unknown log level '", name,
        "'; expected trace, debug, info, warn, error, critical or off"));
  }
  // Re-initialising keeps the registered logger and only changes settings.
  std::shared_ptr<spdlog::logger> logger = spdlog::get("mdf");
  if (logger == nullptr) logger = spdlog::stderr_color_mt("mdf");
  spdlog::set_default_logger(logger);
  spdlog::set_pattern("%Y-%m-%dT%H:%M:%S.%e %^%L%$ [%t] %v");
  spdlog::set_level(parsed);
  return absl::OkStatus();
}

}  // namespace mdf
